"""Smallest eigenvectors of the latent block matrix ``W`` of a large network, in linear cost.

``W`` (``N x N``, ``N = n k``; :mod:`czo.sync.latent`) is never formed.  It is kept as its
``n`` diagonal ``k x k`` blocks and one ``k x k`` block per unordered pair of linked shapes,
so a product ``W X`` (``X`` of ``p`` columns) costs ``O((n + |E|) k^2 p)`` and the memory is
``O((n + |E|) k^2 + N p)``.  The solver is LOBPCG (Knyazev 2001) in the basis of Hetmaniuk
and Lehoucq (2006): ``X`` and the search directions ``P`` are orthonormal and mutually
orthogonal, built in coefficient space, so each iteration costs one product with the new
preconditioned residuals and ``O(N p^2)`` dense work, all split over row blocks with one
BLAS thread each.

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
spectrum has no gap at ``k``, and its clustered top sets the count.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from scipy.linalg.blas import dgemm
from scipy.sparse.csgraph import breadth_first_order, minimum_spanning_tree
from threadpoolctl import threadpool_limits

__all__ = [
    "RowBlocks",
    "LatentOperator",
    "tree_clusters",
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
    """

    def __init__(self, bounds: np.ndarray, pool: ThreadPoolExecutor | None) -> None:
        self.bounds = np.asarray(bounds, dtype=np.int64)
        self.pool = pool

    def map(self, fn: Callable[[int, int], object]) -> list:
        """``[fn(lo, hi) for each block]`` in block order, with one BLAS thread each."""

        def one(t: int):
            with threadpool_limits(1):
                return fn(int(self.bounds[t]), int(self.bounds[t + 1]))

        blocks = range(len(self.bounds) - 1)
        if self.pool is None:
            return [one(t) for t in blocks]
        return list(self.pool.map(one, blocks))

    def gram(self, A: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``A^T B``, shape ``(a, b)``, for ``A (N, a)`` and ``B (N, b)``."""
        parts = self.map(lambda lo, hi: A[lo:hi].T @ B[lo:hi])
        return sum(parts[1:], parts[0])

    def combine(self, terms: Sequence[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
        """``sum_t A_t C_t``, shape ``(N, c)``, for ``A_t (N, a_t)`` and ``C_t (a_t, c)``."""
        N, c = terms[0][0].shape[0], terms[0][1].shape[1]
        out = np.empty((N, c))

        def fill(lo: int, hi: int) -> None:
            out[lo:hi] = terms[0][0][lo:hi] @ terms[0][1]
            for A, C in terms[1:]:
                out[lo:hi] += A[lo:hi] @ C

        self.map(fill)
        return out

    def column_norms(self, A: np.ndarray) -> np.ndarray:
        """Euclidean norm of every column of ``A (N, a)``."""
        parts = self.map(lambda lo, hi: np.einsum("ij,ij->j", A[lo:hi], A[lo:hi]))
        return np.sqrt(sum(parts[1:], parts[0]))

    def project_out(self, H: np.ndarray, Q: np.ndarray) -> None:
        """``H -= Q (Q^T H)`` in place (``Q (N, q)`` with orthonormal columns)."""
        coef = self.gram(Q, H)

        def sub(lo: int, hi: int) -> None:
            H[lo:hi] -= Q[lo:hi] @ coef

        self.map(sub)

    def orthonormalize(self, H: np.ndarray, drop: float = 1e-10) -> np.ndarray:
        """Orthonormal basis of the columns of ``H (N, a)`` (SVQB; near-dependent ones dropped)."""
        G = self.gram(H, H)
        d = 1.0 / np.sqrt(np.maximum(np.diag(G), np.finfo(float).tiny))
        vals, vecs = np.linalg.eigh(G * d[:, None] * d[None, :])
        keep = vals > drop * vals[-1]
        return self.combine([(H, (d[:, None] * vecs[:, keep]) / np.sqrt(vals[keep]))])


class LatentOperator:
    """``X -> W X`` from the blocks of ``W`` (Eq. 12 / :mod:`czo.sync.latent`).

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``; weights : ``{(i, j): omega_ij}``.
    n_shapes, k : ``W`` is ``(n_shapes k, n_shapes k)``.
    shape_bounds : ``(t + 1,)`` shape offsets of the row blocks handled by each thread.
    pool : threads (``None``: serial).

    Attributes
    ----------
    diag : ``(n, k, k)`` diagonal blocks ``W_ii`` (symmetric positive definite).
    blocks : ``(e, k, k)`` block ``W_ab`` of each unordered linked pair ``a < b``
        (``W_ba = W_ab^T``); pairs : ``(e, 2)`` the pairs ``(a, b)``.
    scale : mean diagonal entry of ``W``, the unit of residuals.

    Notes
    -----
    A product runs one thread per row block; block row ``i`` is ``W_ii X_i`` plus one
    in-place BLAS ``dgemm`` (``beta = 1``) per neighbour, so there is no ``(e, k, p)``
    temporary.
    """

    def __init__(
        self,
        fmaps: Mapping[tuple[int, int], np.ndarray],
        weights: Mapping[tuple[int, int], float],
        n_shapes: int,
        k: int,
        shape_bounds: np.ndarray,
        pool: ThreadPoolExecutor | None = None,
    ) -> None:
        self.n, self.k = n_shapes, k
        self.rows = RowBlocks(shape_bounds, pool)
        index: dict[tuple[int, int], int] = {}
        for e in sorted({(min(i, j), max(i, j)) for i, j in fmaps}):
            index[e] = len(index)
        self.pairs = np.array(list(index), dtype=np.int64).reshape(-1, 2)
        self.blocks = np.zeros((len(index), k, k))
        self.diag = np.zeros((n_shapes, k, k))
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
                for e in by_source[i]:
                    C = np.asarray(fmaps[e], dtype=np.float64)
                    self.diag[i] += float(weights[e]) * (C.T @ C)

        self.rows.map(gram)
        self.diag[:, np.arange(k), np.arange(k)] += indeg[:, None]
        self.scale = float(np.einsum("ijj->", self.diag)) / (n_shapes * k)
        # Per block row: (neighbour, block, transposed) of every off-diagonal block in it.
        self._row: list[list[tuple[int, int, int]]] = [[] for _ in range(n_shapes)]
        for t, (a, b) in enumerate(self.pairs.tolist()):
            self._row[a].append((b, t, 0))
            self._row[b].append((a, t, 1))

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``W X`` for ``X (N, p)``."""
        X3 = np.ascontiguousarray(X).reshape(self.n, self.k, -1)
        out = np.empty_like(X3)

        def part(lo: int, hi: int) -> None:
            np.matmul(self.diag[lo:hi], X3[lo:hi], out=out[lo:hi])
            for i in range(lo, hi):
                # (W_ij X_j)^T = X_j^T W_ij^T, accumulated into out_i^T (Fortran order).
                c = out[i].T
                for j, t, transposed in self._row[i]:
                    dgemm(1.0, X3[j].T, self.blocks[t].T, 1.0, c, 0, transposed, 1)

        self.rows.map(part)
        return out.reshape(X.shape)


def _polar(A: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(A)
    return U @ Vt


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
    """

    def __init__(
        self,
        op: LatentOperator,
        fmaps: Mapping[tuple[int, int], np.ndarray],
        weights: Mapping[tuple[int, int], float],
        coarse_max: int = 4000,
    ) -> None:
        n, k = op.n, op.k
        self.op = op
        self.dinv = np.linalg.inv(op.diag)
        size = max(1, -(-n * k // coarse_max))
        cluster, parent, order = tree_clusters(n, weights, size)
        nc = int(cluster.max()) + 1
        # T_i: the identity at the cluster's root carried down the tree, T_v = polar(C_uv T_u).
        # G_c: the same from the root of the whole tree, one rotation per cluster (polar(A R)
        # = polar(A) R for orthogonal R), so T_i G_c(i) is the global transport of shape i.
        T = np.empty((n, k, k))
        G = np.empty((nc, k, k))
        for v in order:
            u = parent[v]
            if u >= 0 and cluster[u] == cluster[v]:
                T[v] = _polar(_transport(fmaps, u, v) @ T[u])
                continue
            T[v] = np.eye(k)
            G[cluster[v]] = (
                np.eye(k) if u < 0 else _polar(_transport(fmaps, u, v) @ T[u] @ G[cluster[u]])
            )
        self._global = G
        T /= np.sqrt(np.bincount(cluster, minlength=nc)[cluster])[:, None, None]
        self.T, self.cluster, self.n_clusters = T, cluster, nc
        # Coarse matrix P_c^T W P_c, block (c, d) = sum of T_a^T W_ab T_b over a in c, b in d.
        Ac = np.zeros((nc, nc, k, k))
        for a in range(n):
            Ac[cluster[a], cluster[a]] += T[a].T @ op.diag[a] @ T[a]
        for t, (a, b) in enumerate(op.pairs.tolist()):
            block = T[a].T @ op.blocks[t] @ T[b]
            Ac[cluster[a], cluster[b]] += block
            Ac[cluster[b], cluster[a]] += block.T
        Ac = Ac.transpose(0, 2, 1, 3).reshape(nc * k, nc * k)
        Ac = 0.5 * (Ac + Ac.T)
        # W is positive semi-definite with its wanted eigenvalues near 0: a small shift
        # keeps the coarse factor defined without changing what it amplifies.
        Ac[np.diag_indices_from(Ac)] += 1e-8 * op.scale
        self.factor = sla.cho_factor(Ac, lower=True, overwrite_a=True, check_finite=False)

    def transported(self, columns: np.ndarray) -> np.ndarray:
        """Columns ``columns`` of the identity carried from the root of the spanning tree to
        every shape (``(n, k, c)``): a consistent latent basis if the maps were consistent,
        used to start the eigensolver."""
        scale = np.sqrt(np.bincount(self.cluster)[self.cluster])[:, None, None]
        return np.matmul(self.T * scale, self._global[self.cluster][:, :, columns])

    def __call__(self, R: np.ndarray) -> np.ndarray:
        """``M R`` for ``R (N, a)``, split over the operator's row blocks and threads."""
        n, k, nc = self.op.n, self.op.k, self.n_clusters
        R3 = np.ascontiguousarray(R).reshape(n, k, -1)
        out = np.empty_like(R3)
        rows = self.op.rows

        def restrict(lo: int, hi: int) -> np.ndarray:
            np.matmul(self.dinv[lo:hi], R3[lo:hi], out=out[lo:hi])
            r = np.zeros((nc, k, R3.shape[2]))
            for i in range(lo, hi):
                r[self.cluster[i]] += self.T[i].T @ R3[i]
            return r

        parts = rows.map(restrict)
        r = sum(parts[1:], parts[0]).reshape(nc * k, -1)
        cols = np.linspace(0, r.shape[1], len(rows.bounds)).round().astype(np.int64)
        z = np.empty_like(r)

        def solve(lo: int, hi: int) -> None:
            z[:, lo:hi] = sla.cho_solve(self.factor, r[:, lo:hi], check_finite=False)

        RowBlocks(cols, rows.pool).map(solve)
        z3 = z.reshape(nc, k, -1)

        def prolong(lo: int, hi: int) -> None:
            for i in range(lo, hi):
                out[i] += self.T[i] @ z3[self.cluster[i]]

        rows.map(prolong)
        return out.reshape(R.shape)


def lobpcg_smallest(
    op: Callable[[np.ndarray], np.ndarray],
    X0: np.ndarray,
    m: int,
    precond: Callable[[np.ndarray], np.ndarray],
    rows: RowBlocks,
    *,
    tol: float,
    maxiter: int = 300,
) -> tuple[np.ndarray, np.ndarray, int]:
    """Smallest eigenpairs of a symmetric positive semi-definite operator by LOBPCG.

    Parameters
    ----------
    op : ``X -> A X`` for ``X (N, p)``.
    X0 : ``(N, p)`` start block, ``p >= m`` (the ``p - m`` extra columns speed up the
        convergence of the ``m``-th pair when the spectrum has no gap there).
    m : eigenpairs that must converge.
    precond : ``R -> M R``, ``M`` symmetric positive definite, ideally close to ``A^-1``.
    rows : the row blocks the dense work is split over.
    tol : a column is converged when ``||A x - theta x|| <= tol``; converged columns get no
        new search direction (soft locking).

    Returns
    -------
    values : ``(p,)`` ascending Ritz values; vectors : ``(N, p)`` orthonormal Ritz vectors;
    iterations : int.
    """
    X = rows.orthonormalize(X0)
    if X.shape[1] < m:
        raise ValueError(f"start block has rank {X.shape[1]} < {m}")
    AX = op(X)
    theta, V = np.linalg.eigh(_sym(rows.gram(X, AX)))
    X, AX = rows.combine([(X, V)]), rows.combine([(AX, V)])
    p = X.shape[1]
    P = AP = XAP = PAP = None
    for it in range(maxiter):
        R, norms = _residuals(rows, X, AX, theta)
        active = norms > tol
        if not active[:m].any():
            return theta, X, it
        H = np.ascontiguousarray(precond(R[:, active]))
        before = rows.column_norms(H)
        for _ in range(2):
            rows.project_out(H, X)
            if P is not None:
                rows.project_out(H, P)
            # A second pass only where cancellation lost digits (Daniel-Gragg-Kaufman-Stewart).
            if (rows.column_norms(H) > 0.1 * before).all():
                break
        H = rows.orthonormalize(H)
        AH = op(H)
        S, AS = [X, H], [AX, AH]
        XAH, HAH = rows.gram(X, AH), rows.gram(H, AH)
        if P is None:
            G = np.block([[np.diag(theta), XAH], [XAH.T, HAH]])
        else:
            PAH = rows.gram(P, AH)
            S, AS = [X, H, P], [AX, AH, AP]
            G = np.block([[np.diag(theta), XAH, XAP], [XAH.T, HAH, PAH.T], [XAP.T, PAH, PAP]])
        G = _sym(G)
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
        offs = np.cumsum([0] + [b.shape[1] for b in S])
        coef = np.hstack([V1, Z])
        new = rows.combine([(b, coef[offs[t] : offs[t + 1]]) for t, b in enumerate(S)])
        anew = rows.combine([(b, coef[offs[t] : offs[t + 1]]) for t, b in enumerate(AS)])
        X, P, AX, AP = new[:, :p], new[:, p:], anew[:, :p], anew[:, p:]
    warnings.warn(
        f"latent eigensolver: {int(active[:m].sum())} of {m} eigenpairs above the residual "
        f"tolerance after {maxiter} iterations",
        RuntimeWarning,
        stacklevel=2,
    )
    return theta, X, maxiter


def _residuals(
    rows: RowBlocks, X: np.ndarray, AX: np.ndarray, theta: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``R = A X - X diag(theta)`` ``(N, p)`` and its column norms ``(p,)``."""
    R = np.empty_like(X)

    def part(lo: int, hi: int) -> np.ndarray:
        np.subtract(AX[lo:hi], X[lo:hi] * theta, out=R[lo:hi])
        return np.einsum("ij,ij->j", R[lo:hi], R[lo:hi])

    sq = rows.map(part)
    return R, np.sqrt(sum(sq[1:], sq[0]))


def _sym(G: np.ndarray) -> np.ndarray:
    return 0.5 * (G + G.T)
