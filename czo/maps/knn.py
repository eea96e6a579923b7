"""Exact nearest neighbours in 20–200 dimensions by blocked BLAS.

For queries ``X (n_x, d)`` and points ``Y (n_y, d)`` the nearest point minimises
``||y||^2 - 2 x.y``.  Appending a column to each side turns that into one matrix product
``[X, 1] @ [-2 Y, ||y||^2].T`` per tile, so the work is a GEMM plus one ``argmin`` pass.
Query-row by point-column tiles keep the score block in cache and memory bounded.

Exact search, because trees are slower at these dimensions and approximate indexes lose
recall on cross-shape spectral embeddings (measurements: docs/benchmarks.md, "Design
measurements").  Spectral embeddings of a surface are a 2-manifold in their 20–200
dimensions, though: :func:`nearest_neighbors_pruned` groups the points by surface patches
(:class:`Patches`) and skips, by the triangle inequality, every patch that cannot hold a
query's nearest point, with the same minimiser as the full search.

``dtype=np.float64`` (default) is exact up to float64 rounding of the expansion (relative
~1e-12 of ``||y||^2``); ``dtype=np.float32`` is about twice as fast but can swap near-ties.
"""

from __future__ import annotations

import os
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from czo.parallel import blas_threads
from czo.validation import check_indices

__all__ = [
    "PRUNE_MIN_POINTS",
    "Patches",
    "patches_from_positions",
    "patches_from_seeds",
    "nearest_neighbors",
    "nearest_neighbors_checked",
    "nearest_neighbors_pruned",
    "mutual_nearest_neighbors",
    "mutual_nearest_neighbors_pruned",
]

# A 256 x 1024 score block, 2 MiB in float64: in a core's L2 for the argmin pass (retuned on
# ZoomOut's 1000-sample and 5k-vertex searches at d = 20-100: docs/benchmarks.md).
_ROWS = 256
_COLS = 1024
# Score tiles of mutual_nearest_neighbors: 2 MiB, in cache for both argmin passes.
_TILE_BYTES = 1 << 21
# Below this many distance evaluations thread start-up costs more than it saves.
_PARALLEL_MIN = 2_000_000
# nearest_neighbors_pruned: query rows whose distances to every patch representative are
# scored at once (a float32 block of 256 x n_patches), and rows that share one candidate
# list (the patches any of them may need; tuned on camel_gallop, docs/benchmarks.md).
_PRUNE_BLOCK = 256
_PRUNE_TILE = 32

PRUNE_MIN_POINTS = 3000
"""Least number of vertices for which :func:`czo.geometry.shape.mesh_patches` gives
patches, so that the callers search those shapes pruned: on generated 1k–5k-vertex shapes at
``d = 90`` (float32, one direction) the pruned search took 2.0× the full search's time at
1063 points, 0.94× at 2125, 0.52× at 3188; two pruned searches against one score matrix
both ways 1.7×, 1.65×, 0.82× (docs/benchmarks.md, "Pruned nearest neighbours")."""


def _jobs(n_jobs: int | None, n_x: int, n_y: int) -> int:
    """Threads of a search: ``n_jobs``, or by default the cores for an ``n_x x n_y`` search of
    at least :data:`_PARALLEL_MIN` scores and one thread below."""
    if n_jobs is not None:
        return n_jobs
    return os.cpu_count() or 1 if n_x * n_y >= _PARALLEL_MIN else 1


def _over_row_tiles(
    tile: Callable[..., None],
    starts: range,
    n_jobs: int,
    buf_shape: tuple[int, int],
    dtype: type,
) -> None:
    """Run ``tile(start)`` for every row tile: on ``n_jobs`` threads (BLAS at one thread
    each, a score buffer per call), or in turn with one ``buf_shape`` score buffer for all
    tiles, ``tile(start, buf)`` (a fresh one per tile costs page faults)."""
    if n_jobs > 1 and len(starts) > 1:
        with blas_threads(1), ThreadPoolExecutor(n_jobs) as pool:
            list(pool.map(tile, starts))
    else:
        buf = np.empty(buf_shape, dtype=dtype)
        for start in starts:
            tile(start, buf)


def nearest_neighbors(
    X: np.ndarray,
    Y: np.ndarray,
    *,
    dtype: type = np.float64,
    n_jobs: int | None = None,
    return_distances: bool = False,
) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """Index of the nearest row of ``Y`` for every row of ``X``.

    Parameters
    ----------
    X : ndarray, shape (n_x, d)
        Queries.
    Y : ndarray, shape (n_y, d)
        Points searched.
    dtype : np.float64 (exact) or np.float32 (faster).
    n_jobs : threads over query tiles (BLAS limited to one thread each while they run).
        ``None``: all cores for large problems, one call otherwise.  Pass 1 when calling
        from inside a worker pool.
    return_distances : also return the Euclidean distances.

    Returns
    -------
    idx : ndarray, shape (n_x,), int64
    dist : ndarray, shape (n_x,), float64 (only with ``return_distances``)

    Examples
    --------
    >>> import numpy as np
    >>> nearest_neighbors(np.array([[0.0, 0.1], [2.0, 2.0]]), np.eye(2) * 2)
    array([0, 1])
    """
    X = np.asarray(X)
    Y = np.asarray(Y)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[1] != Y.shape[1]:
        raise ValueError(f"nearest_neighbors: shapes {X.shape} and {Y.shape} do not match")
    if Y.shape[0] == 0:
        raise ValueError("nearest_neighbors: no points to search")
    n_x, d = X.shape
    n_y = Y.shape[0]
    dtype = np.dtype(dtype)
    Xa = np.empty((n_x, d + 1), dtype=dtype)
    Xa[:, :d] = X
    Xa[:, d] = 1.0
    # Column tiles of the point side, each contiguous (d+1, c): every product is a plain GEMM
    # whose (r, c) score block stays in cache for the argmin pass.
    Yt = np.empty((d + 1, n_y), dtype=dtype)
    Yt[:d] = -2.0 * Y.T
    Yt[d] = np.einsum("ij,ij->i", Y, Y)
    col_tiles = [np.ascontiguousarray(Yt[:, s : s + _COLS]) for s in range(0, n_y, _COLS)]
    idx = np.empty(n_x, dtype=np.int64)

    def rows(start: int, buf: np.ndarray | None = None) -> None:
        stop = min(start + _ROWS, n_x)
        q = Xa[start:stop]
        best = np.full(stop - start, np.inf, dtype=dtype)
        best_idx = np.zeros(stop - start, dtype=np.int64)
        if buf is None:
            buf = np.empty((stop - start, min(_COLS, n_y)), dtype=dtype)
        buf = buf[: stop - start]
        ar = np.arange(stop - start)
        for t, Yc in enumerate(col_tiles):
            block = buf[:, : Yc.shape[1]]
            np.matmul(q, Yc, out=block)
            a = block.argmin(axis=1)
            v = block[ar, a]
            better = v < best
            best[better] = v[better]
            best_idx[better] = a[better] + t * _COLS
        idx[start:stop] = best_idx

    _over_row_tiles(
        rows,
        range(0, n_x, _ROWS),
        _jobs(n_jobs, n_x, n_y),
        (min(_ROWS, n_x), min(_COLS, n_y)),
        dtype,
    )
    if not return_distances:
        return idx
    diff = np.asarray(X, dtype=np.float64) - np.asarray(Y, dtype=np.float64)[idx]
    return idx, np.sqrt(np.einsum("ij,ij->i", diff, diff))


def nearest_neighbors_checked(
    X: np.ndarray, Y: np.ndarray, *, n_jobs: int | None = None
) -> np.ndarray:
    """:func:`nearest_neighbors` in float64 at about float32's cost: float32 scores, the
    near-ties of each row scored again in float64.

    The scores ``||y||^2 - 2 x.y`` of a tile of query rows against every point come from
    one float32 GEMM.  Rounding the inputs to float32 and the float32 dot products move a
    score by at most ``B = (d + 4) u (2 ||x|| max ||y|| + max ||y||^2)`` (``u = 2^-24``),
    so the float64 minimiser of a row lies within ``2 B`` of the row's float32 minimum.
    Where that interval holds another point (a near-tie, rare between distinct points),
    those points are scored in float64 and the lowest wins (ties: the lower index).  The
    result is the float64 nearest neighbour up to float64 rounding of exact near-ties.

    Parameters
    ----------
    X : (n_x, d) queries.
    Y : (n_y, d) points searched.
    n_jobs : threads over row tiles, as in :func:`nearest_neighbors`.

    Returns
    -------
    idx : (n_x,) int64
    """
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[1] != Y.shape[1]:
        raise ValueError(f"nearest_neighbors_checked: shapes {X.shape} and {Y.shape} do not match")
    if Y.shape[0] == 0:
        raise ValueError("nearest_neighbors_checked: no points to search")
    n_x, d = X.shape
    n_y = Y.shape[0]
    yy = np.einsum("ij,ij->i", Y, Y)
    Xa = np.empty((n_x, d + 1), dtype=np.float32)
    Xa[:, :d] = X
    Xa[:, d] = 1.0
    Ya = np.empty((d + 1, n_y), dtype=np.float32)
    Ya[:d] = -2.0 * Y.T
    Ya[d] = yy
    y_max = float(yy.max())
    bound = (d + 4) * 2.0**-24 * (2.0 * np.sqrt(np.einsum("ij,ij->i", X, X) * y_max) + y_max)
    rows = max(8, _TILE_BYTES // (4 * n_y))
    idx = np.empty(n_x, dtype=np.int64)

    def search(start: int, buf: np.ndarray | None = None) -> None:
        stop = min(start + rows, n_x)
        if buf is None:
            buf = np.empty((min(rows, n_x), n_y), dtype=np.float32)
        block = buf[: stop - start]
        np.matmul(Xa[start:stop], Ya, out=block)
        a = block.argmin(axis=1)
        ar = np.arange(stop - start)
        # Rounded up, so that the float32 comparison keeps every point within 2 B.
        thr = np.nextafter((block[ar, a] + 2.0 * bound[start:stop]).astype(np.float32), np.inf)
        idx[start:stop] = a
        # A near-tie: the second smallest score is within 2 B too.
        block[ar, a] = np.inf
        near = np.flatnonzero(block.min(axis=1) <= thr)
        if near.size:
            block[near, a[near]] = -np.inf  # back among the candidates
            r, c = np.nonzero(block[near] <= thr[near, None])
            q = start + near[r]
            exact = yy[c] - 2.0 * np.einsum("ij,ij->i", X[q], Y[c])
            order = np.lexsort((c, exact, r))  # by row, then score, then index
            first = order[np.r_[True, r[order][1:] != r[order][:-1]]]
            idx[q[first]] = c[first]

    _over_row_tiles(
        search, range(0, n_x, rows), _jobs(n_jobs, n_x, n_y), (min(rows, n_x), n_y), np.float32
    )
    return idx


def mutual_nearest_neighbors(
    X: np.ndarray, Y: np.ndarray, *, dtype: type = np.float64, n_jobs: int | None = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbours both ways from one score matrix (half the work of two searches).

    The scores ``||y||^2 - 2 x.y`` come from one GEMM per tile of query rows, with the norms
    folded into it (an extra column, as in :func:`nearest_neighbors`), and both argmins are
    taken while the tile is in cache: about 4x faster than full score matrices, which made
    the search memory-bound.  Ties go to the lower index, as with a global ``argmin``.

    Parameters
    ----------
    X : (n_x, d), Y : (n_y, d)
    dtype : arithmetic of the scores: np.float64 (exact up to rounding of the expansion) or
        np.float32 (faster; near-ties may go the other way).
    n_jobs : threads over contiguous ranges of query rows (BLAS limited to one thread each
        while they run); each keeps its own column minima, merged in row order, so the maps
        are the same for every ``n_jobs``.  Default 1 (the refinement calls it from inside
        its pool); ``None``: all cores for large problems.

    Returns
    -------
    x_to_y : (n_x,) int64, nearest row of ``Y`` for each row of ``X``
    y_to_x : (n_y,) int64, nearest row of ``X`` for each row of ``Y``
    """
    X = np.asarray(X, dtype=np.float64)
    Y = np.asarray(Y, dtype=np.float64)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[1] != Y.shape[1]:
        raise ValueError(f"mutual_nearest_neighbors: shapes {X.shape} and {Y.shape} differ")
    dtype = np.dtype(dtype)
    n_x, d = X.shape
    n_y = Y.shape[0]
    Ya = np.empty((d + 1, n_y), dtype=dtype)
    Ya[:d] = -2.0 * Y.T
    Ya[d] = np.einsum("ij,ij->i", Y, Y)
    Xa = np.empty((n_x, d + 1), dtype=dtype)
    Xa[:, :d] = X
    Xa[:, d] = 1.0
    xx = np.einsum("ij,ij->i", X, X).astype(dtype)
    rows = max(8, _TILE_BYTES // (dtype.itemsize * max(n_y, 1)))
    x_to_y = np.empty(n_x, dtype=np.int64)

    def search(lo: int, hi: int) -> tuple[np.ndarray, np.ndarray]:
        """Rows ``lo:hi``: their maps into ``x_to_y``; the column minima over them."""
        buf = np.empty((min(rows, hi - lo), n_y), dtype=dtype)
        y_to_x = np.zeros(n_y, dtype=np.int64)
        best = np.full(n_y, np.inf, dtype=dtype)
        for start in range(lo, hi, rows):
            stop = min(start + rows, hi)
            block = buf[: stop - start]
            np.matmul(Xa[start:stop], Ya, out=block)  # ||y||^2 - 2 x.y: the row objective
            x_to_y[start:stop] = block.argmin(axis=1)
            block += xx[start:stop, None]  # ||x||^2 - 2 x.y (+ ||y||^2): the column objective
            if start == lo:  # every column improves on inf
                y_to_x[:] = block.argmin(axis=0) + start
                best[:] = block[y_to_x - start, np.arange(n_y)]
                continue
            # Column minima by a row-wise reduction (an argmin down the columns transposes
            # the tile); the row of the minimum only where it improves on the earlier
            # tiles, after the first few tiles a small share of the columns.
            better = np.flatnonzero(block.min(axis=0) < best)
            if better.size:
                sub = block.T[better]  # (n_better, rows), rows contiguous
                a = sub.argmin(axis=1)
                best[better] = sub[np.arange(better.size), a]
                y_to_x[better] = a + start
        return best, y_to_x

    n_jobs = _jobs(n_jobs, n_x, n_y)
    n_parts = max(1, min(n_jobs, -(-n_x // rows)))
    if n_parts == 1:
        return x_to_y, search(0, n_x)[1]
    # Ranges of whole tiles, merged in row order with a strict `<`: ties keep the lower row,
    # exactly as one pass over all tiles does.
    bounds = [rows * round(t * n_x / (rows * n_parts)) for t in range(n_parts)] + [n_x]
    with blas_threads(1), ThreadPoolExecutor(n_parts) as pool:
        parts = list(pool.map(search, bounds[:-1], bounds[1:]))
    best, y_to_x = parts[0]
    for v, idx in parts[1:]:
        better = v < best
        best[better] = v[better]
        y_to_x[better] = idx[better]
    return x_to_y, y_to_x


def _permutation(idx: np.ndarray, where: str, n: int | None = None) -> np.ndarray:
    """``idx`` as int64 if it holds each of ``0 .. n - 1`` once (``n`` default its length):
    :func:`czo.validation.check_indices`, then no value twice."""
    n = len(idx) if n is None else n
    idx = check_indices(idx, n, where, length=n)
    if not (np.bincount(idx, minlength=n) == 1).all():
        raise ValueError(f"{where}: must be a permutation of 0..{n - 1} (a value repeats)")
    return idx


@dataclass(frozen=True, eq=False)
class Patches:
    """A partition of the rows of a point set into compact groups, each with a
    representative row: the index of :func:`nearest_neighbors_pruned`.

    Build it with :func:`patches_from_positions` or :func:`patches_from_seeds`.  Any
    partition gives the exact nearest neighbours; compact groups (a surface cut into
    patches of about eight vertices) let the search skip most of them.

    Attributes
    ----------
    order : (n,) int64
        The rows, patch after patch.
    starts : (n_patches + 1,) int64
        Patch ``p`` holds rows ``order[starts[p]:starts[p + 1]]``; none is empty.
    reps : (n_patches,) int64
        Position in ``order`` of each patch's representative (one of its own rows).
    """

    order: np.ndarray
    starts: np.ndarray
    reps: np.ndarray

    def __post_init__(self) -> None:
        order = _permutation(self.order, "Patches: order")
        starts = check_indices(self.starts, None, "Patches: starts")
        reps = check_indices(self.reps, None, "Patches: reps")
        n = order.size
        if (
            starts.size != reps.size + 1
            or starts[0] != 0
            or starts[-1] != n
            or (np.diff(starts) <= 0).any()
        ):
            raise ValueError("Patches: starts must rise from 0 to n, one more than the reps")
        if ((reps < starts[:-1]) | (reps >= starts[1:])).any():
            raise ValueError("Patches: each representative must lie in its own patch")
        object.__setattr__(self, "order", order)
        object.__setattr__(self, "starts", starts)
        object.__setattr__(self, "reps", reps)

    @property
    def n_points(self) -> int:
        return int(self.order.size)

    @property
    def n_patches(self) -> int:
        return int(self.reps.size)


def patches_from_seeds(positions: np.ndarray, seeds: np.ndarray) -> Patches:
    """:class:`Patches` of the rows of ``positions``: each row joins its nearest seed.

    Parameters
    ----------
    positions : (n, p)
        Where the rows lie, e.g. a mesh's vertices ``(n_vertices, 3)``: the patches should
        be compact in the embeddings that will be searched, which surface patches are.
    seeds : (n_patches,) int
        Distinct rows, the representatives (e.g. farthest-point samples).

    Returns
    -------
    Patches
    """
    positions = np.asarray(positions, dtype=np.float64)
    n = positions.shape[0]
    seeds = check_indices(seeds, n, "patches_from_seeds: seeds")
    if seeds.size == 0 or np.unique(seeds).size != seeds.size:
        raise ValueError("patches_from_seeds: seeds must be distinct row indices, at least one")
    label = cKDTree(positions[seeds]).query(positions)[1]
    label[seeds] = np.arange(seeds.size)  # a seed is its own patch's (ties between seeds)
    order = np.argsort(label, kind="stable")
    starts = np.searchsorted(label[order], np.arange(seeds.size + 1))
    where = np.empty(n, dtype=np.int64)
    where[order] = np.arange(n)
    return Patches(order, starts.astype(np.int64), where[seeds])


def patches_from_positions(positions: np.ndarray, n_patches: int) -> Patches:
    """About ``n_patches`` compact :class:`Patches` of the rows of ``positions``, in
    ``O(n log n)``.

    A grid is sized so that about ``n_patches`` of its cells hold rows; the row nearest the
    centroid of each such cell is a seed, and every row joins its nearest seed
    (:func:`patches_from_seeds`).  On 5k-vertex meshes the pruned search is as fast with
    these patches as with farthest-point seeds, which cost ``O(n n_patches)``
    (docs/benchmarks.md, "Pruned nearest neighbours").

    Parameters
    ----------
    positions : (n, p)
        Where the rows lie, e.g. a mesh's vertices ``(n_vertices, 3)``.
    n_patches : wanted number of patches (at least 1; the result is within about 15 %).

    Returns
    -------
    Patches
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[0] == 0 or not np.isfinite(pos).all():
        raise ValueError("patches_from_positions: positions must be a finite (n, p) array, n >= 1")
    target = max(1, min(int(n_patches), pos.shape[0]))
    low = pos.min(axis=0)
    span = float((pos.max(axis=0) - low).max()) or 1.0
    size = span / np.sqrt(target)  # a surface fills about (span / size)^2 cells
    for _ in range(6):
        cells = np.floor((pos - low) / size).astype(np.int64)
        extent = cells.max(axis=0) + 1
        if float(np.prod(extent.astype(np.float64))) < 2.0**62:  # one integer per cell
            key = np.ravel_multi_index(cells.T, extent)
            label = np.unique(key, return_inverse=True)[1].ravel()
        else:
            label = np.unique(cells, axis=0, return_inverse=True)[1].ravel()
        count = int(label.max()) + 1
        if abs(count - target) <= 0.15 * target:
            break
        size *= np.sqrt(count / target)
    sizes = np.bincount(label, minlength=count)
    centroid = np.stack([np.bincount(label, c, minlength=count) for c in pos.T], axis=1)
    centroid /= sizes[:, None]
    off = np.einsum("ij,ij->i", pos - centroid[label], pos - centroid[label])
    by_cell = np.lexsort((off, label))  # each cell's rows, nearest its centroid first
    first = np.searchsorted(label[by_cell], np.arange(count))
    return patches_from_seeds(pos, by_cell[first])


def nearest_neighbors_pruned(
    X: np.ndarray,
    Y: np.ndarray,
    patches: Patches,
    *,
    query_order: np.ndarray | None = None,
    dtype: type = np.float32,
    n_jobs: int | None = 1,
) -> np.ndarray:
    """:func:`nearest_neighbors` of ``X`` in ``Y``, skipping the patches of ``Y`` that cannot
    hold the nearest point.

    Every query is first scored against the patches' representatives ``r`` (one float32
    product).  With ``u`` the distance to the nearest representative, a patch of radius
    ``rho`` around ``r`` can hold a point nearer than ``u`` only if ``||x - r|| - rho <= u``
    (triangle inequality); the others are skipped.  The float32 scores are widened by
    their rounding bound (as in :func:`nearest_neighbors_checked`), so no patch holding the
    nearest point is skipped, and the candidates are scored in ``dtype``.  In float64 the
    result is :func:`nearest_neighbors`' up to rounding of exact ties; in float32 the
    candidates' products are blocked differently from the full float32 search's, so
    near-ties may go the other way (1–23 of 30000 images on camel_gallop).  Queries are
    taken in tiles of consecutive rows of ``query_order`` (queries near each other in a tile
    share their candidates: pass the query shape's own :attr:`Patches.order`).

    On spectral embeddings of 5k-vertex shapes at ``d = 30–100``, with patches of about
    eight vertices (:func:`czo.geometry.shape.mesh_patches`), the search takes about half
    the time of the full float32 search, and a quarter to a third of the float64 one
    (docs/benchmarks.md, "Pruned nearest neighbours").

    Parameters
    ----------
    X : (n_x, d) queries.
    Y : (n_y, d) points searched.
    patches : :class:`Patches` of the rows of ``Y``.
    query_order : (n_x,) a permutation of the queries, the order of the tiles (default: as
        given).
    dtype : arithmetic of the candidates' scores, np.float32 (default, as the dense maps use)
        or np.float64 (exact).
    n_jobs : threads over blocks of queries (BLAS at one thread each); ``None``: all cores
        for large problems.

    Returns
    -------
    idx : (n_x,) int64

    Raises
    ------
    ValueError
        Shapes that do not match, patches of another point count, a ``query_order`` that
        is no permutation, or NaN / inf in ``X`` or ``Y``.
    """
    X = np.asarray(X)
    Y = np.asarray(Y)
    if X.ndim != 2 or Y.ndim != 2 or X.shape[1] != Y.shape[1]:
        raise ValueError(f"nearest_neighbors_pruned: shapes {X.shape} and {Y.shape} do not match")
    n_x, d = X.shape
    n_y = Y.shape[0]
    if n_y == 0:
        raise ValueError("nearest_neighbors_pruned: no points to search")
    if patches.n_points != n_y:
        raise ValueError(
            f"nearest_neighbors_pruned: patches of {patches.n_points} points for {n_y} rows of Y"
        )
    dtype = np.dtype(dtype)
    if query_order is None:
        qorder = np.arange(n_x)
    else:
        qorder = _permutation(query_order, "nearest_neighbors_pruned: query_order", n_x)
    # NaN or inf would void the bounds (the full search returns garbage for them too).
    if not (np.isfinite(X).all() and np.isfinite(Y).all()):
        raise ValueError("nearest_neighbors_pruned: queries and points must be finite")
    order, starts, reps = patches.order, patches.starts, patches.reps
    sizes = np.diff(starts)
    n_patches = reps.size
    label = np.repeat(np.arange(n_patches), sizes)  # patch of each point, in patch order
    rep_rows = order[reps]
    # Points as rows [-2 y, ||y||^2] (in their own order: no gather of Y), for the
    # candidates' gathers.
    points = np.empty((n_y, d + 1), dtype=dtype)
    np.multiply(Y, -2.0, out=points[:, :d])
    neg2y = points[:, :d]
    yy = np.einsum("ij,ij->i", neg2y, neg2y, dtype=np.float64) / 4.0
    points[:, d] = yy
    y_max = float(yy.max())
    # Radii about the representatives, widened by the float32 rounding of Y (<= 2 u ||y||).
    rep_of = np.empty(n_y, dtype=np.int64)
    rep_of[order] = np.repeat(rep_rows, sizes)
    dev = neg2y - neg2y[rep_of]
    dev2 = np.einsum("ij,ij->i", dev, dev, dtype=np.float64)[order] / 4.0
    radius = np.sqrt(np.maximum.reduceat(dev2, starts[:-1]))
    radius = (radius * (1 + 1e-6) + 1e-6 * np.sqrt(y_max)).astype(np.float32)
    rep_cols = np.ascontiguousarray(points[rep_rows].T, dtype=np.float32)  # (d + 1, n_patches)
    idx = np.empty(n_x, dtype=np.int64)

    def block(b0: int) -> None:
        rows = qorder[b0 : b0 + _PRUNE_BLOCK]
        n_b = rows.size
        queries = np.empty((n_b, d + 1), dtype=dtype)
        queries[:, :d] = X[rows]
        queries[:, d] = 1.0
        q32 = queries if dtype == np.float32 else queries.astype(np.float32)
        xx = np.einsum("ij,ij->i", q32[:, :d], q32[:, :d], dtype=np.float64)
        # Bound on the float32 error of ||x - r||^2 = ||x||^2 + ||r||^2 - 2 x.r (inputs
        # rounded to float32 too).
        err = ((d + 4) * 2.0**-24 * (2.0 * np.sqrt(xx * y_max) + y_max + xx)).astype(np.float32)
        err = err[:, None]
        dist2 = q32 @ rep_cols
        dist2 += xx.astype(np.float32)[:, None]
        # Nearest representative: an upper bound on the nearest point's distance.
        reach = np.sqrt(dist2.min(axis=1, keepdims=True) + err)
        reach = reach + radius
        reach *= reach
        reach += err
        reach *= 1 + 1e-5  # and the rounding of these few operations
        keep = dist2 <= reach  # sqrt(dist2 - err) - radius <= the upper bound
        n_tiles = -(-n_b // _PRUNE_TILE)
        if n_tiles * _PRUNE_TILE > n_b:
            keep = np.vstack([keep, np.zeros((n_tiles * _PRUNE_TILE - n_b, n_patches), bool)])
        wanted = keep.reshape(n_tiles, _PRUNE_TILE, n_patches).any(axis=1)
        for t in range(n_tiles):
            t0 = t * _PRUNE_TILE
            cand = order[np.flatnonzero(wanted[t][label])]
            scores = queries[t0 : t0 + _PRUNE_TILE] @ np.take(points, cand, axis=0).T
            idx[rows[t0 : t0 + _PRUNE_TILE]] = cand[scores.argmin(axis=1)]

    starts_q = range(0, n_x, _PRUNE_BLOCK)
    n_jobs = _jobs(n_jobs, n_x, n_y)
    if n_jobs > 1 and len(starts_q) > 1:
        with blas_threads(1), ThreadPoolExecutor(n_jobs) as pool:
            list(pool.map(block, starts_q))
    else:
        for b0 in starts_q:
            block(b0)
    return idx


def mutual_nearest_neighbors_pruned(
    X: np.ndarray,
    Y: np.ndarray,
    patches_x: Patches | None,
    patches_y: Patches | None,
    *,
    dtype: type = np.float32,
    n_jobs: int | None = 1,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest neighbours both ways between two point sets that may have :class:`Patches`.

    With patches on both sides, a search each way pruned by the other side's patches, the
    queries in their own patch order (:func:`nearest_neighbors_pruned`; for camel_gallop's
    5k-vertex embeddings the two took 75 ms against one score matrix's 99 ms:
    docs/benchmarks.md, "Pruned nearest neighbours"); otherwise one score matrix both ways
    (:func:`mutual_nearest_neighbors`).  The same minimisers in float64; in float32 the two
    ways may break near-ties differently.

    Parameters
    ----------
    X : (n_x, d), Y : (n_y, d)
    patches_x, patches_y : :class:`Patches` of the rows of ``X`` and ``Y``, or ``None``.
    dtype : arithmetic of the scores, np.float32 (default) or np.float64.
    n_jobs : threads, as in :func:`nearest_neighbors_pruned`.

    Returns
    -------
    x_to_y : (n_x,) int64
    y_to_x : (n_y,) int64
    """
    if patches_x is None or patches_y is None:
        return mutual_nearest_neighbors(X, Y, dtype=dtype, n_jobs=n_jobs)
    return (
        nearest_neighbors_pruned(
            X, Y, patches_y, query_order=patches_x.order, dtype=dtype, n_jobs=n_jobs
        ),
        nearest_neighbors_pruned(
            Y, X, patches_x, query_order=patches_y.order, dtype=dtype, n_jobs=n_jobs
        ),
    )
