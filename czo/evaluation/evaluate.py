"""One evaluation engine for any results: accuracy against ground truth, bijectivity and cycle
consistency, on chosen pairs and cycles of shapes.

:func:`evaluate` is what ``czo bench``, ``czo show --curves``, the ``czo sync`` summary and
the demo measure with.  For each result (any :class:`czo.maps.result.MapResult`, e.g. the
input maps as :class:`~czo.maps.result.InputMaps` beside refined ones):

* ``errors``: per pair ``(i, j)``, the normalised geodesic error on ``S_j`` of ``T_ij`` at
  the ground-truth points (a seeded subset of at most ``max_gt_points``, the same for every
  result); heat-method geodesics, or exact polyhedral ones for sparse (landmark) truth;
* ``symmetric_errors``: the same against the direct or the mirrored truth, whichever has the
  lower mean on the pair (:func:`czo.evaluation.metrics.symmetric_geodesic_error`);
* ``bijectivity``: per pair, the mean of ``||x_p - x_{T_ji(T_ij(p))}|| / sqrt(area)`` over
  the evaluated vertices ``p`` of ``S_i``;
* ``cycles``: the same for the maps around each given cycle of shapes.

Bijectivity and cycles are exact per-vertex errors on a seeded subset of at most
``max_vertices`` vertices per shape (all when ``None``): only the images of those vertices
are computed, so a large mesh costs a subset's nearest-neighbour searches, not a dense map's.
A pair or cycle whose maps a result does not hold (:class:`KeyError`) is left out for it.
"""

from __future__ import annotations

import multiprocessing as mp
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from czo.evaluation.metrics import geodesic_error, return_error, symmetric_geodesic_error
from czo.geometry.geodesic import GeodesicSolver
from czo.geometry.mesh import Mesh
from czo.maps.result import MapResult
from czo.parallel import n_cores

__all__ = [
    "GroundTruth",
    "Evaluation",
    "evaluate",
    "gt_subset",
    "vertex_subset",
    "ground_truth_map",
]

# Distance fields kept per target: every ground-truth point of a pair (about 2k) reused by
# every pair and result landing on that target.
_FIELDS_PER_TARGET = 2200

Pair = tuple[int, int]


@dataclass(frozen=True)
class GroundTruth:
    """Known correspondences between the shapes of a collection (indices as in the results).

    Attributes
    ----------
    correspondence : ``correspondence(i, j) -> (ids_i, ids_j)``, int ``(p,)`` each: vertex
        ``ids_i[t]`` of ``S_i`` corresponds to vertex ``ids_j[t]`` of ``S_j``.
    mirrored : ``mirrored(i, j) -> ids_j_mirrored``, int ``(p,)``: the mirror image of each
        point on ``S_j`` (``None``: no mirrored truth).
    exact : exact polyhedral geodesics (for a few landmarks per shape) instead of the heat
        method.
    exclude : ground-truth point indices never evaluated (e.g. landmarks given as input).
    """

    correspondence: Callable[[int, int], tuple[np.ndarray, np.ndarray]]
    mirrored: Callable[[int, int], np.ndarray] | None = None
    exact: bool = False
    exclude: np.ndarray | None = None

    @classmethod
    def from_dataset(cls, ds, names: Sequence[str], exclude: np.ndarray | None = None):
        """The ground truth of a :class:`czo.datasets.described.Dataset` between ``names``.

        Shape ``i`` is ``names[i]``; landmark truth is evaluated with exact geodesics.
        """
        names = list(names)

        def correspondence(i: int, j: int) -> tuple[np.ndarray, np.ndarray]:
            return ds.gt_correspondence(names[i], names[j])

        def mirrored(i: int, j: int) -> np.ndarray:
            return ds.gt_correspondence(names[i], names[j], symmetric=True)[1]

        return cls(
            correspondence,
            mirrored if ds.has_symmetric_gt else None,
            exact=ds.gt_kind == "landmarks",
            exclude=exclude,
        )


@dataclass
class Evaluation:
    """What :func:`evaluate` measured for one result (see the module docstring).

    Every list holds ``(key, value)`` in evaluation order, one entry per pair or cycle
    asked for (a pair or cycle given twice counts twice).

    Attributes
    ----------
    errors : ``[((i, j), (p,))]``: geodesic error of ``T_ij`` at each evaluated
        ground-truth point, on ``S_j``, per ``sqrt(area)``; pairs grouped by ``j``.
    symmetric_errors : the same forgiving a whole-map flip; empty without mirrored truth.
    bijectivity : ``[((i, j), mean)]`` over the evaluated vertices of ``S_i``.
    cycles : ``[((a, b, ...), mean)]`` over the evaluated vertices of ``S_a``.
    """

    errors: list[tuple[Pair, np.ndarray]] = field(default_factory=list)
    symmetric_errors: list[tuple[Pair, np.ndarray]] = field(default_factory=list)
    bijectivity: list[tuple[Pair, float]] = field(default_factory=list)
    cycles: list[tuple[tuple[int, ...], float]] = field(default_factory=list)

    @property
    def mean_error(self) -> float | None:
        """Mean error over all evaluated points of all pairs (``None``: none)."""
        return _pooled(e for _, e in self.errors)

    @property
    def mean_symmetric_error(self) -> float | None:
        """Mean symmetric error over all evaluated points (``None``: none)."""
        return _pooled(e for _, e in self.symmetric_errors)

    @property
    def mean_bijectivity(self) -> float | None:
        """Mean over the pairs of each pair's mean bijectivity error (``None``: none)."""
        return _pooled([[v for _, v in self.bijectivity]])

    @property
    def mean_cycle(self) -> float | None:
        """Mean over the cycles of each cycle's mean error (``None``: none)."""
        return _pooled([[v for _, v in self.cycles]])


def _pooled(groups: Iterable) -> float | None:
    arrays = [np.asarray(g, dtype=float).ravel() for g in groups]
    if not arrays or not sum(a.size for a in arrays):
        return None
    return float(np.concatenate(arrays).mean())


def gt_subset(
    n_points: int, max_points: int | None, exclude: np.ndarray | None, seed: int
) -> np.ndarray:
    """Ground-truth point indices evaluated (sorted): at most ``max_points``, seeded.

    The same ``seed`` gives the same points for every pair with ``n_points`` points.
    """
    keep = np.setdiff1d(np.arange(n_points), [] if exclude is None else exclude)
    if max_points is None or keep.size <= max_points:
        return keep
    return np.sort(np.random.default_rng(seed).choice(keep, max_points, replace=False))


def vertex_subset(n_vertices: int, cap: int | None, seed: int, shape: int) -> np.ndarray:
    """Vertices of shape ``shape`` whose bijectivity and cycles are evaluated (sorted)."""
    if cap is None or n_vertices <= cap:
        return np.arange(n_vertices)
    rng = np.random.default_rng([seed, shape])
    return np.sort(rng.choice(n_vertices, cap, replace=False))


# A ground-truth job: (result label, images of the GT points, their truth, mirrored truth).
_Job = tuple[str, np.ndarray, np.ndarray, np.ndarray | None]


def _target_errors(
    target: Mesh, jobs: list[_Job], exact: bool
) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Geodesic errors ``(direct, symmetric or None)`` of every job landing on ``target``.

    One solver per target; its cache holds the fields of the ground-truth points (heat
    method) or the exact paths (landmarks), shared by every pair and result on this shape.
    """
    solver = GeodesicSolver(target, cache_bytes=8 * target.n_vertices * _FIELDS_PER_TARGET)
    out = []
    for _, img, gt, sym in jobs:
        at = np.arange(img.shape[0])
        if sym is None:
            out.append((geodesic_error(target, img, at, gt, solver, exact=exact), None))
        else:
            res = symmetric_geodesic_error(target, img, at, gt, sym, solver, exact=exact)
            out.append((res.direct, res.errors))
    return out


def _all_target_errors(targets: list[Mesh], batches: list[list[_Job]], exact: bool, say):
    """:func:`_target_errors` for each target; exact paths run in one process per core.

    potpourri3d's edge-flip solver holds the GIL (measured: two threads no faster than
    one), so landmark evaluation uses forked processes; heat-method fields are BLAS-bound
    and share a per-target cache, so they stay in this process.
    """
    workers = min(n_cores(), len(targets))
    if exact and workers > 1 and "fork" in mp.get_all_start_methods():
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
            done = pool.map(_target_errors, targets, batches, [exact] * len(targets))
            return [_told(say, t, len(targets), errs) for t, errs in enumerate(done)]
    return [
        _told(say, t, len(targets), _target_errors(target, batch, exact))
        for t, (target, batch) in enumerate(zip(targets, batches, strict=True))
    ]


def _told(say, t: int, total: int, value):
    say(f"ground truth: {t + 1}/{total} target shapes")
    return value


def evaluate(
    results: Mapping[str, MapResult],
    meshes: Mapping[int, Mesh] | Sequence[Mesh],
    pairs: Sequence[Pair],
    gt: GroundTruth | None = None,
    *,
    cycles: Sequence[tuple[int, ...]] = (),
    bijectivity: bool = True,
    max_gt_points: int | None = None,
    max_vertices: int | None = None,
    seed: int = 0,
    n_jobs: int | None = None,
    progress: Callable[[str], None] | None = None,
) -> dict[str, Evaluation]:
    """Measure every result on the same pairs, cycles, points and vertices.

    Parameters
    ----------
    results : label -> result; shape ``i`` of every result is ``meshes[i]``.
    meshes : the area-normalised meshes, by shape index (only those of ``pairs`` and
        ``cycles`` are read).
    pairs : ``(i, j)``: the map ``T_ij`` is evaluated against the truth (with ``gt``) and
        for bijectivity (``T_ji o T_ij`` on ``S_i``).
    gt : ground truth; ``None``: no accuracy, only consistency.
    cycles : tuples ``(a, b, c, ...)`` of shapes: the maps ``a -> b -> c -> ... -> a``.
    bijectivity : measure the bijectivity of ``pairs`` (``False``: accuracy and cycles only).
    max_gt_points : ground-truth points per pair (seeded, :func:`gt_subset`; ``None``: all).
    max_vertices : vertices per shape for bijectivity and cycles (seeded,
        :func:`vertex_subset`; ``None``: all).
    seed : seed of both subsets.
    n_jobs : threads of each nearest-neighbour search (embedding results).
    progress : called with one line of text after each long step.

    Returns
    -------
    ``{label: Evaluation}``, in the order of ``results``.
    """
    say = progress or (lambda text: None)
    out = {label: Evaluation() for label in results}
    dense: dict[tuple[str, int, int], np.ndarray] = {}

    def image(label: str, i: int, j: int, verts: np.ndarray) -> np.ndarray:
        """Images on ``S_j`` of the vertices ``verts`` of ``S_i`` under result ``label``.

        On all vertices each dense map is computed once (errors, bijectivity and cycles reuse
        it); on a subset only the rows asked for are.  A missing map raises KeyError.
        """
        res = results[label]
        if max_vertices is not None:
            return res.p2p(i, j, vertices=verts, n_jobs=n_jobs)
        if (label, i, j) not in dense:
            dense[(label, i, j)] = res.p2p(i, j, n_jobs=n_jobs)
        return dense[(label, i, j)][verts]

    def along(label: str, path: Sequence[int], verts: np.ndarray) -> np.ndarray:
        """Images of ``verts`` of ``S_path[0]`` along the maps of ``path`` (composition)."""
        for i, j in zip(path[:-1], path[1:], strict=True):
            uniq, inv = np.unique(verts, return_inverse=True)
            verts = image(label, i, j, uniq)[inv]
        return verts

    if gt is not None:
        by_target: dict[int, list[Pair]] = {}
        for i, j in pairs:
            by_target.setdefault(j, []).append((i, j))
        targets, batches, keys = [], [], []
        for j, group in by_target.items():
            jobs: list[_Job] = []
            for i, _ in group:
                ids_i, ids_j = gt.correspondence(i, j)
                sub = gt_subset(len(ids_i), max_gt_points, gt.exclude, seed)
                sym = gt.mirrored(i, j)[sub] if gt.mirrored is not None else None
                for label in results:
                    try:
                        img = image(label, i, j, ids_i[sub])
                    except KeyError:
                        continue
                    jobs.append((label, img, ids_j[sub], sym))
                    keys.append((label, (i, j)))
            targets.append(meshes[j])
            batches.append(jobs)
        errs = [e for batch in _all_target_errors(targets, batches, gt.exact, say) for e in batch]
        for (label, pair), (e, es) in zip(keys, errs, strict=True):
            out[label].errors.append((pair, e))
            if es is not None:
                out[label].symmetric_errors.append((pair, es))
    rows: dict[int, np.ndarray] = {}

    def rows_of(i: int) -> np.ndarray:
        if i not in rows:
            rows[i] = vertex_subset(meshes[i].n_vertices, max_vertices, seed, i)
        return rows[i]

    for label, ev in out.items():
        for i, j in pairs if bijectivity else ():
            try:
                back = along(label, [i, j, i], rows_of(i))
            except KeyError:
                continue
            ev.bijectivity.append(((i, j), float(return_error(meshes[i], rows_of(i), back).mean())))
        for cycle in cycles:
            a = cycle[0]
            try:
                loop = along(label, [*cycle, a], rows_of(a))
            except KeyError:
                continue
            ev.cycles.append(
                (tuple(cycle), float(return_error(meshes[a], rows_of(a), loop).mean()))
            )
        say(f"consistency: {label} done")
    return out


def ground_truth_map(domain: Mesh, ids_domain: np.ndarray, ids_codomain: np.ndarray) -> np.ndarray:
    """The ground-truth map ``domain -> codomain`` on every vertex, from its points.

    Vertex ``ids_domain[t]`` goes to ``ids_codomain[t]``; every other vertex goes where its
    nearest ground-truth point (Euclidean, on the domain) goes.

    Parameters
    ----------
    domain : mesh with ``n_d`` vertices.
    ids_domain, ids_codomain : int ``(p,)``, corresponding vertices of the two shapes.

    Returns
    -------
    int64 ``(n_d,)``: the vertex of the codomain each vertex of the domain goes to.
    """
    ids_domain = np.asarray(ids_domain, dtype=np.int64)
    nearest = cKDTree(domain.vertices[ids_domain]).query(domain.vertices)[1]
    return np.asarray(ids_codomain, dtype=np.int64)[nearest]
