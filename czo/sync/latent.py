"""Consistent latent bases and the canonical consistent latent basis (CCLB).

Eq. (6) of the paper: ``min_Y sum_(i,j) omega_ij ||C_ij Y_i - Y_j||_F^2`` subject to
``Y^T Y = n I`` with ``Y = [Y_1; ...; Y_n]`` (``Y_i`` of shape ``(k, m)``).  Expanding the
objective gives ``tr(Y^T W Y)`` with the block matrix ``W`` (``nk x nk``)::

    W_ii = sum_{(i,j) in E} omega_ij C_ij^T C_ij  +  sum_{(j,i) in E} omega_ji I
    W_ij = -(omega_ij C_ij^T + omega_ji C_ji)          (i != j)

which is Eq. (12) when the edge set and weights are symmetric.  ``Y`` is ``sqrt(n)`` times
the eigenvectors of the ``m`` smallest eigenvalues: dense ``eigh`` up to ``nk <= dense_max``,
LOBPCG preconditioned by a dense Cholesky factor up to ``chol_max``, shift-invert Lanczos
(``eigsh``) on a sparse LU factor beyond.  The canonicalisation of [HAGO19] diagonalises
``E = sum_i Y_i^T Lambda_i Y_i`` (``E U = U Lambda``) and returns ``Y_i U``, columns
ordered by ascending ``Lambda``.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from threadpoolctl import threadpool_limits

from czo.parallel import n_cores

__all__ = ["latent_block_matrix", "latent_bases", "canonicalize", "cclb", "orthonormalize_columns"]


def _blocks(fmaps, weights, n_shapes: int, k: int):
    """Diagonal blocks ``(n, k, k)`` and off-diagonal blocks ``{(i, j): (k, k)}`` of ``W``."""
    diag = np.zeros((n_shapes, k, k))
    off: dict[tuple[int, int], np.ndarray] = {}
    eye = np.eye(k)
    for (i, j), C in fmaps.items():
        w = float(weights[(i, j)])
        diag[i] += w * (C.T @ C)
        diag[j] += w * eye
        # Block (i, j) gets -w C_ij^T; its transpose (j, i) gets -w C_ij.
        off[(i, j)] = off.get((i, j), 0) - w * C.T
        off[(j, i)] = off.get((j, i), 0) - w * C
    return diag, off


def latent_block_matrix(
    fmaps: Mapping[tuple[int, int], np.ndarray],
    weights: Mapping[tuple[int, int], float],
    n_shapes: int,
    k: int,
    *,
    sparse: bool = False,
) -> np.ndarray | sp.csr_matrix:
    """The ``(n k, n k)`` matrix ``W`` of the module docstring (symmetric PSD)."""
    diag, off = _blocks(fmaps, weights, n_shapes, k)
    if not sparse:
        return _dense(diag, off)
    blocks = [[None] * n_shapes for _ in range(n_shapes)]
    for i in range(n_shapes):
        blocks[i][i] = sp.csr_matrix(diag[i])
    for (i, j), B in off.items():
        blocks[i][j] = sp.csr_matrix(B)
    return sp.bmat(blocks, format="csr")


def _dense(diag: np.ndarray, off: Mapping[tuple[int, int], np.ndarray]) -> np.ndarray:
    n_shapes, k, _ = diag.shape
    W = np.zeros((n_shapes * k, n_shapes * k))
    for i in range(n_shapes):
        W[i * k : (i + 1) * k, i * k : (i + 1) * k] = diag[i]
    for (i, j), B in off.items():
        W[i * k : (i + 1) * k, j * k : (j + 1) * k] += B
    return W


class _BlockProduct:
    """``X -> W X`` from the blocks: one batched GEMM over the edges instead of a sparse
    product (measured at ``N = 10^4``, 110 columns, one thread: 0.14 s for CSR, 0.06 s here)."""

    def __init__(self, diag: np.ndarray, off: Mapping[tuple[int, int], np.ndarray]) -> None:
        self.diag = diag
        n_shapes, k, _ = diag.shape
        pairs = sorted(off)
        self.cols = np.array([j for _, j in pairs], dtype=np.int64)
        self.blocks = np.stack([off[e] for e in pairs])
        rows = np.array([i for i, _ in pairs], dtype=np.int64)
        self.scatter = sp.csr_matrix(
            (np.ones(len(pairs)), (rows, np.arange(len(pairs)))), shape=(n_shapes, len(pairs))
        )

    def __call__(self, X: np.ndarray) -> np.ndarray:
        X = np.asarray(X)
        n_shapes, k, _ = self.diag.shape
        X3 = X.reshape(n_shapes, k, -1)
        out = np.matmul(self.diag, X3)
        prod = np.matmul(self.blocks, X3[self.cols])
        out += (self.scatter @ prod.reshape(len(prod), -1)).reshape(out.shape)
        return out.reshape(X.shape)


def latent_bases(
    fmaps: Mapping[tuple[int, int], np.ndarray],
    weights: Mapping[tuple[int, int], float],
    n_shapes: int,
    k: int,
    m: int | None = None,
    *,
    dense_max: int = 2000,
    chol_max: int = 16000,
) -> list[np.ndarray]:
    """Solve Eq. (6): latent bases ``Y_i`` of shape ``(k, m)`` with ``sum_i Y_i^T Y_i = n I``.

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``, carrying functions of ``S_i`` to ``S_j``.
    weights : ``{(i, j): omega_ij}``.
    m : number of latent functions (default ``k``).
    dense_max : largest ``n k`` solved with dense ``eigh``.
    chol_max : largest ``n k`` solved by LOBPCG preconditioned with a dense Cholesky factor
        (memory ``8 (n k)^2`` bytes: 2 GB at 16,000); beyond it sparse shift-invert ``eigsh``.
    """
    m = k if m is None else m
    N = n_shapes * k
    if N <= dense_max:
        W = latent_block_matrix(fmaps, weights, n_shapes, k)
        _, vecs = sla.eigh(W, subset_by_index=[0, m - 1], driver="evr")
        return _split(np.sqrt(n_shapes) * vecs, n_shapes, k)
    # Shift-invert Lanczos: W is PSD with eigenvalues near 0 for a consistent network, so
    # W + eps I is positive definite and its inverse has the wanted eigenvalues on top.
    v0 = np.random.default_rng(0).standard_normal(N)
    # Large factorisations are one big BLAS call each: use every core for them, even when
    # the caller limited BLAS to one thread for its many small products.
    with threadpool_limits(n_cores()):
        if N <= chol_max:
            vals, vecs = _chol_lobpcg(fmaps, weights, n_shapes, k, m, v0)
        else:
            W = latent_block_matrix(fmaps, weights, n_shapes, k, sparse=True)
            scale = float(abs(W.diagonal()).mean()) or 1.0
            vals, vecs = spla.eigsh(W.tocsc(), k=m, sigma=-1e-3 * scale, which="LM", v0=v0)
    vecs = vecs[:, np.argsort(vals)]
    return _split(np.sqrt(n_shapes) * vecs, n_shapes, k)


def _chol_lobpcg(fmaps, weights, n_shapes: int, k: int, m: int, v0: np.ndarray):
    """Smallest eigenpairs of ``W`` for ``dense_max < n k <= chol_max``.

    A dense Cholesky factor (``N^3 / 3`` flops) beats sparse LU here: the shape graph is an
    expander, so sparse factors fill in (measured at ``N = 10^4``: LU 17-30 s, Cholesky 10 s).
    LOBPCG is preconditioned by the exact inverse; products with ``W`` go block by block.
    On noisy networks the spectrum has no gap at ``m`` (FAUST_r, ``N = 10^4``: the 100th and
    101st eigenvalues differ by 3 %), so the block carries 10 % extra vectors and LOBPCG runs
    in short rounds that stop as soon as the wanted ``m`` have converged (it cannot stop on a
    subset itself).  With the block products below, the solve at ``N = 10^4`` (FAUST_r,
    ``k = 100``) went from 18.8 to 12.1 s, and CZO-iso's latent step there from 153 to 92 s.
    If they have not converged after 64 iterations, shift-invert Lanczos on the same factor
    finishes the job.
    """
    N = n_shapes * k
    diag, off = _blocks(fmaps, weights, n_shapes, k)
    scale = float(np.abs(np.einsum("ijj->ij", diag)).mean() or 1.0)
    eps = 1e-6 * scale
    W = _dense(diag, off)
    W[np.diag_indices(N)] += eps
    factor = sla.cho_factor(W, lower=True, overwrite_a=True, check_finite=False)
    product = _BlockProduct(diag, off)
    Ws = spla.LinearOperator((N, N), matvec=product, matmat=product, dtype=float)

    def solve(x: np.ndarray) -> np.ndarray:
        return sla.cho_solve(factor, x, check_finite=False)

    inv = spla.LinearOperator((N, N), matvec=solve, matmat=solve, dtype=float)
    X = np.random.default_rng(0).standard_normal((N, min(m + max(8, m // 10), N)))
    for _ in range(8):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # convergence is checked below
            vals, X = spla.lobpcg(Ws, X, M=inv, largest=False, tol=1e-9 * scale, maxiter=8)
        order = np.argsort(vals)
        vals, X = vals[order], X[:, order]
        resid = np.linalg.norm(Ws @ X[:, :m] - X[:, :m] * vals[:m], axis=0).max()
        if resid <= 1e-6 * scale:
            return vals[:m], X[:, :m]
    vals, vecs = spla.eigsh(inv, k=m, which="LM", v0=v0)
    return 1.0 / vals - eps, vecs


def _split(Y: np.ndarray, n_shapes: int, k: int) -> list[np.ndarray]:
    return [Y[i * k : (i + 1) * k] for i in range(n_shapes)]


def canonicalize(Ys: Sequence[np.ndarray], evals: Sequence[np.ndarray]) -> list[np.ndarray]:
    """[HAGO19] canonicalisation: ``Y_i U`` with ``E = sum_i Y_i^T Lambda_i Y_i = U Lambda U^T``.

    Parameters
    ----------
    Ys : per shape ``(k, m)``
    evals : per shape ``(k,)`` Laplacian eigenvalues (the diagonal of ``Lambda_i``)
    """
    E = sum(Y.T @ (lam[:, None] * Y) for Y, lam in zip(Ys, evals, strict=True))
    E = 0.5 * (E + E.T)
    _, U = np.linalg.eigh(E)
    # Fix the sign of each canonical direction so results are deterministic.
    stacked = np.vstack(Ys) @ U
    U = U * np.sign(stacked[np.argmax(np.abs(stacked), axis=0), np.arange(U.shape[1])])
    return [Y @ U for Y in Ys]


def cclb(
    fmaps: Mapping[tuple[int, int], np.ndarray],
    weights: Mapping[tuple[int, int], float],
    evals: Sequence[np.ndarray],
    k: int,
    *,
    fraction: float = 0.9,
    truncation: str = "consistent",
    dense_max: int = 2000,
) -> list[np.ndarray]:
    """CCLB of ``m = floor(fraction * k)`` latent functions: per shape ``(k, m)``.

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``, carrying functions of ``S_i`` to ``S_j``.
    weights : ``{(i, j): omega_ij}``.
    evals : per shape the Laplacian eigenvalues, at least ``k`` of them.
    k : functional map dimension.
    fraction : share of latent functions kept (paper: 0.9).
    truncation : which ``m`` functions the paper's "first ``floor(0.9 k)`` CCLB" are.
        ``"consistent"`` (default): the latent bases of the ``m`` smallest eigenvalues of
        ``W`` (the most consistent directions of the network), canonicalised among
        themselves.  ``"canonical"``: all ``k`` latent bases canonicalised, then the ``m``
        of lowest limit-shape frequency, which mixes the least consistent directions of the
        network into them.  Both have canonical columns ordered by ascending limit-shape
        eigenvalue; which is better and by how much: docs/benchmarks.md.
    dense_max : largest ``n k`` solved with dense ``eigh``.
    """
    if truncation not in ("consistent", "canonical"):
        raise ValueError(f"truncation must be 'consistent' or 'canonical', got {truncation!r}")
    n = len(evals)
    m = max(1, int(np.floor(fraction * k)))
    lams = [lam[:k] for lam in evals]
    if truncation == "consistent":
        Ys = latent_bases(fmaps, weights, n, k, m, dense_max=dense_max)
        return canonicalize(Ys, lams)
    Ys = canonicalize(latent_bases(fmaps, weights, n, k, dense_max=dense_max), lams)
    return [Y[:, :m] for Y in Ys]


def orthonormalize_columns(Y: np.ndarray) -> np.ndarray:
    """Nearest matrix with orthonormal columns (polar factor ``U V^T`` of ``Y = U S V^T``).

    Parameters
    ----------
    Y : ``(k, m)`` with ``m <= k``.

    Returns
    -------
    Q : ``(k, m)`` with ``Q^T Q = I``, minimising ``||Q - Y||_F``.  Equivariant under a
        common rotation of the columns (``Q(Y R) = Q(Y) R``), so distances between the
        embeddings ``Phi_i Q_i`` do not depend on the canonicalisation.
    """
    U, _, Vt = np.linalg.svd(Y, full_matrices=False)
    return U @ Vt
