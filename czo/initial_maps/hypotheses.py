"""Automatic initial maps for a network: several hypotheses per edge, chosen by the network.

One descriptor-based functional map per edge is right on most pairs of near-isometric
shapes and wrong on a few, typically by a symmetry (the legs, the arms or the whole body
swapped left/right): WKS cannot tell left from right and the orientation term of
:mod:`czo.initial_maps.fmap_solve` only prefers the orientation-preserving solution.
:func:`automatic_network` therefore keeps several candidates for each directed edge
``(i, j)``, maps ``T_ij : S_i -> S_j``:

* ``"fmap"`` -- Eq. (2) on ``C_ji``, the solution of the descriptor problem from ``S_j`` to
  ``S_i`` (the map of the single-hypothesis initialisation);
* ``"transpose"`` -- Eq. (2) on ``C_ij^T``, with ``C_ij`` the solution of the problem from
  ``S_i`` to ``S_j`` (solved anyway when the reverse edge is in the network, so this costs one
  nearest-neighbour search).  For near-isometries ``C_ji ~ C_ij^T``, but the two solves go
  wrong on different pairs;
* ``"rigid"`` (not by default) -- rigid ICP (:func:`czo.initial_maps.rigid.rigid_icp`) of
  farthest-point samples of ``S_i`` onto ``S_j`` from the centred pose, then the nearest
  vertex of ``S_j`` for every vertex: right when the shapes share their orientation in space
  (scans with a common up and forward axis), whatever the pose.

Each candidate gets its **own cost**, the two-measure score of :mod:`czo.evaluation.quality`
(:func:`~czo.evaluation.quality.orientation_score`: an estimate of its mean error from the
reversed fraction of small triangles and the descriptor discrepancy; the metric distortion of
the full quality score is left out, its probe distances would cost a whole-mesh Dijkstra solve
per sample point), and :func:`czo.initial_maps.consensus.choose_hypotheses` picks one
per edge by that cost plus its agreement with the other edges around 2- and 3-cycles.

Trade-offs (measurements in docs/benchmarks.md, "Automatic initial maps: hypotheses").
Every hypothesis costs a nearest-neighbour search and its two measures per edge, and gives
the choice one more way to go wrong.  ``"rigid"`` is the clearest case: on FAUST_r (shapes
in one frame) the choice took it on 79 of 600 edges and the initial maps got better, but
rigid maps are smooth and mutually consistent, so they won around 2-cycles also where they
were wrong in ways the cost does not see (an orientation-preserving body turned about its
axis), and CZO-iso from them was worse; it stays available (``hypotheses=HYPOTHESES``).
Flips by a self-symmetry map and short ZoomOut runs from each candidate were measured and
not kept: ZoomOut from ``k = 10`` to 40 made the candidates worse on average on 100 FAUST_r
test pairs, and the self-symmetry maps needed for flipped candidates (a reversing self
functional map refined by ZoomOut) were off by more than 0.05 on 31 of the 100 FAUST_r
shapes (posed bodies are not symmetric enough for a reversing self-map).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from czo.evaluation.quality import QualityProbe, map_quality, orientation_score, quality_probe
from czo.geometry.mesh import Mesh
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.shape import mesh_patches
from czo.geometry.spectral import Basis
from czo.initial_maps.consensus import choose_hypotheses
from czo.initial_maps.features import ShapeFeatures
from czo.initial_maps.fmap_solve import fmap_from_features
from czo.initial_maps.rigid import fit_similarity, rigid_icp
from czo.maps.convert import p2p_from_fmap
from czo.maps.knn import Patches
from czo.parallel import Runner, runner_for

__all__ = [
    "HYPOTHESES",
    "DEFAULT_HYPOTHESES",
    "AutomaticMaps",
    "automatic_network",
    "choose_on_network",
    "check_hypotheses",
]

HYPOTHESES = ("fmap", "transpose", "rigid")
DEFAULT_HYPOTHESES = ("fmap", "transpose")
_N_RIGID_SAMPLES = 300  # ICP points per source shape
_N_CYCLE_SAMPLES = 200  # points per shape at which the network measures cycles

Edge = tuple[int, int]


@dataclass(frozen=True, eq=False)
class AutomaticMaps:
    """The automatic initial maps of a network and how they were chosen.

    Attributes
    ----------
    maps : ``(i, j)`` -> chosen ``p2p_ij`` ``(n_i,)`` int64, for every edge.
    candidates : ``(i, j)`` -> every hypothesis ``p2p_ij`` ``(n_i,)``, in the order of ``names``.
    names : ``(i, j)`` -> names of its hypotheses (a subset of :data:`HYPOTHESES`, in order).
    costs : ``(i, j)`` -> ``(m,)`` own cost (estimated error) of each hypothesis.
    choice : ``(i, j)`` -> index of the chosen hypothesis.
    """

    maps: dict[Edge, np.ndarray]
    candidates: dict[Edge, list[np.ndarray]]
    names: dict[Edge, tuple[str, ...]]
    costs: dict[Edge, np.ndarray]
    choice: dict[Edge, int]

    @property
    def fixed(self) -> list[Edge]:
        """Edges whose map was given (:func:`choose_on_network`'s ``fixed``), sorted."""
        return sorted(e for e, n in self.names.items() if n == ("landmarks",))

    @property
    def overruled(self) -> list[Edge]:
        """Edges where the network chose another hypothesis than the edge's own best."""
        return [e for e, c in self.choice.items() if c != int(np.argmin(self.costs[e]))]

    def chosen_counts(self) -> dict[str, int]:
        """How many edges took each kind of hypothesis (``"landmarks"``: edges whose map was
        fixed, :func:`choose_on_network`'s ``fixed``)."""
        out = dict.fromkeys(HYPOTHESES, 0)
        for e, c in self.choice.items():
            name = self.names[e][c]
            out[name] = out.get(name, 0) + 1
        return out


def check_hypotheses(names: Sequence[str] | str) -> tuple[str, ...]:
    """The hypothesis names as a tuple (a comma-separated string is split).

    Raises
    ------
    ValueError
        A name not in :data:`HYPOTHESES`, a repeated name, or no ``"fmap"``.
    """
    if isinstance(names, str):
        names = [n.strip() for n in names.split(",") if n.strip()]
    names = tuple(str(n) for n in names)
    unknown = sorted(set(names) - set(HYPOTHESES))
    if unknown or "fmap" not in names or len(set(names)) != len(names):
        raise ValueError(
            f"hypotheses must be distinct names from {', '.join(HYPOTHESES)} including 'fmap' "
            f"(e.g. 'fmap,transpose'), got {', '.join(names) or 'none'}"
        )
    return names


def _rigid_map(mesh_i: Mesh, mesh_j: Mesh, samples_i: np.ndarray) -> np.ndarray:
    """``p2p_ij`` by rigid ICP of ``S_i``'s samples onto ``S_j``, then nearest vertices."""
    src = mesh_i.vertices[samples_i]
    aligned, _ = rigid_icp(src, mesh_j.vertices)
    _, R, t = fit_similarity(src, aligned, np.ones(len(src)), False)
    return cKDTree(mesh_j.vertices).query(mesh_i.vertices @ R.T + t)[1].astype(np.int64)


# Module-level tasks, so that any executor (processes, Dask) can pickle them; each receives
# only the data of its shape or of its edge's two shapes (czo.parallel.Runner handles).


def _samples(mesh: Mesh, seed: int) -> np.ndarray:
    return farthest_point_sampling(mesh.vertices, _N_RIGID_SAMPLES, seed=seed)


def _solve(feat_j: ShapeFeatures, feat_i: ShapeFeatures, weights: dict) -> np.ndarray:
    # C_ji, functions of S_j to S_i: gives T_ij by Eq. (2) in its own direction.
    return fmap_from_features(feat_j, feat_i, **weights)


def _candidates(
    mesh_i: Mesh,
    mesh_j: Mesh,
    feat_i: ShapeFeatures,
    feat_j: ShapeFeatures,
    probe_i: QualityProbe,
    probe_j: QualityProbe,
    samples_i: np.ndarray,
    patches_i: Patches | None,
    patches_j: Patches | None,
    fmap_ji: np.ndarray,
    fmap_ij: np.ndarray | None,
    hypotheses: tuple[str, ...],
) -> tuple[tuple[str, ...], list[np.ndarray], np.ndarray]:
    """Names, maps ``p2p_ij`` and own costs of the hypotheses of edge ``(i, j)``.

    ``fmap_ji`` is ``C_ji`` (the solve of this edge), ``fmap_ij`` the solve of the reverse
    edge (``None`` when it is not in the network)."""
    evecs_i, evecs_j = feat_i.basis.evecs, feat_j.basis.evecs
    # float32 searches: twice as fast, and the initial maps only start the refinement
    # (FAUST_r auto init: docs/benchmarks.md); pruned by the surface patches of S_j.
    search = {"n_jobs": 1, "dtype": np.float32, "patches_i": patches_j, "patches_j": patches_i}
    names, maps = ["fmap"], [p2p_from_fmap(fmap_ji, evecs_j, evecs_i, **search)]
    if "transpose" in hypotheses and fmap_ij is not None:
        names.append("transpose")
        maps.append(p2p_from_fmap(fmap_ij.T, evecs_j, evecs_i, **search))
    if "rigid" in hypotheses:
        names.append("rigid")
        maps.append(_rigid_map(mesh_i, mesh_j, samples_i))
    measures = [map_quality(probe_i, probe_j, p)[:2] for p in maps]
    costs = orientation_score(*np.array(measures).T)
    return tuple(names), maps, costs


def _fixed_cost(probe_i: QualityProbe, probe_j: QualityProbe, p2p_ij: np.ndarray) -> np.ndarray:
    """``(1,)`` own cost of a fixed map, measured as the hypotheses' costs are."""
    return orientation_score(*map_quality(probe_i, probe_j, p2p_ij)[:2]).reshape(1)


def _probe(mesh: Mesh, basis: Basis, seed: int) -> QualityProbe:
    return quality_probe(mesh, basis, seed=seed, distances=False)


def choose_on_network(
    run: Runner,
    meshes: Sequence[Mesh],
    parts: Mapping[int, Any],
    bases: Mapping[int, Any],
    features: Mapping[int, Any],
    edges: Sequence[Edge],
    *,
    hypotheses: Sequence[str] = DEFAULT_HYPOTHESES,
    network_weight: float = 1.0,
    seed: int = 0,
    fixed: Mapping[Edge, Any] | None = None,
    **weights: float,
) -> AutomaticMaps:
    """:func:`automatic_network` on data already placed by a :class:`czo.parallel.Runner`.

    Parameters
    ----------
    run : the runner (an open context).
    meshes : the ``n`` shapes, here (their vertices measure the cycles).
    parts, bases, features : shape index -> the runner's handle of its mesh, eigenbasis and
        :func:`czo.initial_maps.features.shape_features`, for every shape in an edge.
    edges, hypotheses, network_weight, seed, weights : as in :func:`automatic_network`.
    fixed : edge -> its map ``p2p_ij`` ``(n_i,)`` (or the runner's handle of one), for edges
        of ``edges`` whose map is known (from landmarks): no descriptor problem is solved
        there, the map is the edge's only candidate (named ``"landmarks"``), and it takes part
        in the cycles that choose the other edges' hypotheses.

    Returns
    -------
    AutomaticMaps
    """
    hyp = check_hypotheses(hypotheses)
    edges = [(int(i), int(j)) for i, j in edges]
    fixed = {(int(i), int(j)): p for (i, j), p in (fixed or {}).items()}
    if not set(fixed) <= set(edges):
        stray = sorted(set(fixed) - set(edges))
        raise ValueError(f"fixed maps on edges not in the network: {stray}")
    free = [e for e in edges if e not in fixed]
    used = sorted({s for e in edges for s in e})
    fps = run.gather([run.submit(_samples, parts[s], seed) for s in used])
    samples = dict(zip(used, fps, strict=True))
    probes = {s: run.submit(_probe, parts[s], bases[s], seed) for s in used}
    patches = {s: run.submit(mesh_patches, parts[s]) for s in used}
    fmaps = {(i, j): run.submit(_solve, features[j], features[i], weights) for i, j in free}
    tasks = [
        run.submit(
            _candidates,
            parts[i],
            parts[j],
            features[i],
            features[j],
            probes[i],
            probes[j],
            samples[i],
            patches[i],
            patches[j],
            fmaps[(i, j)],
            fmaps.get((j, i)),
            hyp,
        )
        for i, j in free
    ]
    built = dict(zip(free, run.gather(tasks), strict=True))
    given = run.gather(list(fixed.values()))
    fixed_costs = run.gather(
        [run.submit(_fixed_cost, probes[i], probes[j], p) for (i, j), p in fixed.items()]
    )
    for e, p, c in zip(fixed, given, fixed_costs, strict=True):
        built[e] = (("landmarks",), [np.asarray(p, dtype=np.int64)], c)
    built = {e: built[e] for e in edges}
    cands = {e: b[1] for e, b in built.items()}
    costs = {e: b[2] for e, b in built.items()}
    vertices = {s: meshes[s].vertices for s in used}
    cycle_samples = {s: samples[s][:_N_CYCLE_SAMPLES] for s in used}
    choice = choose_hypotheses(
        cands, costs, vertices, cycle_samples, weight=network_weight, seed=seed
    )
    return AutomaticMaps(
        maps={e: cands[e][c] for e, c in choice.items()},
        candidates=cands,
        names={e: b[0] for e, b in built.items()},
        costs=costs,
        choice=choice,
    )


def automatic_network(
    meshes: Sequence[Mesh],
    features: Mapping[int, ShapeFeatures] | Sequence[ShapeFeatures],
    bases: Sequence[Basis],
    edges: Sequence[Edge],
    *,
    hypotheses: Sequence[str] = DEFAULT_HYPOTHESES,
    network_weight: float = 1.0,
    executor: Executor | None = None,
    seed: int = 0,
    **weights: float,
) -> AutomaticMaps:
    """Hypotheses on every directed edge, their costs, and the network's choice.

    Parameters
    ----------
    meshes : the ``n`` area-normalised shapes.
    features : :func:`czo.initial_maps.features.shape_features` of every shape in an edge
        (a sequence, or a mapping from shape index), with the same descriptors.
    bases : their eigenbases (for the quality probes' WKS).
    edges : directed ``(i, j)`` pairs of distinct shapes.
    hypotheses : which candidates to build, a subset of :data:`HYPOTHESES` with ``"fmap"``
        (default :data:`DEFAULT_HYPOTHESES`; ``"transpose"`` only on edges whose reverse is in
        ``edges``).
    network_weight : weight of the cycle term in the choice (0: each edge's own best).
    executor : where the per-shape and per-edge tasks run (:func:`czo.parallel.runner_for`:
        an executor, a Dask client, default a thread pool over the cores).
    seed : seed of the samples and of the cycle sample.
    **weights : ``w_lap``, ``w_orient``, ``w_comm`` of the functional map problem.

    Returns
    -------
    AutomaticMaps
    """
    used = sorted({int(s) for e in edges for s in e})
    with runner_for(executor) as run:
        parts = dict(zip(used, run.put([meshes[s] for s in used]), strict=True))
        placed_bases = dict(zip(used, run.put([bases[s] for s in used]), strict=True))
        feats = dict(zip(used, run.put([features[s] for s in used]), strict=True))
        return choose_on_network(
            run,
            meshes,
            parts,
            placed_bases,
            feats,
            edges,
            hypotheses=hypotheses,
            network_weight=network_weight,
            seed=seed,
            **weights,
        )
