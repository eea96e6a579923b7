"""The descriptor-based functional map problem and its solvers.

With ``A_i = Phi_i^+ D_i`` the ``(k, d)`` coefficients of ``d`` descriptors on ``S_i``,
:func:`fmap_from_features` finds ``C_ij`` (``(k, k)``, carries functions ``S_i -> S_j``)
minimising

    ``w_desc / d ||C A_i - A_j||^2 + w_lap ||C L_i - L_j C||^2
    + w_orient / d_o sum_f ||C O_i^f - O_j^f C||^2
    + w_comm / d_m sum_f ||C M_i^f - M_j^f C||^2``

with ``O^f`` the orientation operators of Ren et al. 2018 (``-O_j^f`` for
orientation-reversing maps, :mod:`czo.geometry.descriptors`) and ``M^f = Phi^+ diag(f) Phi``
the multiplication operators of descriptor commutativity (Nogneng & Ovsjanikov 2017).
``L = diag(evals) / s`` with ``s`` the larger of the two ``k``-th eigenvalues, so the
Laplacian penalty lies in ``[0, 1]``.

Without operator terms the problem separates by rows of ``C``.  With them, the normal
equations of ``vec(C)`` (``k^2`` unknowns) are solved by conjugate gradients on the matrix
form, preconditioned by the exact block diagonal (default), or by a dense Cholesky factor
(``"cholesky"``, also the fallback when CG has not converged).  Measured choices of weights
and solver: docs/benchmarks.md, "Design measurements".
"""

from __future__ import annotations

import numpy as np
import scipy.linalg as sla

from czo.geometry.descriptors import (
    multiplication_operators,
)
from czo.geometry.spectral import Basis
from czo.initial_maps.features import (
    DEFAULT_K,
    DEFAULT_W_COMM,
    DEFAULT_W_LAP,
    DEFAULT_W_ORIENT,
    ShapeFeatures,
    _unit_frobenius,
    descriptor_coefs,
)

# PCG stops at this relative residual.  The initial maps are nearest neighbours of the
# functional map's embedding: on 40 FAUST_r edges 1e-7 changed 267 of 200005 images (the
# float32 search's own near-ties are of that order) at half the iterations of 1e-10
# (docs/benchmarks.md, "Automatic initial maps (czo.initial_maps)").
_CG_RTOL = 1e-7


_CG_MAX_ITER = 1000


def _normal_matrix(
    coef_i: np.ndarray,
    coef_j: np.ndarray,
    lap_pen: np.ndarray,
    ops_i: np.ndarray,
    ops_j: np.ndarray,
    w_desc: float,
    w_lap: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Dense normal equations ``H vec(C) = b`` (row-major ``vec``) of the full objective.

    ``ops_i`` ``(n_ops, k_i, k_i)`` and ``ops_j`` ``(n_ops, k_j, k_j)`` are the weighted
    operator pairs ``P_f, Q_f`` of the module docstring.
    """
    k_j, k_i = coef_j.shape[0], coef_i.shape[0]
    n = k_j * k_i
    wd = w_desc / coef_i.shape[1]
    H = np.zeros((n, n))
    # I (x) (A_i A_i^T + sum_f P_f P_f^T): block-diagonal, one (k_i, k_i) block per row of C.
    gram_i = wd * coef_i @ coef_i.T + np.einsum("fab,fcb->ac", ops_i, ops_i)
    for r in range(k_j):
        H[r * k_i : (r + 1) * k_i, r * k_i : (r + 1) * k_i] = gram_i
    # sum_f Q_f^T Q_f (x) I_i: diagonal inside each (k_i, k_i) block.
    gram_j = np.einsum("fba,fbc->ac", ops_j, ops_j)
    H4 = H.reshape(k_j, k_i, k_j, k_i)
    idx = np.arange(k_i)
    H4[:, idx, :, idx] += gram_j[None]
    # sum_f Q_f (x) P_f: one GEMM over the stacked operators, then the Kronecker layout.
    cross = (ops_j.reshape(ops_j.shape[0], -1).T @ ops_i.reshape(ops_i.shape[0], -1)).reshape(
        k_j, k_j, k_i, k_i
    )
    cross = cross.transpose(0, 2, 1, 3).reshape(n, n)
    H -= cross + cross.T
    H[np.diag_indices(n)] += w_lap * lap_pen.ravel()
    b = (wd * coef_j @ coef_i.T).ravel()
    return H, b


def _solve_fmap(
    coef_i: np.ndarray,
    coef_j: np.ndarray,
    evals_i: np.ndarray,
    evals_j: np.ndarray,
    ops_i: np.ndarray | None,
    ops_j: np.ndarray | None,
    w_desc: float,
    w_lap: float,
    solver: str = "cg",
) -> np.ndarray:
    """``C_ij (k_j, k_i)`` minimising the objective; ``ops_*`` are weighted (or ``None``)."""
    if solver not in ("cg", "cholesky"):
        raise ValueError(f"unknown solver {solver!r}; use 'cg' or 'cholesky'")
    k_j, k_i = coef_j.shape[0], coef_i.shape[0]
    scale = max(float(evals_i[-1]), float(evals_j[-1]), 1e-300)
    lap_pen = ((evals_i[None, :] - evals_j[:, None]) / scale) ** 2  # (k_j, k_i)
    if ops_i is None:
        # Rows of C decouple: (w_d/d A_i A_i^T + w_lap diag(pen_r)) c_r = w_d/d A_i a_j,r.
        wd = w_desc / coef_i.shape[1]
        gram = wd * coef_i @ coef_i.T
        systems = np.broadcast_to(gram, (k_j, k_i, k_i)).copy()
        systems[:, np.arange(k_i), np.arange(k_i)] += w_lap * lap_pen
        rhs = wd * coef_j @ coef_i.T  # (k_j, k_i)
        return np.linalg.solve(systems, rhs[:, :, None])[:, :, 0]
    if solver == "cholesky":
        H, b = _normal_matrix(coef_i, coef_j, lap_pen, ops_i, ops_j, w_desc, w_lap)
        return sla.solve(H, b, assume_a="pos", overwrite_a=True).reshape(k_j, k_i)
    return _pcg_fmap(coef_i, coef_j, lap_pen, ops_i, ops_j, w_desc, w_lap)


def _pcg_fmap(
    coef_i: np.ndarray,
    coef_j: np.ndarray,
    lap_pen: np.ndarray,
    ops_i: np.ndarray,
    ops_j: np.ndarray,
    w_desc: float,
    w_lap: float,
) -> np.ndarray:
    """Preconditioned conjugate gradients on the normal equations, in matrix form.

    The operator ``C -> C G_i + G_j C + w_lap pen * C - sum_f (Q_f C P_f^T + Q_f^T C P_f)``
    costs ``O(n_ops k^3)``; the preconditioner is the exact block diagonal of ``H`` (one
    ``(k_i, k_i)`` block per row of ``C``), which leaves out only the cross terms between
    rows.
    """
    k_j, k_i = lap_pen.shape
    wd = w_desc / coef_i.shape[1]
    gram_i = wd * coef_i @ coef_i.T + np.einsum("fab,fcb->ac", ops_i, ops_i)
    gram_j = np.einsum("fba,fbc->ac", ops_j, ops_j)
    ops_i_t = ops_i.transpose(0, 2, 1)
    ops_j_t = ops_j.transpose(0, 2, 1)
    diag = w_lap * lap_pen
    # The cross terms sum_g Q_g C P_g^T over the 2 n_ops pairs (Q, P) = (Q_f, P_f) and
    # (Q_f^T, P_f^T) as two products: C [P_1^T ... P_G^T], then [Q_1 ... Q_G] times those
    # blocks stacked (one batched product per term took 20 % longer: small GEMMs).
    n_g = 2 * len(ops_i)
    q_row = np.concatenate([ops_j, ops_j_t]).transpose(1, 0, 2).reshape(k_j, n_g * k_j)
    p_row = np.concatenate([ops_i_t, ops_i]).transpose(1, 0, 2).reshape(k_i, n_g * k_i)

    def apply(C: np.ndarray) -> np.ndarray:
        terms = (C @ p_row).reshape(k_j, n_g, k_i).transpose(1, 0, 2).reshape(n_g * k_j, k_i)
        return C @ gram_i + gram_j @ C + diag * C - q_row @ terms

    blocks = np.broadcast_to(gram_i, (k_j, k_i, k_i)).copy()
    blocks[:, np.arange(k_i), np.arange(k_i)] += diag + np.diag(gram_j)[:, None]
    # Cross terms inside a block come from diag(Q_f); zero for antisymmetric operators.
    blocks -= np.einsum("fr,fab->rab", np.einsum("frr->fr", ops_j), ops_i + ops_i_t)
    blocks_inv = np.linalg.inv(blocks)

    def precondition(R: np.ndarray) -> np.ndarray:
        return (blocks_inv @ R[:, :, None])[:, :, 0]

    B = wd * coef_j @ coef_i.T
    X = precondition(B)
    R = B - apply(X)
    Z = precondition(R)
    P = Z.copy()
    rz = float((R * Z).sum())
    stop = _CG_RTOL * float(np.linalg.norm(B))
    for _ in range(_CG_MAX_ITER):
        if float(np.linalg.norm(R)) <= stop:
            return X
        AP = apply(P)
        alpha = rz / float((P * AP).sum())
        X += alpha * P
        R -= alpha * AP
        Z = precondition(R)
        rz, rz_old = float((R * Z).sum()), rz
        P = Z + (rz / rz_old) * P
    # Not converged (very ill-conditioned weights): the direct solve is always exact.
    H, b = _normal_matrix(coef_i, coef_j, lap_pen, ops_i, ops_j, w_desc, w_lap)
    return sla.solve(H, b, assume_a="pos", overwrite_a=True).reshape(k_j, k_i)


def _weighted_ops(
    feat_i: ShapeFeatures,
    feat_j: ShapeFeatures,
    w_orient: float,
    w_comm: float,
    orientation: str,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Stacked operator pairs ``(P_f, Q_f)``, each term's weight folded in as a square root."""
    if orientation not in ("direct", "reversing"):
        raise ValueError(f"orientation must be 'direct' or 'reversing', got {orientation!r}")
    sign = 1.0 if orientation == "direct" else -1.0
    pi, pj = [], []
    for name, w, op_i, op_j, s in (
        ("orientation", w_orient, feat_i.orient_ops, feat_j.orient_ops, sign),
        ("multiplication", w_comm, feat_i.mult_ops, feat_j.mult_ops, 1.0),
    ):
        if w == 0 or op_i is None or op_j is None:
            continue
        if op_i.shape[0] != op_j.shape[0]:
            raise ValueError(
                f"{name} operator counts differ: {op_i.shape[0]} on S_i, {op_j.shape[0]} on S_j"
            )
        c = np.sqrt(w / op_i.shape[0])
        pi.append(c * op_i)
        pj.append(s * c * op_j)
    if not pi:
        return None, None
    return np.concatenate(pi), np.concatenate(pj)


def fmap_from_features(
    feat_i: ShapeFeatures,
    feat_j: ShapeFeatures,
    *,
    w_desc: float = 1.0,
    w_lap: float = DEFAULT_W_LAP,
    w_orient: float = DEFAULT_W_ORIENT,
    w_comm: float = DEFAULT_W_COMM,
    orientation: str = "direct",
    solver: str = "cg",
) -> np.ndarray:
    """Functional map ``C_ij`` (functions ``S_i -> S_j``) from precomputed features.

    Parameters
    ----------
    feat_i, feat_j : :func:`shape_features` of ``S_i`` and ``S_j`` (same descriptors).
    w_desc, w_lap, w_orient, w_comm : term weights (module docstring); an operator term is
        dropped when the features do not carry its operators.
    orientation : ``"direct"`` (orientation-preserving maps) or ``"reversing"`` (mirror
        maps: ``O_j`` enters with a minus sign).
    solver : ``"cg"`` (preconditioned conjugate gradients, default) or ``"cholesky"``
        (dense normal equations); both exact (module docstring).

    Returns
    -------
    C_ij : ndarray, shape (k_j, k_i)
    """
    if feat_i.coefs.shape[1] != feat_j.coefs.shape[1]:
        raise ValueError(
            f"descriptor counts differ: {feat_i.coefs.shape[1]} on S_i, "
            f"{feat_j.coefs.shape[1]} on S_j"
        )
    ops_i, ops_j = _weighted_ops(feat_i, feat_j, w_orient, w_comm, orientation)
    return _solve_fmap(
        feat_i.coefs,
        feat_j.coefs,
        feat_i.basis.evals,
        feat_j.basis.evals,
        ops_i,
        ops_j,
        w_desc,
        w_lap,
        solver,
    )


def fmap_from_descriptors(
    basis_i: Basis,
    basis_j: Basis,
    desc_i: np.ndarray,
    desc_j: np.ndarray,
    *,
    k: int = DEFAULT_K,
    w_desc: float = 1.0,
    w_lap: float = DEFAULT_W_LAP,
    w_orient: float = DEFAULT_W_ORIENT,
    orient_ops: tuple[np.ndarray, np.ndarray] | None = None,
    w_comm: float = 0.0,
    orientation: str = "direct",
    solver: str = "cg",
) -> np.ndarray:
    """Functional map ``C_ij`` (functions ``S_i -> S_j``) from corresponding descriptors.

    Minimises the objective of the module docstring.  ``T_ji = p2p_from_fmap(C_ij,
    basis_i.evecs, basis_j.evecs)``; for ``T_ij`` solve with the roles of ``i`` and ``j``
    swapped.

    Parameters
    ----------
    basis_i, basis_j : bases with at least ``k`` eigenpairs.
    desc_i : ``(n_i, d)`` descriptors on ``S_i``; column ``f`` corresponds to column ``f`` of
        ``desc_j`` ``(n_j, d)``.
    k : functional map size.
    w_desc, w_lap, w_orient : term weights.
    orient_ops : ``(O_i (d_o, k, k), O_j (d_o, k, k))`` orientation operators
        (:func:`czo.geometry.descriptors.orientation_operators`); the term is dropped when ``None``.
    w_comm : weight of descriptor commutativity, with the multiplication operators of every
        descriptor column (0, the default, drops the term).
    orientation : ``"direct"`` or ``"reversing"``.
    solver : ``"cg"`` or ``"cholesky"`` (:func:`fmap_from_features`).

    Returns
    -------
    C_ij : ndarray, shape (k, k)
        ``(k_j, k_i)``: carries coefficients of functions on ``S_i`` to ``S_j``.
    """
    feats = []
    for basis, desc, ops, side in (
        (basis_i, desc_i, None if orient_ops is None else orient_ops[0], "i"),
        (basis_j, desc_j, None if orient_ops is None else orient_ops[1], "j"),
    ):
        desc = np.asarray(desc, dtype=np.float64)
        if desc.ndim != 2 or desc.shape[0] != basis.n_vertices:
            raise ValueError(
                f"desc_{side} has shape {desc.shape}, expected ({basis.n_vertices}, d)"
            )
        if basis.k < k:
            raise ValueError(f"basis_{side} has {basis.k} eigenpairs, k={k} asked")
        small = basis.truncate(k)
        coefs = descriptor_coefs(desc, basis, small)
        if ops is not None:
            ops = np.asarray(ops, dtype=np.float64)
            if ops.ndim != 3 or ops.shape[1:] != (k, k):
                raise ValueError(
                    f"orient_ops[{side}] has shape {ops.shape}, expected (d_o, {k}, {k})"
                )
            ops = _unit_frobenius(ops)
        mult = _unit_frobenius(multiplication_operators(small, desc)) if w_comm else None
        feats.append(ShapeFeatures(small, coefs, ops, mult))
    return fmap_from_features(
        feats[0],
        feats[1],
        w_desc=w_desc,
        w_lap=w_lap,
        w_orient=w_orient,
        w_comm=w_comm,
        orientation=orientation,
        solver=solver,
    )
