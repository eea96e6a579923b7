"""Consistent latent bases and the canonical consistent latent basis (CCLB).

Eq. (6) of the paper: ``min_Y sum_(i,j) omega_ij ||C_ij Y_i - Y_j||_F^2`` subject to
``Y^T Y = n I`` with ``Y = [Y_1; ...; Y_n]`` (``Y_i`` of shape ``(k, m)``).  Expanding the
objective gives ``tr(Y^T W Y)`` with the block matrix ``W`` (``nk x nk``)::

    W_ii = sum_{(i,j) in E} omega_ij C_ij^T C_ij  +  sum_{(j,i) in E} omega_ji I
    W_ij = -(omega_ij C_ij^T + omega_ji C_ji)          (i != j)

which is Eq. (12) when the edge set and weights are symmetric.  ``Y`` is ``sqrt(n)`` times
the eigenvectors of the ``m`` smallest eigenvalues: dense ``eigh`` (exact) up to
``nk <= dense_max``; beyond, block LOBPCG on products with the blocks of ``W`` and a
two-level preconditioner (:mod:`czo.sync.latent_solver`), linear in the size of the network
and warm-started from the previous dimension's solution (:func:`latent_eigenvectors`).  The
canonicalisation of [HAGO19] diagonalises ``E = sum_i Y_i^T Lambda_i Y_i`` (``E U = U
Lambda``) and returns ``Y_i U``, columns ordered by ascending ``Lambda``.

Tolerance of the iterative solver (``tol``, residual ``||W x - theta x||`` relative to the
mean diagonal entry of ``W``): calibrated on the maps, see :data:`DEFAULT_TOL`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp

from czo.parallel import blas_threads, n_cores
from czo.sync.latent_solver import (
    LatentOperator,
    RowBlocks,
    TwoLevelPreconditioner,
    lobpcg_smallest,
    polar_factors,
)

__all__ = [
    "DEFAULT_TOL",
    "LatentEigenvectors",
    "latent_block_matrix",
    "latent_eigenvectors",
    "latent_bases",
    "canonicalize",
    "cclb",
    "orthonormalize_columns",
    "solved_densely",
]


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


DEFAULT_TOL = 1e-4
"""Residual tolerance of the iterative latent solver, relative to the mean diagonal of ``W``."""


@dataclass(frozen=True, eq=False)
class LatentEigenvectors:
    """Smallest eigenpairs of ``W``.

    Attributes
    ----------
    values : ``(p,)`` ascending eigenvalues (``p >= m``: the iterative solver keeps extra
        vectors, which also warm-start the next solve).
    vectors : ``(n, k, p)`` orthonormal eigenvectors (as ``(n k, p)``), block ``i`` on shape ``i``.
    m : number of wanted eigenpairs (the first ``m`` columns).
    iterations : LOBPCG iterations (0 for the dense solver).
    """

    values: np.ndarray
    vectors: np.ndarray
    m: int
    iterations: int = 0

    def bases(self) -> list[np.ndarray]:
        """Latent bases ``Y_i = sqrt(n) X_i``, per shape ``(k, m)``, ``sum_i Y_i^T Y_i = n I``."""
        n = self.vectors.shape[0]
        return list(np.sqrt(n) * self.vectors[:, :, : self.m])


def solved_densely(n_shapes: int, k: int, dense_max: int) -> bool:
    """Whether :func:`latent_eigenvectors` solves a network of ``n_shapes`` at dimension ``k``
    with the dense ``eigh`` (``n k <= dense_max``) rather than the iterative solver."""
    return n_shapes * k <= dense_max


def latent_eigenvectors(
    fmaps: Mapping[tuple[int, int], np.ndarray],
    weights: Mapping[tuple[int, int], float],
    n_shapes: int,
    k: int,
    m: int | None = None,
    *,
    dense_max: int = 2000,
    tol: float = DEFAULT_TOL,
    start: LatentEigenvectors | None = None,
    n_threads: int | None = None,
    dtype: type = np.float64,
    converge: int | None = None,
) -> LatentEigenvectors:
    """The ``m`` smallest eigenpairs of ``W`` (module docstring).

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``, carrying functions of ``S_i`` to ``S_j``.
    weights : ``{(i, j): omega_ij}``.
    m : number of eigenpairs (default ``k``).
    dense_max : largest ``n k`` solved exactly with dense ``eigh``.
    tol : residual tolerance of the iterative solver, relative to the mean diagonal of ``W``.
    start : a previous solution (same shapes, dimension ``<= k``): its first ``m`` vectors,
        padded with zero rows for the new dimensions, start LOBPCG; the other wanted columns
        start as unit vectors carried along a spanning tree of the network.
    n_threads : threads for the iterative solver (default: the cores), one BLAS thread each.
        The result does not depend on them (the cores set its row blocks).
    dtype : precision of the iterative solver's data: the blocks of ``W`` and its products
        (:class:`~czo.sync.latent_solver.LatentOperator`), the preconditioner's blocks and
        the LOBPCG workspaces.  Its sums (Gram matrices, norms), the Rayleigh-Ritz problems
        and the coarse factor are float64 whatever ``dtype``; the returned vectors too.
        The dense solver runs in ``dtype`` as well: float32 halves its time (one ``eigh``
        of ``n k = 1000`` for 90 pairs: 0.074 against 0.15 s).
    converge : how many of the ``m`` pairs the iterative solver must converge to ``tol``
        (default ``m``); the others are returned as they stand when those have converged
        (:func:`~czo.sync.latent_solver.lobpcg_smallest`).  The dense solver is exact (to
        the precision of ``dtype``).
    """
    m = k if m is None else m
    N = n_shapes * k
    if solved_densely(n_shapes, k, dense_max):
        W = latent_block_matrix(fmaps, weights, n_shapes, k)
        vals, vecs = sla.eigh(W.astype(dtype, copy=False), subset_by_index=[0, m - 1], driver="evr")
        vecs = vecs.reshape(n_shapes, k, m).astype(np.float64, copy=False)
        return LatentEigenvectors(vals.astype(np.float64, copy=False), vecs, m)
    p = min(N, m + max(8, m // 10))
    # The row blocks are one per core whatever n_threads, so the sums over them, and so
    # the result, do not depend on the threads that run them.
    blocks = min(n_cores(), n_shapes)
    shape_bounds = np.linspace(0, n_shapes, blocks + 1).round().astype(np.int64)
    threads = min(n_threads or n_cores(), blocks)
    with ThreadPoolExecutor(threads) as executor, blas_threads(1):
        pool = executor if threads > 1 else None  # one thread: the blocks in turn, here
        op = LatentOperator(fmaps, weights, n_shapes, k, shape_bounds, pool, dtype)
        precond = TwoLevelPreconditioner(op, fmaps, weights)
        # Start: the previous solution's vectors, extra ones included (zero rows for the new
        # dimensions), then unit vectors of the dimensions no start vector covers carried
        # along the spanning tree (the latent functions of a consistent network), then random.
        k0 = q = 0
        if start is not None and start.vectors.shape[0] == n_shapes:
            k0 = min(start.vectors.shape[1], k)
            q = min(start.vectors.shape[2], p - min(m, k - k0))
        new = np.arange(k0, k)[: max(m - q, min(m, k - k0))]
        # Random columns only where the start and the transports leave some (drawing the
        # whole block took 0.3 s at 1000 shapes, k = 100, for the one column it needed).
        X0 = np.empty((n_shapes, k, p))
        filled = q + len(new)
        if filled < p:
            X0[:, :, filled:] = np.random.default_rng(0).standard_normal((n_shapes, k, p - filled))
        if q:
            X0[:, :, :q] = 0.0
            X0[:, :k0, :q] = start.vectors[:, :k0, :q]
        X0[:, :, q : q + len(new)] = precond.transported(new)
        rows = RowBlocks(k * shape_bounds, pool)
        X0 = X0.reshape(N, p).astype(dtype, copy=False)
        vals, X, its = lobpcg_smallest(
            op, X0, m, precond, rows, tol=tol * op.scale, converge=converge
        )
    X = X.reshape(n_shapes, k, -1).astype(np.float64, copy=False)
    return LatentEigenvectors(vals, X, m, its)


def latent_bases(
    fmaps: Mapping[tuple[int, int], np.ndarray],
    weights: Mapping[tuple[int, int], float],
    n_shapes: int,
    k: int,
    m: int | None = None,
    *,
    dense_max: int = 2000,
    tol: float = DEFAULT_TOL,
) -> list[np.ndarray]:
    """Solve Eq. (6): latent bases ``Y_i`` of shape ``(k, m)`` with ``sum_i Y_i^T Y_i = n I``.

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``, carrying functions of ``S_i`` to ``S_j``.
    weights : ``{(i, j): omega_ij}``.
    m : number of latent functions (default ``k``).
    dense_max : largest ``n k`` solved exactly with dense ``eigh``; beyond, the iterative
        solver of :func:`latent_eigenvectors` with tolerance ``tol``.
    """
    return latent_eigenvectors(fmaps, weights, n_shapes, k, m, dense_max=dense_max, tol=tol).bases()


def canonicalize(Ys: Sequence[np.ndarray], evals: Sequence[np.ndarray]) -> list[np.ndarray]:
    """[HAGO19] canonicalisation: ``Y_i U`` with ``E = sum_i Y_i^T Lambda_i Y_i = U Lambda U^T``.

    Parameters
    ----------
    Ys : per shape ``(k, m)``
    evals : per shape ``(k,)`` Laplacian eigenvalues (the diagonal of ``Lambda_i``)

    Returns
    -------
    per shape ``(k, m)``, views of one ``(n, k, m)`` array.
    """
    # Stacked, E and the rotation are one product each (per shape they cost 0.25 s of
    # Python at 1000 shapes and k = 100; stacked 0.09 s).
    Y = np.stack(Ys)
    n, k, m = Y.shape
    lam = np.asarray(evals, dtype=float)
    flat = Y.reshape(n * k, m)
    E = (Y * lam[:, :, None]).reshape(n * k, m).T @ flat
    E = 0.5 * (E + E.T)
    _, U = np.linalg.eigh(E)
    # Fix the sign of each canonical direction so results are deterministic.
    rotated = flat @ U
    signs = np.sign(rotated[np.argmax(np.abs(rotated), axis=0), np.arange(m)])
    rotated *= signs
    return list(rotated.reshape(n, k, m))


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

    Notes
    -----
    From the eigenvectors of ``Y^T Y`` (:func:`~czo.sync.latent_solver.polar_factors`; an
    SVD where ``Y`` is ill-conditioned): 1000 latent bases of ``(100, 90)`` took 0.6 s on two
    threads against 0.8 s by SVD, the same factors to 2e-15.
    """
    return polar_factors(np.asarray(Y)[None])[0]
