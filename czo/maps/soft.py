"""Soft point-wise maps between two sets of samples: Sinkhorn-balanced nearest candidates.

A hard map sends each sample of ``S_a`` to its nearest neighbour in the embedding of
``S_b`` (Eq. (5)).  A soft map ``P_ab`` (``(n_a, n_b)``, rows summing to one) spreads each
sample over its nearest candidates with weights ``exp(-d^2 / eps)``, after a few Sinkhorn
scalings that even out how much mass each sample of ``S_b`` receives (Pai et al., "Fast
Sinkhorn Filters", CVPR 2021, balance ZoomOut's maps the same way).  Encoding a soft map,
``C_ba = Phi_a^+ P_ab Phi_b``, averages the images instead of snapping them to one sample:
in the low dimensions, where a hard map slides, the functional maps stay closer to the
truth's (docs/benchmarks.md, "Soft maps between the samples").

``eps`` is ``eps_scale`` times the median squared distance of a sample of ``S_a`` to its
nearest neighbour, so the weights do not depend on the embeddings' scale.  The kernel keeps
the pairs within ``CUTOFF eps`` of their row's or their column's nearest (weights below
``exp(-CUTOFF)`` of the best): a few per sample.  Both maps come from one balanced plan:
``P_ab`` is its rows, ``P_ba`` its columns, so a sample of ``S_b`` spreads over the samples
of ``S_a`` that map to it (one that none maps to takes its nearest).  A narrow kernel
gives Eq. (5)'s map from ``S_a``; where the median is zero (identical embeddings, a shape
and its permuted copy) both maps are the hard nearest-neighbour maps.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

__all__ = ["sinkhorn_soft_maps", "DEFAULT_EPS_SCALE", "DEFAULT_SCALINGS", "CUTOFF"]

# Measured by pairwise ZoomOut from the truth on FAUST_r (docs/benchmarks.md): 0.1-0.5
# within 0.05e-3 of each other; 3 and above blur the images until the maps collapse.
DEFAULT_EPS_SCALE = 0.2
DEFAULT_SCALINGS = 10
# Pairs kept: within CUTOFF eps of their row's or column's best (3-8 per sample on
# camel_gallop at eps_scale 0.2).
CUTOFF = 30.0


def sinkhorn_soft_maps(
    emb_a: np.ndarray,
    emb_b: np.ndarray,
    *,
    eps_scale: float = DEFAULT_EPS_SCALE,
    n_scalings: int = DEFAULT_SCALINGS,
) -> tuple[sp.csr_matrix, sp.csr_matrix]:
    """Soft maps both ways between the samples of two shapes.

    Parameters
    ----------
    emb_a : (n_a, m)
        Embedding of the samples of ``S_a`` (e.g. ``Phi_a[samples] Y_a``).
    emb_b : (n_b, m)
        Embedding of the samples of ``S_b``.
    eps_scale : kernel width in units of the median squared nearest-neighbour distance of
        the samples of ``S_a``; ``> 0``.
    n_scalings : Sinkhorn scalings of the kernel (``0``: plain row weights).

    Returns
    -------
    P_ab : (n_a, n_b) csr_matrix
        Soft map ``S_a -> S_b``: row ``x`` holds the weights of the samples of ``S_b`` that
        ``x`` maps to, summing to one.
    P_ba : (n_b, n_a) csr_matrix
        Soft map ``S_b -> S_a``, the same plan's columns, rows summing to one.

    Raises
    ------
    ValueError
        Embeddings whose widths differ, empty or non-finite ones, or parameters out of range.
    """
    a = np.asarray(emb_a, dtype=np.float64)
    b = np.asarray(emb_b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1]:
        raise ValueError(f"sinkhorn_soft_maps: shapes {a.shape} and {b.shape} do not match")
    if a.shape[0] == 0 or b.shape[0] == 0:
        raise ValueError("sinkhorn_soft_maps: no samples")
    if not (np.isfinite(a).all() and np.isfinite(b).all()):
        raise ValueError("sinkhorn_soft_maps: embeddings must be finite")
    if not (isinstance(eps_scale, int | float) and np.isfinite(eps_scale) and eps_scale > 0):
        raise ValueError(f"sinkhorn_soft_maps: eps_scale must be > 0, got {eps_scale!r}")
    if (
        isinstance(n_scalings, bool)
        or not isinstance(n_scalings, int | np.integer)
        or n_scalings < 0
    ):
        raise ValueError(
            f"sinkhorn_soft_maps: n_scalings must be an integer >= 0, got {n_scalings!r}"
        )
    n_a, n_b = a.shape[0], b.shape[0]
    # Squared distances in place, ||x||^2 + ||y||^2 - 2 x.y, in float32: the weights need
    # far less than its precision, and the matrix is the function's cost.
    a32, b32 = a.astype(np.float32), b.astype(np.float32)
    d2 = a32 @ b32.T
    d2 *= -2.0
    d2 += np.einsum("ij,ij->i", a32, a32)[:, None]
    d2 += np.einsum("ij,ij->i", b32, b32)[None, :]
    best = d2.min(axis=1).astype(np.float64)
    eps = float(eps_scale) * float(np.median(np.maximum(best, 0.0)))
    if eps <= 0.0 or not np.isfinite(eps):
        # Coinciding embeddings: the hard maps (each row's and column's nearest).
        return (
            _one_hot(np.arange(n_a), d2.argmin(axis=1), (n_a, n_b)),
            _one_hot(np.arange(n_b), d2.argmin(axis=0), (n_b, n_a)),
        )
    reach = CUTOFF * eps
    # The pairs within reach of their row's or their column's nearest, row after row.
    keep = d2 <= np.maximum.outer(
        (best + reach).astype(np.float32), (d2.min(axis=0) + np.float32(reach))
    )
    i, j = np.nonzero(keep)
    # Shift by each row's best so every row keeps a weight of 1 (no underflow to 0).
    w = np.exp((best[i] - d2[i, j]) / eps)
    indptr = np.zeros(n_a + 1, dtype=np.int64)
    np.cumsum(np.bincount(i, minlength=n_a), out=indptr[1:])
    kernel = sp.csr_matrix((w, j, indptr), shape=(n_a, n_b))
    kernel_t = kernel.T.tocsr()
    u = np.ones(n_a)
    v = np.ones(n_b)
    tiny = np.finfo(np.float64).tiny
    for _ in range(int(n_scalings)):
        v = 1.0 / np.maximum(kernel_t @ u, tiny)
        u = 1.0 / np.maximum(kernel @ v, tiny)
    # The plan diag(u) K diag(v), each way with rows scaled to one: the row factor of a
    # row cancels, so P_ab needs only v and P_ba only u.
    return _rows_normalized(kernel, v, d2, 1), _rows_normalized(kernel_t, u, d2, 0)


def _rows_normalized(
    kernel: sp.csr_matrix, col_scale: np.ndarray, d2: np.ndarray, axis: int
) -> sp.csr_matrix:
    """``kernel diag(col_scale)`` with its rows scaled to sum to one.  A row whose weights
    all underflowed (a sample far from every other, against ``eps``) takes its nearest
    (``d2``'s minimum along ``axis`` 1 for the rows of ``d2``, 0 for its columns)."""
    out = kernel.copy()
    out.data = out.data * col_scale[out.indices]
    sums = np.asarray(out.sum(axis=1)).ravel()
    empty = ~(sums > 0)
    out.data /= np.repeat(np.where(empty, 1.0, sums), np.diff(out.indptr))
    if empty.any():
        # The weights of such a row are all zero: adding its one-hot row is enough.
        rows = np.flatnonzero(empty)
        near = d2[rows].argmin(axis=1) if axis == 1 else d2[:, rows].argmin(axis=0)
        out = (out + _one_hot(rows, near, out.shape)).tocsr()
    return out


def _one_hot(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> sp.csr_matrix:
    """Ones at ``(rows[t], cols[t])``: hard images as a sparse map."""
    return sp.csr_matrix((np.ones(rows.size), (rows, cols)), shape=shape)
