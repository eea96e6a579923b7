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
* ``"extremities"`` -- the descriptor problem with landmarks added at the extremities both
  shapes have (:mod:`czo.initial_maps.extremities`: tips of the limbs, head and tail, found
  and labelled without any given landmark).  Right where descriptors alone fail between
  bodies far from isometric (SHREC'07 human), at the cost of one more solve per edge and the
  labelling (a few solves per shape).  Built only when the other hypotheses look wrong on
  most edges (best own cost above :data:`EXTREMITY_COST` on a share :data:`EXTREMITY_GATE`
  of them): where they are mostly right, a shape whose labels are wrong gets maps that are
  consistent with each other around every cycle, and the network keeps them (TOSCA_r:
  victoria 21.6 -> 51.9 with the hypothesis on every class);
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
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial import cKDTree

from czo.evaluation.quality import QualityProbe, map_quality, orientation_score, quality_probe
from czo.geometry.mesh import Mesh
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.shape import mesh_patches
from czo.geometry.spectral import Basis
from czo.initial_maps.consensus import choose_hypotheses
from czo.initial_maps.extremities import (
    MIN_COMMON,
    N_REFERENCES,
    assignments,
    central_shapes,
    common_roles,
    find_extremities,
    labelling_costs,
    landmark_coefs,
    near_ties,
    roles_from,
    with_landmarks,
)
from czo.initial_maps.features import ShapeFeatures
from czo.initial_maps.fmap_solve import fmap_from_features
from czo.initial_maps.rigid import fit_similarity, rigid_icp
from czo.maps.convert import p2p_from_fmap
from czo.maps.knn import Patches
from czo.parallel import Runner, runner_for

__all__ = [
    "HYPOTHESES",
    "DEFAULT_HYPOTHESES",
    "EXTREMITY_COST",
    "EXTREMITY_GATE",
    "AutomaticMaps",
    "automatic_network",
    "choose_on_network",
    "check_hypotheses",
]

HYPOTHESES = ("fmap", "transpose", "extremities", "rigid")
DEFAULT_HYPOTHESES = ("fmap", "transpose", "extremities")
_N_RIGID_SAMPLES = 300  # ICP points per source shape
_N_CYCLE_SAMPLES = 200  # points per shape at which the network measures cycles
# The "extremities" hypothesis is built only where the descriptor maps look wrong on most
# edges (own cost above EXTREMITY_COST on a share EXTREMITY_GATE of them): elsewhere its
# wrong labels cost more than they fix (docs/benchmarks.md, "Extremities as automatic
# landmarks").
EXTREMITY_COST = 0.1
EXTREMITY_GATE = 0.5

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
    extremities : shape -> ``(vertices, roles)``, its extremities ``(p,)`` and their labels
        ``(p,)`` (-1: unlabelled), for the shapes the ``"extremities"`` hypothesis labelled
        (:mod:`czo.initial_maps.extremities`); the same role is the same body part on
        every shape, if the labels are right.
    """

    maps: dict[Edge, np.ndarray]
    candidates: dict[Edge, list[np.ndarray]]
    names: dict[Edge, tuple[str, ...]]
    costs: dict[Edge, np.ndarray]
    choice: dict[Edge, int]
    extremities: dict[int, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict)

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


def _p2p(
    fmap_ji: np.ndarray,
    feat_i: ShapeFeatures,
    feat_j: ShapeFeatures,
    patches_i: Patches | None,
    patches_j: Patches | None,
) -> np.ndarray:
    """``p2p_ij`` ``(n_i,)`` of a hypothesis ``C_ji`` by Eq. (2): float32 searches (twice as
    fast, and the initial maps only start the refinement: FAUST_r auto init,
    docs/benchmarks.md), pruned by the surface patches of ``S_j``."""
    return p2p_from_fmap(
        fmap_ji,
        feat_j.basis.evecs,
        feat_i.basis.evecs,
        n_jobs=1,
        dtype=np.float32,
        patches_i=patches_j,
        patches_j=patches_i,
    )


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
    names, maps = ["fmap"], [_p2p(fmap_ji, feat_i, feat_j, patches_i, patches_j)]
    if "transpose" in hypotheses and fmap_ij is not None:
        names.append("transpose")
        maps.append(_p2p(fmap_ij.T, feat_i, feat_j, patches_i, patches_j))
    if "rigid" in hypotheses:
        names.append("rigid")
        maps.append(_rigid_map(mesh_i, mesh_j, samples_i))
    measures = [map_quality(probe_i, probe_j, p)[:2] for p in maps]
    costs = orientation_score(*np.array(measures).T)
    return tuple(names), maps, costs


def _extremity_candidate(
    feat_i: ShapeFeatures,
    feat_j: ShapeFeatures,
    probe_i: QualityProbe,
    probe_j: QualityProbe,
    patches_i: Patches | None,
    patches_j: Patches | None,
    coefs_i: np.ndarray,
    roles_i: np.ndarray,
    coefs_j: np.ndarray,
    roles_j: np.ndarray,
    weights: dict,
) -> tuple[np.ndarray, float] | None:
    """The ``"extremities"`` hypothesis ``p2p_ij`` of edge ``(i, j)`` and its own cost, or
    ``None`` when the two shapes share fewer than ``MIN_COMMON`` labelled extremities."""
    a, b = common_roles(roles_i, roles_j)
    if a.size < MIN_COMMON:
        return None
    f_i = with_landmarks(feat_i, coefs_i, a)
    f_j = with_landmarks(feat_j, coefs_j, b)
    p2p = _p2p(_solve(f_j, f_i, weights), f_i, f_j, patches_i, patches_j)
    return p2p, float(_own_cost(probe_i, probe_j, p2p)[0])


def _own_cost(probe_i: QualityProbe, probe_j: QualityProbe, p2p_ij: np.ndarray) -> np.ndarray:
    """``(1,)`` own cost of one map (a fixed map, or a hypothesis built on its own),
    measured as :func:`_candidates` measures its hypotheses'."""
    return orientation_score(*map_quality(probe_i, probe_j, p2p_ij)[:2]).reshape(1)


def _probe(mesh: Mesh, basis: Basis, seed: int) -> QualityProbe:
    return quality_probe(mesh, basis, seed=seed, distances=False)


def _descriptors_fail(costs: Sequence[np.ndarray], share: float) -> bool:
    """Whether the best own cost of at least ``share`` of the edges is above
    :data:`EXTREMITY_COST` (always for ``share <= 0``)."""
    if share <= 0:
        return True
    if not costs:
        return False
    best = np.array([np.min(c) for c in costs])
    return bool(np.mean(best > EXTREMITY_COST) >= share)


def _extremity_marks(
    run: Runner,
    parts: Mapping[int, Any],
    bases: Mapping[int, Any],
    features: Mapping[int, Any],
    probes: Mapping[int, Any],
    used: Sequence[int],
    weights: dict,
) -> dict[int, tuple[Any, np.ndarray, np.ndarray]]:
    """Shape -> (handle of its extremity landmark coefficients, roles, extremity vertices)
    for the shapes whose extremities could be labelled (:mod:`czo.initial_maps.extremities`);
    empty when the collection has no reference shape.  The shapes with every role are
    labelled against the reference, then those missing some against the
    :data:`~czo.initial_maps.extremities.N_REFERENCES` most central labelled shapes."""
    found = dict(
        zip(used, run.gather([run.submit(find_extremities, parts[s]) for s in used]), strict=True)
    )
    central = central_shapes(found)
    if not central:
        return {}
    ref = central[0]
    count = found[ref].count
    coefs = {s: run.submit(landmark_coefs, bases[s], features[s], found[s].vertices) for s in used}
    ties = {
        s: near_ties(assignments(found[s], found[ref]), found[s].count >= count)
        for s in used
        if s != ref
    }
    ties = {s: t for s, t in ties.items() if t and t[0][0].size >= MIN_COMMON}
    roles = {ref: np.arange(count, dtype=np.int64)}

    def label(shapes: list[int], refs: list[int]) -> None:
        # Each candidate's roles b, as extremities of each reference r, summed over refs.
        tasks = {
            (s, r): run.submit(
                labelling_costs,
                features[s],
                features[r],
                coefs[s],
                coefs[r],
                probes[s],
                probes[r],
                [(a, np.argsort(roles[r])[b]) for a, b in ties[s]],
                weights,
            )
            for s in shapes
            for r in refs
        }
        done = dict(zip(tasks, run.gather(list(tasks.values())), strict=True))
        for s in shapes:
            a, b = ties[s][int(np.argmin(sum(done[(s, r)] for r in refs)))]
            roles[s] = roles_from(found[s].count, a, b)

    label([s for s in ties if found[s].count >= count], [ref])
    refs = [s for s in central if s in roles][:N_REFERENCES]
    label([s for s in ties if found[s].count < count], refs)
    return {s: (coefs[s], r, found[s].vertices) for s, r in roles.items()}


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
    extremity_gate: float = EXTREMITY_GATE,
    **weights: float,
) -> AutomaticMaps:
    """:func:`automatic_network` on data already placed by a :class:`czo.parallel.Runner`.

    Parameters
    ----------
    run : the runner (an open context).
    meshes : the ``n`` shapes, here (their vertices measure the cycles).
    parts, bases, features : shape index -> the runner's handle of its mesh, eigenbasis and
        :func:`czo.initial_maps.features.shape_features`, for every shape in an edge.
    edges, hypotheses, network_weight, seed, extremity_gate, weights : as in
        :func:`automatic_network`.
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
    marks = {}
    if "extremities" in hyp and _descriptors_fail([built[e][2] for e in free], extremity_gate):
        marks = _extremity_marks(run, parts, bases, features, probes, used, weights)
    extra = {
        (i, j): run.submit(
            _extremity_candidate,
            features[i],
            features[j],
            probes[i],
            probes[j],
            patches[i],
            patches[j],
            *marks[i][:2],
            *marks[j][:2],
            weights,
        )
        for i, j in free
        if i in marks and j in marks
    }
    for e, got in zip(extra, run.gather(list(extra.values())), strict=True):
        if got is not None:
            names, maps, own = built[e]
            built[e] = (names + ("extremities",), maps + [got[0]], np.append(own, got[1]))
    given = run.gather(list(fixed.values()))
    fixed_costs = run.gather(
        [run.submit(_own_cost, probes[i], probes[j], p) for (i, j), p in fixed.items()]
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
        extremities={s: (m[2], m[1]) for s, m in marks.items()},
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
    extremity_gate: float = EXTREMITY_GATE,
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
    extremity_gate : with ``"extremities"`` in ``hypotheses``, build that hypothesis only
        when the best own cost of the other hypotheses is above :data:`EXTREMITY_COST` on at
        least this share of the edges (0: always; 1: only when on all).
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
            extremity_gate=extremity_gate,
            **weights,
        )
