"""Geodesic distances on triangle meshes for evaluation (heat method).

:class:`GeodesicSolver` wraps :class:`potpourri3d.MeshHeatMethodDistanceSolver` with
``use_robust=True`` (intrinsic Delaunay triangulation with mollification), built once per
mesh so that its two sparse factorisations are reused for every distance field.  The robust
variant matters on meshes with negative cotangent weights, where the plain heat method is
far off (docs/benchmarks.md, "Design measurements").

Memory stays ``O(block * n)``: distance fields are computed and consumed a block at a time,
never as an ``n x n`` matrix.  An optional LRU cache of distance fields (``cache_bytes``)
lets repeated evaluations against the same shape (e.g. every test pair with the same
target, whose ground-truth vertices are always the same) reuse fields.

potpourri3d has no batched multi-field call (``compute_distance_multisource`` is the
distance to a *set*); a hand-written multi-right-hand-side heat method was no faster and
lacks the intrinsic-Delaunay robustness, so this wrapper is it.
"""

from __future__ import annotations

from collections import OrderedDict

import numpy as np
import potpourri3d as pp3d

from czo.geometry.mesh import Mesh
from czo.validation import check_indices

__all__ = ["GeodesicSolver"]

# Distance fields held at once in pairwise(): bounds its working memory to about this.
_BLOCK_BYTES = 64 * 2**20


class GeodesicSolver:
    """Heat-method geodesic distances on one mesh, factorised once.

    Parameters
    ----------
    mesh : the mesh; distances are in its units (``mesh.vertices`` as given).
    t_coef : heat-method time step, as a multiple of the squared mean edge length.
    cache_bytes : keep up to this many bytes of distance fields (float64 rows of
        ``8 * n_vertices`` bytes each), least recently used dropped first; 0 disables.
        Holding the fields of all ground-truth vertices of a 5k-vertex shape (about 3.5k
        unique) takes about 150 MB.

    Notes
    -----
    Heat-method distances are symmetric only up to discretisation error (typically well
    under 1 % of the distance), so :meth:`pairwise` may use either end of a pair as source.
    """

    def __init__(self, mesh: Mesh, t_coef: float = 1.0, cache_bytes: int = 0) -> None:
        self.mesh = mesh
        self.n_vertices = mesh.n_vertices
        self._solver = pp3d.MeshHeatMethodDistanceSolver(
            np.ascontiguousarray(mesh.vertices, dtype=np.float64),
            np.ascontiguousarray(mesh.faces, dtype=np.int64),
            t_coef=t_coef,
            use_robust=True,
        )
        self._cache_rows = int(cache_bytes) // (8 * self.n_vertices)
        self._cache: OrderedDict[int, np.ndarray] = OrderedDict()
        self._flip = None  # edge-flip solver for exact_pairwise, built on first use
        self._exact: dict[tuple[int, int], float] = {}  # its distances, by vertex pair

    def __repr__(self) -> str:
        return f"GeodesicSolver(mesh={self.mesh.name!r}, n_vertices={self.n_vertices})"

    def _check_pairs(self, a_ids, b_ids) -> tuple[np.ndarray, np.ndarray]:
        a_ids = self._check_ids(a_ids, "a_ids")
        b_ids = self._check_ids(b_ids, "b_ids")
        if a_ids.shape != b_ids.shape:
            raise ValueError(
                f"{self.mesh.name}: a_ids and b_ids differ in length "
                f"({a_ids.shape[0]} vs {b_ids.shape[0]})"
            )
        return a_ids, b_ids

    def _check_ids(self, ids: np.ndarray, what: str) -> np.ndarray:
        return check_indices(ids, self.n_vertices, f"{self.mesh.name}: {what}")

    def _field(self, v: int) -> np.ndarray:
        row = self._cache.get(v)
        if row is not None:
            self._cache.move_to_end(v)
            return row
        row = self._solver.compute_distance(v)
        if self._cache_rows:
            self._cache[v] = row
            if len(self._cache) > self._cache_rows:
                self._cache.popitem(last=False)
        return row

    def distances_from(self, sources: np.ndarray) -> np.ndarray:
        """Distance fields from each source vertex.

        Parameters
        ----------
        sources : ndarray, shape (s,), int, 0-based vertex ids.

        Returns
        -------
        dist : ndarray, shape (s, n_vertices), float64
            ``dist[k, v]`` is the geodesic distance from ``sources[k]`` to vertex ``v``.
        """
        sources = self._check_ids(sources, "sources")
        out = np.empty((sources.shape[0], self.n_vertices))
        for k, v in enumerate(sources.tolist()):
            out[k] = self._field(v)
        return out

    def exact_pairwise(self, a_ids: np.ndarray, b_ids: np.ndarray) -> np.ndarray:
        """Polyhedral geodesic distances ``d(a_ids[t], b_ids[t])``, one path per pair.

        Uses potpourri3d's edge-flip solver (Sharp & Crane 2020), which shortens the
        Dijkstra path to a straightest polyhedral geodesic: exact for the shortest path in
        that path's homotopy class, which is the global one on all but pathological pairs.
        About 1 ms a pair on a 5k-vertex mesh: cheap for landmark ground truth, where the
        heat method's smoothing (a few percent) would dominate.

        Parameters
        ----------
        a_ids, b_ids : ndarray, shape (p,), int, 0-based vertex ids.

        Returns
        -------
        dist : ndarray, shape (p,), float64
        """
        a_ids, b_ids = self._check_pairs(a_ids, b_ids)
        if self._flip is None:
            self._flip = pp3d.EdgeFlipGeodesicSolver(
                np.ascontiguousarray(self.mesh.vertices, dtype=np.float64),
                np.ascontiguousarray(self.mesh.faces, dtype=np.int64),
            )
        out = np.zeros(a_ids.shape[0])
        for t, (a, b) in enumerate(zip(a_ids.tolist(), b_ids.tolist(), strict=True)):
            if a == b:
                continue
            # Consistent maps send many sources to the same vertex: each path is found once.
            key = (a, b) if a < b else (b, a)
            d = self._exact.get(key)
            if d is None:
                path = self._flip.find_geodesic_path(v_start=key[0], v_end=key[1])
                d = self._exact[key] = float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum())
            out[t] = d
        return out

    @property
    def caching(self) -> bool:
        """Whether distance fields are cached (``cache_bytes`` holds at least one)."""
        return self._cache_rows > 0

    def pairwise(self, a_ids: np.ndarray, b_ids: np.ndarray, sources: str = "auto") -> np.ndarray:
        """Distances between paired vertices, ``d(a_ids[t], b_ids[t])``.

        Each unique source vertex is solved once, a block at a time.

        Parameters
        ----------
        a_ids, b_ids : ndarray, shape (p,), int, 0-based vertex ids.
        sources : ``"auto"``: the side that needs fewer new distance fields (fewer unique
            vertices not in the cache; ties go to ``a_ids``); ``"a"`` or ``"b"``: that side,
            e.g. the one that recurs across calls, so that cached fields get reused.

        Returns
        -------
        dist : ndarray, shape (p,), float64
        """
        a_ids, b_ids = self._check_pairs(a_ids, b_ids)
        if sources not in ("auto", "a", "b"):
            raise ValueError(f"sources must be 'auto', 'a' or 'b', got {sources!r}")
        uniq, inverse = np.unique(a_ids, return_inverse=True)
        dst = b_ids
        if sources != "a":
            uniq_b, inverse_b = np.unique(b_ids, return_inverse=True)
            if sources == "b" or self._n_new(uniq_b) < self._n_new(uniq):
                uniq, inverse, dst = uniq_b, inverse_b, a_ids
        out = np.empty(a_ids.shape[0])
        # Pairs sorted by source, so each block of sources owns one contiguous slice.
        order = np.argsort(inverse, kind="stable")
        starts = np.searchsorted(inverse[order], np.arange(uniq.shape[0] + 1))
        block = max(1, _BLOCK_BYTES // (8 * self.n_vertices))
        for lo in range(0, uniq.shape[0], block):
            hi = min(lo + block, uniq.shape[0])
            fields = self.distances_from(uniq[lo:hi])
            sel = order[starts[lo] : starts[hi]]
            out[sel] = fields[inverse[sel] - lo, dst[sel]]
        return out

    def _n_new(self, uniq: np.ndarray) -> int:
        """Number of vertices in ``uniq`` whose field is not cached."""
        if not self._cache:
            return uniq.shape[0]
        return sum(1 for v in uniq.tolist() if v not in self._cache)
