"""Smallest eigenvectors of the latent block matrix ``W`` of a large network, in linear cost.

``W`` (``N x N``, ``N = n k``; :mod:`czo.sync.latent`) is never formed.  It is kept as its
``n`` diagonal ``k x k`` blocks and one ``k x k`` block per unordered pair of linked shapes,
so a product ``W X`` (``X`` of ``p`` columns) costs ``O((n + |E|) k^2 p)`` and the memory is
``O((n + |E|) k^2 + N p)``.  The solver is LOBPCG (Knyazev 2001) in the basis of Hetmaniuk
and Lehoucq (2006): ``X`` and the search directions ``P`` are orthonormal and mutually
orthogonal, built in coefficient space, so each iteration costs one product with the new
preconditioned residuals and ``O(N p^2)`` dense work, all split over row blocks with one
BLAS thread each.  ``[X | P | H]`` and its image live in two ``(N, 3 p)`` workspaces updated
in place (one product with the Rayleigh-Ritz coefficients each, no ``(N, p)`` temporaries:
allocating them cost more than the products on the 2-core machine).  The data may be kept
in float32 (``dtype`` of the operator, its preconditioner and the start block): the blocks
of ``W``, the preconditioner's blocks and the workspaces, with every sum over rows (Gram
matrices, norms) taken in float64; half the memory and about half the time of an
iteration, the same eigenvectors to float32 accuracy (docs/benchmarks.md).

Preconditioner (:class:`TwoLevelPreconditioner`), additive two-level:
``M r = D^-1 r + P_c (P_c^T W P_c)^-1 P_c^T r``.  ``D^-1`` inverts the ``k x k`` diagonal
blocks exactly.  The coarse space follows the structure of the wanted eigenvectors
(``Y_j ~ C_ij Y_i`` on every edge): the shape graph's maximum-weight spanning tree is cut
into connected clusters, and on each cluster the ``k`` coarse functions are the identity at
its root carried down the tree by the functional maps (``T_child = polar(C T_parent)``), so
one cluster's coarse block is a consistent latent basis of that cluster.  Clusters are
sized so that the coarse matrix has at most ``coarse_max`` rows; its Cholesky factor is
dense but small.  The same transports, taken from the root of the whole tree
(:meth:`TwoLevelPreconditioner.transported`), start the columns no previous solution covers.

Measured (FAUST_r, ``n k = 10^4``, tolerance ``1e-4``; docs/benchmarks.md): 18 iterations
with this preconditioner, 19 with block Jacobi alone, 13 with the exact inverse of ``W``: the
spectrum has no gap at ``k``, and its clustered top sets the count.  On a 1000-shape network
(``n k = 6 10^4``, ``k = 60``) the coarse space matters: 23 iterations with ``coarse_max =
1000``, 16 with 4000 (default), 12 with 12000 at twice the cost.  The transports and the
coarse matrix are built one tree level / one batch of blocks at a time.
"""

from __future__ import annotations

import threading
import warnings
from collections.abc import Callable, Mapping
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree

from czo.parallel import blas_threads

__all__ = [
    "RowBlocks",
    "LatentOperator",
    "tree_clusters",
    "polar_factors",
    "TwoLevelPreconditioner",
    "lobpcg_smallest",
]


class RowBlocks:
    """Dense algebra on ``(N, c)`` arrays split into row blocks, one BLAS thread per block.

    Parameters
    ----------
    bounds : ``(t + 1,)`` increasing row offsets, ``bounds[0] = 0``, ``bounds[-1] = N``.
    pool : threads running the blocks (``None``: one after the other).  Results do not
        depend on the pool: every sum over blocks is taken in block order.

    Notes
    -----
    Products that replace or update an array work in place on chunks of
    :data:`CHUNK_ROWS` rows, so that no ``(N, c)`` temporary is allocated (on this machine a
    fresh ``N x c`` temporary per product cost more than the product itself).
    """

    CHUNK_ROWS = 4096

    def __init__(self, bounds: np.ndarray, pool: ThreadPoolExecutor | None) -> None:
        self.bounds = np.asarray(bounds, dtype=np.int64)
        self.pool = pool

    def map(self, fn: Callable[[int, int], object]) -> list:
        """``[fn(lo, hi) for each block]`` in block order, with one BLAS thread each."""

        def one(t: int):
            with blas_threads(1):
                return fn(int(self.bounds[t]), int(self.bounds[t + 1]))

        blocks = range(len(self.bounds) - 1)
        if self.pool is None:
            return [one(t) for t in blocks]
        return list(self.pool.map(one, blocks))

    def chunks(self, fn: Callable[[int, int], None]) -> None:
        """``fn(lo, hi)`` on chunks of at most :data:`CHUNK_ROWS` rows of every block."""

        def run(lo: int, hi: int) -> None:
            for a in range(lo, hi, self.CHUNK_ROWS):
                fn(a, min(a + self.CHUNK_ROWS, hi))

        self.map(run)

    def chunk_sum(self, fn: Callable[[int, int], np.ndarray]) -> np.ndarray:
        """Sum of ``fn(lo, hi)`` over chunks of at most :data:`CHUNK_ROWS` rows, in float64
        (so the rounding error of float32 chunks does not grow with ``N``), in block order."""

        def part(lo: int, hi: int) -> np.ndarray:
            acc = np.array(fn(lo, min(lo + self.CHUNK_ROWS, hi)), dtype=np.float64)
            for a in range(lo + self.CHUNK_ROWS, hi, self.CHUNK_ROWS):
                acc += fn(a, min(a + self.CHUNK_ROWS, hi))
            return acc

        parts = self.map(part)
        return sum(parts[1:], parts[0])

    def gram(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``A^T B``, float64 ``(a, b)``, for ``A (N, a)`` and ``B (N, b)`` (float32 inputs
        by chunks, :meth:`chunk_sum`)."""
        if A.dtype == np.float64 and B.dtype == np.float64:
            parts = self.map(lambda lo, hi: A[lo:hi].T @ B[lo:hi])
            return sum(parts[1:], parts[0])
        return self.chunk_sum(lambda lo, hi: A[lo:hi].T @ B[lo:hi])

    def product(self, A: np.ndarray, C: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """``A C`` ``(N, c)`` for ``A (N, a)`` and ``C (a, c)``, into ``out`` (a view may do)."""
        out = np.empty((A.shape[0], C.shape[1]), dtype=A.dtype) if out is None else out
        C = C.astype(A.dtype, copy=False)
        self.map(lambda lo, hi: np.matmul(A[lo:hi], C, out=out[lo:hi]))
        return out

    def transform(self, A: np.ndarray, C: np.ndarray) -> None:
        """``A[:, :c] = A[:, :a] C`` in place for ``A (N, >= max(a, c))``, ``C (a, c)``."""
        a, c = C.shape
        C = C.astype(A.dtype, copy=False)

        def part(lo: int, hi: int) -> None:
            A[lo:hi, :c] = A[lo:hi, :a] @ C

        self.chunks(part)

    def copy(self, out: np.ndarray, A: np.ndarray) -> None:
        """``out[:] = A`` (``out`` may be a view of a wider array)."""
        self.map(lambda lo, hi: np.copyto(out[lo:hi], A[lo:hi]))

    def column_norms(self, A: np.ndarray) -> np.ndarray:
        """Euclidean norm of every column of ``A (N, a)`` (float64, :meth:`chunk_sum`)."""
        return np.sqrt(self.chunk_sum(lambda lo, hi: np.einsum("ij,ij->j", A[lo:hi], A[lo:hi])))

    def project_out(self, H: np.ndarray, Q: np.ndarray) -> None:
        """``H -= Q (Q^T H)`` in place (``Q (N, q)`` with orthonormal columns)."""
        coef = self.gram(Q, H).astype(H.dtype)

        def sub(lo: int, hi: int) -> None:
            H[lo:hi] -= Q[lo:hi] @ coef

        self.chunks(sub)

    def orthonormalize(
        self, H: np.ndarray, drop: float = 1e-10, out: np.ndarray | None = None
    ) -> np.ndarray:
        """Orthonormal basis of the columns of ``H (N, a)`` (SVQB; near-dependent ones
        dropped), written into the first columns of ``out`` (``(N, >= a)``) if given.

        A direction is dropped when its eigenvalue of the column-scaled Gram matrix is below
        ``drop`` times the largest, and at least ``1000 eps`` of ``H``'s dtype: float32
        columns that are dependent up to rounding (a block wider than the free space left
        by ``X`` and ``P``) look independent at ``1e-10`` and would break the orthogonality
        of the basis (a 3-shape network at ``k = 100``: 139 instead of 2.2 x 10^-3)."""
        G = self.gram(H, H)
        d = 1.0 / np.sqrt(np.maximum(np.diag(G), np.finfo(float).tiny))
        vals, vecs = np.linalg.eigh(G * d[:, None] * d[None, :])
        keep = vals > max(drop, 1e3 * np.finfo(H.dtype).eps) * vals[-1]
        C = (d[:, None] * vecs[:, keep]) / np.sqrt(vals[keep])
        return self.product(H, C, None if out is None else out[:, : C.shape[1]])


class LatentOperator:
    """``X -> W X`` from the blocks of ``W`` (Eq. 12 / :mod:`czo.sync.latent`).

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``; weights : ``{(i, j): omega_ij}``.
    n_shapes, k : ``W`` is ``(n_shapes k, n_shapes k)``.
    shape_bounds : ``(t + 1,)`` shape offsets of the row blocks handled by each thread.
    pool : threads (``None``: serial).
    dtype : precision of the stored blocks and of the products (``float32`` halves the
        memory and the time of a product; the result is returned in the precision of ``X``).

    Attributes
    ----------
    diag : ``(n, k, k)`` diagonal blocks ``W_ii`` (symmetric positive definite), ``dtype``.
    blocks : ``(e, k, k)`` block ``W_ab`` of each unordered linked pair ``a < b``
        (``W_ba = W_ab^T``), ``dtype``; pairs : ``(e, 2)`` the pairs ``(a, b)``.
    scale : mean diagonal entry of ``W``, the unit of residuals.

    Notes
    -----
    A product runs one thread per row block; block row ``i`` is ``W_ii X_i`` plus one
    ``(k, p)`` product per neighbour added to it, so there is no ``(e, k, p)`` temporary.
    """

    def __init__(
        self,
        fmaps: Mapping[tuple[int, int], np.ndarray],
        weights: Mapping[tuple[int, int], float],
        n_shapes: int,
        k: int,
        shape_bounds: np.ndarray,
        pool: ThreadPoolExecutor | None = None,
        dtype: type = np.float64,
    ) -> None:
        self.n, self.k = n_shapes, k
        self.dtype = np.dtype(dtype)
        self.rows = RowBlocks(shape_bounds, pool)
        index: dict[tuple[int, int], int] = {}
        for e in sorted({(min(i, j), max(i, j)) for i, j in fmaps}):
            index[e] = len(index)
        self.pairs = np.array(list(index), dtype=np.int64).reshape(-1, 2)
        self.blocks = np.zeros((len(index), k, k), dtype=self.dtype)
        self.diag = np.zeros((n_shapes, k, k), dtype=self.dtype)
        indeg = np.zeros(n_shapes)
        by_source: list[list[tuple[int, int]]] = [[] for _ in range(n_shapes)]
        for (i, j), C in fmaps.items():
            w = float(weights[(i, j)])
            indeg[j] += w
            by_source[i].append((i, j))
            if i < j:
                self.blocks[index[(i, j)]] -= w * C.T
            else:
                self.blocks[index[(j, i)]] -= w * C

        def gram(lo: int, hi: int) -> None:  # W_ii += sum_j omega_ij C_ij^T C_ij
            for i in range(lo, hi):
                acc = np.zeros((k, k))
                for e in by_source[i]:
                    C = np.asarray(fmaps[e], dtype=np.float64)
                    acc += float(weights[e]) * (C.T @ C)
                self.diag[i] += acc

        self.rows.map(gram)
        self.diag[:, np.arange(k), np.arange(k)] += indeg[:, None]
        self.scale = float(np.einsum("ijj->", self.diag)) / (n_shapes * k)
        if self.dtype != np.float64:
            # Voting gives some edges weights like 1e-40, which leave subnormal numbers in
            # float32 blocks; products with them ran 10-30x slower (a 1000-shape product 0.6 s
            # in float64, 1.8 s in float32).  Entries below eps^2 of the scale are zero at
            # this precision.
            floor = np.finfo(self.dtype).eps ** 2 * self.scale
            for A in (self.blocks, self.diag):
                A[np.abs(A) < floor] = 0
        # Per block row: (neighbour, block, transposed) of every off-diagonal block in it.
        self._row: list[list[tuple[int, int, int]]] = [[] for _ in range(n_shapes)]
        for t, (a, b) in enumerate(self.pairs.tolist()):
            self._row[a].append((b, t, 0))
            self._row[b].append((a, t, 1))

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``W X`` for ``X (N, p)``."""
        X3 = np.ascontiguousarray(X, dtype=self.dtype).reshape(self.n, self.k, -1)
        out = np.empty_like(X3)

        def part(lo: int, hi: int) -> None:
            np.matmul(self.diag[lo:hi], X3[lo:hi], out=out[lo:hi])
            # One (k, p) product per neighbour into a scratch block, then added: np.matmul
            # releases the GIL where SciPy's gemm wrapper (beta = 1, in place) held it and
            # serialised the threads (1000 shapes, k = 100, p = 110: 0.36 -> 0.21 s float32).
            tmp = np.empty_like(X3[0])
            for i in range(lo, hi):
                o = out[i]
                for j, t, transposed in self._row[i]:
                    np.matmul(self.blocks[t].T if transposed else self.blocks[t], X3[j], out=tmp)
                    o += tmp

        self.rows.map(part)
        return out.reshape(X.shape).astype(X.dtype, copy=False)


_BATCH = 256
"""Blocks per batched product when the preconditioner is set up."""

_POLAR_CHUNK = 1024
"""Tree edges whose polar factors are computed together (bounded memory at 10^4 shapes)."""


_POLAR_MIN_RATIO = 1e-8
"""Smallest ``lambda_min / lambda_max`` of ``A^T A`` (``cond(A) <= 10^4``) for which
:func:`polar_factors` takes the factor from ``A^T A``'s eigenvectors rather than an SVD."""


def polar_factors(A: np.ndarray) -> np.ndarray:
    """Polar factors ``U V^T`` (``A = U S V^T``, thin SVD) of a stack ``A (b, k, m)``,
    ``m <= k``: the nearest matrices with orthonormal columns.

    From the eigenvectors of ``A^T A = V S^2 V^T`` as ``A V S^-1 V^T``, about 30 % faster
    than an SVD for ``k = 100`` (1000-shape dump: 0.52-0.70 against 0.78-0.87 s for 500
    maps on one thread, the same factors to 6e-14).  Squaring ``A`` squares its condition
    number, so matrices with ``cond(A) > 10^4`` (rank-deficient maps among them) take the
    SVD.
    """
    A = np.asarray(A, dtype=np.float64)
    w, V = np.linalg.eigh(np.matmul(A.transpose(0, 2, 1), A))
    ok = w[:, 0] > _POLAR_MIN_RATIO * w[:, -1]
    out = np.empty_like(A)
    if ok.any():
        Vo = V[ok]
        out[ok] = np.matmul(A[ok], Vo / np.sqrt(w[ok])[:, None, :]) @ Vo.transpose(0, 2, 1)
    if not ok.all():
        U, _, Vt = np.linalg.svd(A[~ok], full_matrices=False)
        out[~ok] = U @ Vt
    return out


def _polar_rows(A: np.ndarray, rows: RowBlocks) -> np.ndarray:
    """:func:`polar_factors` of a stack ``A (b, k, k)``, split over the threads of ``rows``."""
    threads = len(rows.bounds) - 1 if rows.pool is not None else 1
    parts = np.array_split(np.arange(len(A)), max(1, min(threads, len(A))))

    def one(idx: np.ndarray) -> np.ndarray:
        with blas_threads(1):
            return polar_factors(A[idx])

    if len(parts) == 1:
        return one(parts[0])
    return np.concatenate(list(rows.pool.map(one, parts)))


def tree_clusters(
    n_shapes: int, weights: Mapping[tuple[int, int], float], size: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Cut a maximum-weight spanning tree of the shape graph into connected clusters.

    Subtrees of at least ``size`` shapes are cut off bottom-up, so clusters hold ``size`` to
    about ``degree * size`` shapes (the one at the root may be smaller).

    Returns
    -------
    cluster : ``(n,)`` cluster of each shape, numbered ``0..c-1`` in breadth-first order.
    parent : ``(n,)`` parent in the tree, ``-1`` at its root (shape 0).
    order : ``(n,)`` the shapes in breadth-first order (parents before children).
    """
    best: dict[tuple[int, int], float] = {}
    for (i, j), w in weights.items():
        e = (min(i, j), max(i, j))
        best[e] = max(best.get(e, 0.0), float(w))
    ab = np.array(list(best), dtype=np.int64).reshape(-1, 2)
    # Costs 2 - omega > 0: the minimum spanning tree keeps the most trusted edges.
    cost = 2.0 - np.array(list(best.values()))
    tree = minimum_spanning_tree(sp.csr_matrix((cost, (ab[:, 0], ab[:, 1])), (n_shapes,) * 2))
    order, parent = breadth_first_order(tree + tree.T, 0, directed=False)
    if len(order) != n_shapes:
        raise ValueError("the shape graph is not connected")
    parent = np.where(parent < 0, -1, parent).astype(np.int64)
    below = np.ones(n_shapes, dtype=np.int64)
    root = np.zeros(n_shapes, dtype=bool)
    root[order[0]] = True
    for v in order[:0:-1]:
        if below[v] >= size:
            root[v] = True
        else:
            below[parent[v]] += below[v]
    cluster = np.empty(n_shapes, dtype=np.int64)
    count = 0
    for v in order:
        if root[v]:
            cluster[v] = count
            count += 1
        else:
            cluster[v] = cluster[parent[v]]
    return cluster, parent, order


def _transport(fmaps: Mapping[tuple[int, int], np.ndarray], u: int, v: int) -> np.ndarray:
    """``C_uv`` (functions of ``S_u`` to ``S_v``), or ``C_vu^T`` if only that one is given."""
    C = fmaps[(u, v)] if (u, v) in fmaps else fmaps[(v, u)].T
    return np.asarray(C, dtype=np.float64)


class TwoLevelPreconditioner:
    """``M r = D^-1 r + P_c (P_c^T W P_c + eps I)^-1 P_c^T r`` (module docstring).

    Parameters
    ----------
    op : the operator ``W`` (its row blocks and threads are reused).
    fmaps, weights : the network ``W`` was built from (for the clusters and transports).
    coarse_max : largest number of coarse unknowns (``clusters x k``).
    coarse_share : and at most this share of ``n k``.  The coarse space pays on big networks
        only: on FAUST_r (``n k = 10^4``, ``k = 100``) 3400 coarse unknowns took 16
        iterations where 500 took 18, but their set-up made the solve 5.8 s instead of 3.3;
        on a 300-shape generated network (``n k = 3 10^4``, ``k = 95``) 3800 took 37
        iterations and 16.6 s, 1500 took 35 and 14.1 s (docs/benchmarks.md).
    """

    def __init__(
        self,
        op: LatentOperator,
        fmaps: Mapping[tuple[int, int], np.ndarray],
        weights: Mapping[tuple[int, int], float],
        coarse_max: int = 4000,
        coarse_share: float = 0.05,
    ) -> None:
        n, k = op.n, op.k
        self.op = op
        rows = op.rows
        self.dinv = np.empty((n, k, k), dtype=op.dtype)
        # A shape whose every edge voting weighs ~0 (weights like 1e-42) has a ~0 diagonal
        # block, exactly 0 once a float32 operator flushes it: such blocks are inverted with a
        # shift of eps times the scale, so the inverse stays finite (unshifted, it was
        # singular in float32 and 1e42-sized in float64, where LOBPCG then returned Ritz
        # values below the true eigenvalues).  Other blocks are inverted as they are.
        eps = float(np.finfo(op.dtype).eps)
        weak = np.einsum("ijj->i", op.diag) / k < np.sqrt(eps) * op.scale

        def invert(lo: int, hi: int) -> None:
            D = op.diag[lo:hi].astype(np.float64)
            D[weak[lo:hi]] += eps * op.scale * np.eye(k)
            self.dinv[lo:hi] = np.linalg.inv(D)

        rows.map(invert)
        coarse = max(k, min(coarse_max, int(coarse_share * n * k)))
        size = max(1, -(-n * k // coarse))
        cluster, parent, order = tree_clusters(n, weights, size)
        nc = int(cluster.max()) + 1
        # T_i: the identity at the cluster's root carried down the tree, T_v = polar(C_uv T_u).
        # G_c: the same from the root of the whole tree, one rotation per cluster, so that
        # T_i G_c(i) is the global transport of shape i.  As polar(A R) = polar(A) R for
        # orthogonal R, T_v = polar(C_uv) T_u: the polar factors of the tree edges come in
        # chunks of the breadth-first order, split evenly over the threads (one level at a
        # time, the short levels left a thread idle: 1.1 s of a 1000-shape set-up), then the
        # products, one level of the chunk at a time (parents come before children).
        T = np.empty((n, k, k))
        G = np.empty((nc, k, k))
        T[order[0]] = G[cluster[order[0]]] = np.eye(k)
        depth = np.zeros(n, dtype=np.int64)
        for v in order[1:]:
            depth[v] = depth[parent[v]] + 1
        for lo in range(1, n, _POLAR_CHUNK):
            chunk = order[lo : lo + _POLAR_CHUNK]
            P = _polar_rows(np.stack([_transport(fmaps, parent[v], v) for v in chunk]), rows)
            for d in np.unique(depth[chunk]):
                at = depth[chunk] == d
                level, up = chunk[at], parent[chunk[at]]
                inner = cluster[up] == cluster[level]
                Q = np.matmul(P[at], T[up])
                Q[~inner] = np.matmul(Q[~inner], G[cluster[up[~inner]]])
                T[level[inner]] = Q[inner]
                T[level[~inner]] = np.eye(k)
                G[cluster[level[~inner]]] = Q[~inner]
        self._global = G
        T /= np.sqrt(np.bincount(cluster, minlength=nc)[cluster])[:, None, None]
        self.T, self.cluster, self.n_clusters = T, cluster, nc
        # What M R multiplies by: per cluster its shapes' T_i stacked ((|c| k, k)), so that
        # restriction and prolongation are one product per cluster, each cluster on one
        # thread (one product per shape: 0.076 s of a 0.2 s application at 1000 shapes,
        # k = 100, 99 columns; per cluster 0.061 s).
        self._members = [np.flatnonzero(cluster == c) for c in range(nc)]
        self._T_stack = [T[idx].reshape(-1, k).astype(op.dtype) for idx in self._members]
        sizes = np.cumsum([0] + [len(idx) for idx in self._members])
        parts = len(rows.bounds) - 1
        # Clusters split into as many parts as the operator's row blocks, by their shapes.
        bounds = np.searchsorted(sizes, np.linspace(0, n, parts + 1)).clip(0, nc)
        bounds[0], bounds[-1] = 0, nc
        self._by_cluster = RowBlocks(bounds, rows.pool)
        # Coarse matrix P_c^T W P_c, block (c, d) = sum of T_a^T W_ab T_b over a in c, b in d,
        # in batches of blocks, the batches' products and sums on the threads, added in
        # batch order (the same matrix whatever the threads).
        # Only the upper block triangle is summed, in place in the (nc k, nc k) matrix: the
        # Cholesky factorisation reads that triangle alone (block (d, c) is the transpose of
        # (c, d); symmetrising the whole matrix cost a quarter of the set-up at 1000 shapes).
        # Each batch's blocks are sorted by cluster pair and summed with one reduceat
        # (np.add.at on k x k blocks cost more than the products).
        Ac = np.zeros((nc * k, nc * k))
        by_block = Ac.reshape(nc, k, nc, k)  # a view: block (c, d) is by_block[c, :, d, :]
        Tt = T.transpose(0, 2, 1)

        def pair_sums(ca: np.ndarray, cb: np.ndarray, blocks: np.ndarray):
            swap = ca > cb
            blocks[swap] = blocks[swap].transpose(0, 2, 1)
            lo_c, hi_c = np.where(swap, cb, ca), np.where(swap, ca, cb)
            key = lo_c * nc + hi_c
            order = np.argsort(key, kind="stable")
            key = key[order]
            starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
            return key[starts], np.add.reduceat(blocks[order], starts, axis=0)

        def batch(task: tuple[bool, int]):
            diagonal, lo = task
            with blas_threads(1):
                if diagonal:
                    sl = slice(lo, lo + _BATCH)
                    c = cluster[sl]
                    return pair_sums(c, c, Tt[sl] @ op.diag[sl] @ T[sl])
                a, b = op.pairs[lo : lo + _BATCH].T
                ca, cb = cluster[a], cluster[b]
                block = Tt[a] @ op.blocks[lo : lo + _BATCH] @ T[b]
                # A pair inside one cluster adds W_ab and W_ba = W_ab^T to its diagonal block.
                inside = ca == cb
                block[inside] += block[inside].transpose(0, 2, 1)
                return pair_sums(ca, cb, block)

        tasks = [(True, lo) for lo in range(0, n, _BATCH)]
        tasks += [(False, lo) for lo in range(0, len(op.pairs), _BATCH)]
        group = 2 * (len(rows.bounds) - 1)  # batches in flight: bounded memory
        for g in range(0, len(tasks), group):
            todo = tasks[g : g + group]
            done = map(batch, todo) if rows.pool is None else rows.pool.map(batch, todo)
            for key, sums in done:
                by_block[key // nc, :, key % nc, :] += sums
        # W is positive semi-definite with its wanted eigenvalues near 0: a small shift
        # keeps the coarse factor defined without changing what it amplifies.
        Ac[np.diag_indices_from(Ac)] += 1e-8 * op.scale
        with blas_threads(1):  # as the solves with it (__call__)
            U, lower = sla.cho_factor(Ac, lower=False, overwrite_a=True, check_finite=False)
        # Factorised in float64, solved with in the operator's dtype: a float32 coarse solve
        # takes half the time (1000 shapes, 3300 coarse unknowns, 99 columns: 28 against
        # 55 ms), with the same iterations and subspace to 4e-12 (docs/benchmarks.md).
        self.factor = (U.astype(op.dtype, copy=False), lower)

    def transported(self, columns: np.ndarray) -> np.ndarray:
        """Columns ``columns`` of the identity carried from the root of the spanning tree to
        every shape (``(n, k, c)``): a consistent latent basis if the maps were consistent,
        used to start the eigensolver."""
        scale = np.sqrt(np.bincount(self.cluster)[self.cluster])[:, None, None]
        return np.matmul(self.T * scale, self._global[self.cluster][:, :, columns])

    def __call__(self, R: np.ndarray) -> np.ndarray:
        """``M R`` for ``R (N, a)``, split over the operator's row blocks and threads."""
        n, k, nc = self.op.n, self.op.k, self.n_clusters
        R3 = np.ascontiguousarray(R, dtype=self.dinv.dtype).reshape(n, k, -1)
        a = R3.shape[2]
        out = np.empty_like(R3)
        rows = self.op.rows
        r = np.empty((nc, k, a), dtype=out.dtype)

        def restrict(lo: int, hi: int) -> None:
            for c in range(lo, hi):
                idx = self._members[c]
                r[c] = self._T_stack[c].T @ R3[idx].reshape(-1, a)

        self._by_cluster.map(restrict)

        def local() -> None:  # D^-1 R, every block on one thread (the same bits)
            np.matmul(self.dinv, R3, out=out)

        # On one BLAS thread: OpenBLAS's Cholesky factor and solves change with its thread
        # count, and the result must not depend on the solver's threads (two BLAS threads
        # were no faster for the factor, 0.66 s at 4000 coarse unknowns; a 1000-shape solve
        # took 19.2 and 21.6 s with one, 19.8 and 18.9 s with two).  SciPy's LAPACK wrappers
        # hold the GIL, so one solve per Python thread would not run side by side; D^-1 R
        # runs beside it on another thread, which must be inside np.matmul (GIL released)
        # before the solve takes the GIL, hence the event.
        if rows.pool is None:
            local()
            done = None
        else:
            started = threading.Event()

            def beside() -> None:
                with blas_threads(1):  # as the row blocks' work (RowBlocks.map)
                    started.set()
                    local()

            done = rows.pool.submit(beside)
            started.wait()
        with blas_threads(1):
            z = sla.cho_solve(self.factor, r.reshape(nc * k, a), check_finite=False)
        z3 = z.reshape(nc, k, a)
        if done is not None:
            done.result()

        def prolong(lo: int, hi: int) -> None:
            for c in range(lo, hi):
                idx = self._members[c]
                out[idx] += (self._T_stack[c] @ z3[c]).reshape(len(idx), k, a)

        self._by_cluster.map(prolong)
        return out.reshape(R.shape).astype(R.dtype, copy=False)


def lobpcg_smallest(
    op: Callable[[np.ndarray], np.ndarray],
    X0: np.ndarray,
    m: int,
    precond: Callable[[np.ndarray], np.ndarray],
    rows: RowBlocks,
    *,
    tol: float,
    maxiter: int = 300,
    converge: int | None = None,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Smallest eigenpairs of a symmetric positive semi-definite operator by LOBPCG.

    Parameters
    ----------
    op : ``X -> A X`` for ``X (N, p)``.
    X0 : ``(N, p)`` start block, ``p >= m`` (the ``p - m`` extra columns speed up the
        convergence of the ``m``-th pair when the spectrum has no gap there).  Its dtype is
        that of the workspaces (float32 halves their memory and the time of the dense work;
        the Gram matrices are summed in float64 by :meth:`RowBlocks.gram`).
    m : eigenpairs wanted (the first ``converge`` of them must converge).
    precond : ``R -> M R``, ``M`` symmetric positive definite, ideally close to ``A^-1``.
    rows : the row blocks the dense work is split over.
    tol : a column is converged when ``||A x - theta x|| <= tol``; converged columns get no
        new search direction (soft locking).  The solve stops when each of the first ``m``
        is converged or cannot be told from the first unwanted one: a wanted Ritz value
        within ``tol`` of ``theta_m`` (0-based) belongs to a cluster that the cut at ``m``
        splits, where no residual of that size picks one vector (on a 300-shape generated
        network at ``k = m = 100``, ``theta_99 = 0.0683`` and ``theta_100 = 0.06836`` with
        ``tol = 7.9e-4``: 91 iterations to converge the pair, 16 without it).
    converge : how many of the first ``m`` pairs must converge (default ``m``); the solve
        stops on them alone (the cut and its cluster taken at ``converge``), and the other
        wanted columns are returned as they stand, improved by every iteration until then.

    Returns
    -------
    values : ``(p,)`` ascending Ritz values; vectors : ``(N, p)`` orthonormal Ritz vectors;
    iterations : int.

    Notes
    -----
    The basis ``S = [X | P | H]`` and its image ``A S`` live in two ``(N, 3 p)``
    workspaces: the Rayleigh-Ritz update of ``X`` and ``P`` (and of ``A X``, ``A P``) is one
    in-place product with the coefficient matrix, and the Gram matrix needs only
    ``S^T (A H)``, the rest being known in coefficient space.
    """
    X = rows.orthonormalize(X0)
    if X.shape[1] < m:
        raise ValueError(f"start block has rank {X.shape[1]} < {m}")
    N, p = X.shape
    S, AS = np.empty((N, 3 * p), dtype=X.dtype), np.empty((N, 3 * p), dtype=X.dtype)
    rows.copy(S[:, :p], X)
    rows.copy(AS[:, :p], op(X))
    del X
    theta, V = np.linalg.eigh(_sym(rows.gram(S[:, :p], AS[:, :p])))
    rows.transform(S, V)
    rows.transform(AS, V)
    R = np.empty((N, p), dtype=S.dtype)
    q = 0  # columns of P = S[:, p : p + q]
    XAP, PAP = np.zeros((p, 0)), np.zeros((0, 0))
    converge = m if converge is None else converge
    if not 1 <= converge <= m:
        raise ValueError(f"converge must be in [1, m = {m}], got {converge}")
    for it in range(maxiter):
        norms = _residuals(rows, S[:, :p], AS[:, :p], theta, R)
        active = norms > tol
        if not (active[:converge] & ~_unresolvable(theta, converge, tol)).any():
            return theta, np.ascontiguousarray(S[:, :p]), it
        H = np.ascontiguousarray(precond(R if active.all() else R[:, active]))
        before = rows.column_norms(H)
        for _ in range(2):
            rows.project_out(H, S[:, : p + q])
            # A second pass only where cancellation lost digits (Daniel-Gragg-Kaufman-Stewart).
            after = rows.column_norms(H)
            if (after > 0.1 * before).all():
                break
        # A column left with a rounding-sized part after both passes lies in span [X | P]:
        # normalised, its noise would not be orthogonal to them (a shape weighed ~0 by every
        # edge, solved in float32, gave duplicated Ritz vectors).  It is dropped.
        alive = after > 1e3 * np.finfo(H.dtype).eps * before
        if not alive.any():
            stop = f"when no new search direction was left at iteration {it}"
            break
        if not alive.all():
            H = np.ascontiguousarray(H[:, alive])
        a = rows.orthonormalize(H, out=S[:, p + q :]).shape[1]
        del H
        c = p + q + a
        rows.copy(AS[:, p + q : c], op(S[:, p + q : c]))
        SAH = rows.gram(S[:, :c], AS[:, p + q : c])
        G = np.zeros((c, c))
        G[:p, :p] = np.diag(theta)
        G[:p, p : p + q], G[p : p + q, p : p + q] = XAP, PAP
        G[:, p + q :] = SAH
        G = _sym(np.triu(G) + np.triu(G, 1).T)
        vals, V = np.linalg.eigh(G)
        theta, V1 = vals[:p], V[:, :p]
        # Next directions, for the columns still active: the new Ritz vectors' part outside
        # the old X, orthonormalised against them in coefficient space (Hetmaniuk & Lehoucq),
        # so [X, P] stays orthonormal.
        Z = V1[:, active].copy()
        Z[:p] = 0.0
        for _ in range(2):
            Z -= V1 @ (V1.T @ Z)
        U, s, _ = np.linalg.svd(Z, full_matrices=False)
        Z = U[:, s > 1e-10 * max(s.max(), np.finfo(float).tiny)]
        XAP, PAP = V1.T @ G @ Z, Z.T @ G @ Z
        coef = np.hstack([V1, Z])
        rows.transform(S[:, :c], coef)
        rows.transform(AS[:, :c], coef)
        q = Z.shape[1]
    else:
        it, stop = maxiter, f"after {maxiter} iterations"
    warnings.warn(
        f"latent eigensolver: {int(active[:converge].sum())} of {converge} eigenpairs above "
        f"the residual tolerance {stop}",
        RuntimeWarning,
        stacklevel=2,
    )
    return theta, np.ascontiguousarray(S[:, :p]), it


def _unresolvable(theta: np.ndarray, m: int, tol: float) -> np.ndarray:
    """``(m,)`` bool: wanted Ritz values within ``tol`` of the first unwanted one
    (:func:`lobpcg_smallest`); none if there is no unwanted column."""
    if len(theta) <= m:
        return np.zeros(m, dtype=bool)
    return theta[:m] >= theta[m] - tol


def _residuals(
    rows: RowBlocks, X: np.ndarray, AX: np.ndarray, theta: np.ndarray, R: np.ndarray
) -> np.ndarray:
    """``R = A X - X diag(theta)`` into ``R (N, p)``; returns its column norms ``(p,)``."""

    theta = theta.astype(R.dtype)

    def part(lo: int, hi: int) -> None:
        np.multiply(X[lo:hi], theta, out=R[lo:hi])
        np.subtract(AX[lo:hi], R[lo:hi], out=R[lo:hi])

    rows.map(part)
    return rows.column_norms(R)


def _sym(G: np.ndarray) -> np.ndarray:
    return 0.5 * (G + G.T)
