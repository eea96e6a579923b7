"""Initial point-wise maps for pairs and networks of shapes.

Three ways to get the noisy initial maps that (Consistent) ZoomOut refines:

* :func:`init_automatic` -- WKS descriptors and an orientation-preserving functional map
  (descriptor preservation, commutativity with the Laplacian, with the orientation
  operators of Ren et al. 2018 and with descriptor multiplication), like the
  ``WKSini_direct`` maps distributed with TOSCA_r.
* :func:`init_from_landmarks` -- the same with heat/wave kernel maps to a few consistent
  landmarks added (the SHREC'19 ZoomOut setting uses 5).
* :func:`init_rigid` -- for shapes already roughly aligned in 3-D: rigid ICP, then nearest
  neighbours.

:func:`init_network` runs one of them on every directed edge of a topology
(:mod:`czo.topology`), sharing per-shape work and running edges in a thread pool.

Functional map problem and its normalisation
--------------------------------------------
With ``A_i = Phi_i^+ D_i`` the ``(k, d)`` coefficients of ``d`` descriptors on ``S_i``
(and ``A_j`` of the corresponding ones on ``S_j``), :func:`fmap_from_descriptors` finds the
map ``C_ij`` (``(k, k)``, carries functions ``S_i -> S_j``) minimising

    ``w_desc / d ||C A_i - A_j||^2 + w_lap ||C L_i - L_j C||^2
    + w_orient / d_o sum_f ||C O_i^f - O_j^f C||^2
    + w_comm / d_m sum_f ||C M_i^f - M_j^f C||^2``

with ``O^f`` the orientation operators of Ren et al. 2018 (``-O_j^f`` for
orientation-reversing maps, see :mod:`czo.descriptors`) and ``M^f = Phi^+ diag(f) Phi`` the
multiplication operators of descriptor commutativity (Nogneng & Ovsjanikov 2017), both
built from every 10th WKS band.  The last term is not in the issue's objective; it is kept
because it lowered the mean error of :func:`init_automatic` (mean Euclidean distance to the
ground truth, unit area) from 0.035 to 0.029 on the first 30 FAUST_r test pairs and from
0.039 to 0.037 on 30 random TOSCA_r test pairs.

So that the defaults work on any dataset and descriptor count:

* every descriptor is scaled to unit ``M``-norm on its own shape (``sum mass f^2 = 1``) and
  the term is averaged over descriptors;
* ``L = diag(evals) / s`` with ``s`` the larger of the two ``k``-th eigenvalues, so the
  Laplacian penalty ``(lambda_i,c - lambda_j,r)^2 / s^2`` lies in ``[0, 1]``;
* every operator ``O^f``, ``M^f`` is scaled to unit Frobenius norm and each term is averaged
  over its operators.

For a near-isometry ``C_ij`` is close to orthogonal, so each normalised term is of order one
when the map is wrong.  The default weights were chosen on those pairs, where the mean
error changes by less than 10 % for ``w_lap`` in ``[0.1, 0.3]``, ``w_orient`` in
``[0.03, 0.3]`` and ``w_comm`` in ``[0.1, 0.3]``.  Without the orientation (and
commutativity) terms, 19 of the 30 FAUST_r maps were wrong (error above 0.15; mean 0.19):
WKS cannot tell left from right.

Solvers
-------
Without operator terms the problem separates by rows of ``C`` (``k`` systems of size ``k``).
With them, writing every operator term as ``sum_f ||C P_f - Q_f C||^2`` (weights folded
into ``P_f, Q_f``), the normal equations of ``vec(C)`` (row-major) are

    ``H = w_desc/d (I (x) A_i A_i^T) + w_lap diag((l_i,c - l_j,r)^2)
    + sum_f [I (x) P_f P_f^T + Q_f^T Q_f (x) I - Q_f (x) P_f - Q_f^T (x) P_f^T]``

(``k^2 x k^2``, 2500 unknowns at ``k = 50``).  Two exact solvers:

* ``"cg"`` (default): conjugate gradients on the matrix form of ``H`` (``O(n_ops k^3)`` per
  product), preconditioned by the exact block diagonal of ``H`` (one ``(k, k)`` block per
  row of ``C``), to a relative residual of ``1e-10`` (within ``1e-8`` of the direct solve);
* ``"cholesky"``: ``H`` formed densely (the Kronecker sums by one GEMM over the stacked
  operators) and factorised, ``O(k^6 / 3)``.

Measured on a FAUST_r pair at ``k = 50`` with the default 20 operators (one BLAS thread,
shared cores): 40-60 iterations and 0.09 s for CG against 1.1-1.3 s for Cholesky
(unpreconditioned CG needs about 1400 iterations), so CG is the default; it falls back to
Cholesky if it has not converged after 1000 iterations.

Directions
----------
``C_ij`` gives ``T_ji : S_j -> S_i`` by Eq. (2) (:func:`czo.maps.p2p_from_fmap`).  The map
``T_ij`` that the initialisers return comes from solving the reverse problem for ``C_ji``
(functions ``S_j -> S_i``), so that Eq. (2) is used in its own direction.  ``C_ij^T``
(``C_ji ~ C_ij^T`` for near-isometries) would save that solve (about 0.1 s) and measured
about the same with the default terms (mean Euclidean error on 30 FAUST_r pairs 0.027
against 0.029 for the reverse solve, on 30 TOSCA_r pairs 0.037 for both; without the
commutativity term it was worse, 0.042 against 0.034 on FAUST_r); the reverse solve is kept
because it does not assume ``C`` orthogonal, which fails for non-isometric pairs.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

from .descriptors import (
    landmark_descriptors,
    multiplication_operators,
    orientation_operators,
    wks,
)
from .maps import p2p_from_fmap, pinv_mass
from .mesh import Mesh, vertex_areas
from .spectral import Basis

__all__ = [
    "ShapeFeatures",
    "shape_features",
    "fmap_from_descriptors",
    "fmap_from_features",
    "init_automatic",
    "init_from_landmarks",
    "init_rigid",
    "init_network",
    "rigid_icp",
]

# Defaults chosen on FAUST_r and TOSCA_r test pairs (module docstring).
DEFAULT_K = 50
DEFAULT_W_LAP = 1e-1
DEFAULT_W_ORIENT = 1e-1
DEFAULT_N_DESCRIPTORS = 100
DEFAULT_W_COMM = 1e-1
DEFAULT_OP_STEP = 10  # one orientation / multiplication operator per this many WKS bands
# PCG stops at this relative residual (solution within ~1e-8 of the direct solve).
_CG_RTOL = 1e-10
_CG_MAX_ITER = 1000


@dataclass(frozen=True, eq=False)
class ShapeFeatures:
    """Per-shape data of the descriptor-based functional map problem.

    Attributes
    ----------
    basis : Basis
        Truncated to ``k`` eigenpairs.
    coefs : ndarray, shape (k, d)
        ``Phi^+`` of the descriptors, each scaled to unit ``M``-norm.
    orient_ops : ndarray, shape (d_o, k, k), or None
        Orientation operators (:func:`czo.descriptors.orientation_operators`), each scaled
        to unit Frobenius norm.
    mult_ops : ndarray, shape (d_m, k, k), or None
        Multiplication operators (:func:`czo.descriptors.multiplication_operators`), each
        scaled to unit Frobenius norm.
    """

    basis: Basis
    coefs: np.ndarray
    orient_ops: np.ndarray | None = None
    mult_ops: np.ndarray | None = None

    @property
    def k(self) -> int:
        return self.basis.k


def _unit_mass_norm(desc: np.ndarray, mass: np.ndarray) -> np.ndarray:
    norm = np.sqrt(mass @ desc**2)
    return desc / np.maximum(norm, 1e-300)


def _unit_frobenius(ops: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(ops.reshape(ops.shape[0], -1), axis=1)
    return ops / np.maximum(norm, 1e-300)[:, None, None]


def shape_features(
    mesh: Mesh,
    basis: Basis,
    *,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    landmarks: np.ndarray | None = None,
    n_landmark_scales: int = 20,
    op_step: int | None = DEFAULT_OP_STEP,
) -> ShapeFeatures:
    """WKS (and optional landmark) descriptors of one shape, projected on its basis.

    Parameters
    ----------
    mesh : consistently oriented mesh of ``basis``.
    basis : Laplace--Beltrami basis with at least ``k`` eigenpairs; the descriptors use all
        of it, the functional map its first ``k``.
    k : functional map size.
    n_descriptors : WKS bands.
    landmarks : ``(L,)`` vertex ids, the same order on every shape; adds
        ``L * n_landmark_scales`` wave kernel maps (:func:`czo.descriptors.landmark_descriptors`).
    n_landmark_scales : scales per landmark.
    op_step : build orientation and multiplication operators from every ``op_step``-th WKS
        band; ``None`` for none.

    Returns
    -------
    ShapeFeatures
    """
    if basis.k < k:
        raise ValueError(f"{mesh.name or 'mesh'}: basis has {basis.k} eigenpairs, k={k} asked")
    desc = wks(basis, n_descriptors)
    orient = mult = None
    if op_step:
        bands = desc[:, ::op_step]
        orient = _unit_frobenius(orientation_operators(mesh, basis, bands, k=k))
        mult = _unit_frobenius(multiplication_operators(basis, bands, k=k))
    if landmarks is not None:
        desc = np.hstack([desc, landmark_descriptors(basis, landmarks, n_scales=n_landmark_scales)])
    small = basis.truncate(k)
    coefs = pinv_mass(small.evecs, small.mass) @ _unit_mass_norm(desc, basis.mass)
    return ShapeFeatures(small, coefs, orient, mult)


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

    def apply(C: np.ndarray) -> np.ndarray:
        cross = (ops_j @ C[None] @ ops_i_t).sum(axis=0) + (ops_j_t @ C[None] @ ops_i).sum(axis=0)
        return C @ gram_i + gram_j @ C + diag * C - cross

    blocks = np.broadcast_to(gram_i, (k_j, k_i, k_i)).copy()
    blocks[:, np.arange(k_i), np.arange(k_i)] += diag + np.diag(gram_j)[:, None]
    # Cross terms inside a block come from diag(Q_f); zero for antisymmetric operators.
    blocks -= np.einsum("fr,fab->rab", np.einsum("frr->fr", ops_j), ops_i + ops_i_t)
    blocks_inv = np.linalg.inv(blocks)

    def precondition(R: np.ndarray) -> np.ndarray:
        return np.einsum("rab,rb->ra", blocks_inv, R)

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
        (:func:`czo.descriptors.orientation_operators`); the term is dropped when ``None``.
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
        desc = _unit_mass_norm(desc, basis.mass)
        coefs = pinv_mass(small.evecs, small.mass) @ desc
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


def _p2p_from_features(
    feat_i: ShapeFeatures, feat_j: ShapeFeatures, n_jobs: int | None, **weights: float
) -> np.ndarray:
    """``T_ij`` via the reverse problem ``C_ji`` (functions ``S_j -> S_i``)."""
    fmap_ji = fmap_from_features(feat_j, feat_i, **weights)
    return p2p_from_fmap(fmap_ji, feat_j.basis.evecs, feat_i.basis.evecs, n_jobs=n_jobs)


def init_automatic(
    mesh_i: Mesh,
    mesh_j: Mesh,
    basis_i: Basis,
    basis_j: Basis,
    *,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    w_lap: float = DEFAULT_W_LAP,
    w_orient: float = DEFAULT_W_ORIENT,
    w_comm: float = DEFAULT_W_COMM,
    n_jobs: int | None = None,
) -> np.ndarray:
    """Initial map ``T_ij : S_i -> S_j`` from WKS and an orientation-preserving functional map.

    Parameters
    ----------
    mesh_i, mesh_j : consistently oriented (outward) meshes.
    basis_i, basis_j : their bases, at least ``k`` eigenpairs (more sharpen the WKS).
    k : functional map size.
    n_descriptors : WKS bands.
    w_lap, w_orient, w_comm : weights (module docstring).
    n_jobs : threads of the nearest-neighbour search (1 inside worker pools).

    Returns
    -------
    p2p_ij : ndarray, shape (n_i,), int64
    """
    feat_i = shape_features(mesh_i, basis_i, k=k, n_descriptors=n_descriptors)
    feat_j = shape_features(mesh_j, basis_j, k=k, n_descriptors=n_descriptors)
    return _p2p_from_features(feat_i, feat_j, n_jobs, w_lap=w_lap, w_orient=w_orient, w_comm=w_comm)


def init_from_landmarks(
    mesh_i: Mesh,
    mesh_j: Mesh,
    basis_i: Basis,
    basis_j: Basis,
    landmarks_i: np.ndarray,
    landmarks_j: np.ndarray,
    *,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    w_lap: float = DEFAULT_W_LAP,
    w_orient: float = DEFAULT_W_ORIENT,
    w_comm: float = DEFAULT_W_COMM,
    n_jobs: int | None = None,
) -> np.ndarray:
    """Initial map ``T_ij : S_i -> S_j`` from landmarks, WKS, commutativity and orientation.

    Parameters
    ----------
    mesh_i, mesh_j, basis_i, basis_j : as in :func:`init_automatic`.
    landmarks_i : ``(L,)`` vertex ids on ``S_i``; ``landmarks_i[l]`` corresponds to
        ``landmarks_j[l]`` ``(L,)`` on ``S_j``.
    k, n_descriptors, w_lap, w_orient, w_comm, n_jobs : as in :func:`init_automatic`.

    Returns
    -------
    p2p_ij : ndarray, shape (n_i,), int64
    """
    landmarks_i, landmarks_j = np.asarray(landmarks_i), np.asarray(landmarks_j)
    if landmarks_i.shape != landmarks_j.shape:
        raise ValueError(
            f"landmark lists differ in length: {landmarks_i.shape} on {mesh_i.name or 'S_i'}, "
            f"{landmarks_j.shape} on {mesh_j.name or 'S_j'}"
        )
    feat_i = shape_features(
        mesh_i, basis_i, k=k, n_descriptors=n_descriptors, landmarks=landmarks_i
    )
    feat_j = shape_features(
        mesh_j, basis_j, k=k, n_descriptors=n_descriptors, landmarks=landmarks_j
    )
    return _p2p_from_features(feat_i, feat_j, n_jobs, w_lap=w_lap, w_orient=w_orient, w_comm=w_comm)


def _kabsch(src: np.ndarray, dst: np.ndarray, w: np.ndarray, scale: bool):
    """Weighted similarity ``dst ~ s R src + t`` (Umeyama): returns ``(s, R, t)``."""
    w = w / w.sum()
    mu_s, mu_d = w @ src, w @ dst
    xs, xd = src - mu_s, dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    U, sig, Vt = np.linalg.svd(cov)
    D = np.ones(3)
    D[2] = np.sign(np.linalg.det(U @ Vt)) or 1.0  # a rotation, never a reflection
    R = (U * D) @ Vt
    s = float((sig * D).sum() / (w @ (xs**2).sum(axis=1))) if scale else 1.0
    return s, R, mu_d - s * R @ mu_s


def rigid_icp(
    vertices_i: np.ndarray,
    vertices_j: np.ndarray,
    *,
    weights_i: np.ndarray | None = None,
    n_iter: int = 30,
    scale: bool = False,
    tol: float = 1e-7,
) -> tuple[np.ndarray, np.ndarray]:
    """Rigid (or similarity) ICP aligning ``S_i`` onto ``S_j``.

    Starts by matching the weighted centroids, then alternates nearest neighbours
    (``S_i -> S_j``, cKDTree) and a weighted Kabsch/Umeyama fit until the mean squared
    distance stops improving by more than ``tol`` (relative).

    Parameters
    ----------
    vertices_i : ``(n_i, 3)`` moving points; vertices_j : ``(n_j, 3)`` fixed points.
    weights_i : ``(n_i,)`` point weights (vertex areas); uniform when ``None``.
    n_iter : maximum iterations.
    scale : also fit a uniform scale.
    tol : relative improvement below which it stops.

    Returns
    -------
    aligned_i : ndarray, shape (n_i, 3)
        ``s R v + t`` for every vertex of ``S_i``.
    p2p_ij : ndarray, shape (n_i,), int64
        Nearest vertex of ``S_j`` to every aligned vertex of ``S_i``.
    """
    src = np.asarray(vertices_i, dtype=np.float64)
    dst = np.asarray(vertices_j, dtype=np.float64)
    w = np.ones(len(src)) if weights_i is None else np.asarray(weights_i, dtype=np.float64)
    tree = cKDTree(dst)
    moved = src - w @ src / w.sum() + dst.mean(axis=0)
    dist, p2p = tree.query(moved)
    prev = float(w @ dist**2 / w.sum())
    for _ in range(n_iter):
        s, R, t = _kabsch(src, dst[p2p], w, scale)
        moved = s * src @ R.T + t
        dist, p2p = tree.query(moved)
        err = float(w @ dist**2 / w.sum())
        if prev - err <= tol * max(prev, 1e-300):
            break
        prev = err
    return moved, p2p.astype(np.int64)


def init_rigid(mesh_i: Mesh, mesh_j: Mesh, *, n_iter: int = 30, scale: bool = False) -> np.ndarray:
    """Initial map ``T_ij : S_i -> S_j`` for shapes roughly aligned in 3-D.

    Rigid ICP (:func:`rigid_icp`, vertex areas as weights) from the centroid-matched pose,
    then each vertex of ``S_i`` goes to its nearest vertex of ``S_j``.  ICP converges to the
    nearest local optimum: rotations beyond a few tens of degrees need a better start.

    Returns
    -------
    p2p_ij : ndarray, shape (n_i,), int64
    """
    return rigid_icp(
        mesh_i.vertices,
        mesh_j.vertices,
        weights_i=vertex_areas(mesh_i.vertices, mesh_i.faces),
        n_iter=n_iter,
        scale=scale,
    )[1]


def init_network(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    edges: Sequence[tuple[int, int]],
    method: str = "auto",
    landmarks: Sequence[np.ndarray] | None = None,
    n_jobs: int | None = None,
    *,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    w_lap: float = DEFAULT_W_LAP,
    w_orient: float = DEFAULT_W_ORIENT,
    w_comm: float = DEFAULT_W_COMM,
) -> dict[tuple[int, int], np.ndarray]:
    """Initial maps on every directed edge of a network.

    Per-shape features (descriptors, operators) are computed once per shape,
    then one functional map is solved per edge.  Shapes and edges run in a thread pool with
    BLAS limited to one thread per task (parallel over tasks, never nested pools).

    Parameters
    ----------
    meshes : the ``n`` shapes; bases : their bases (not needed for ``"rigid"``).
    edges : directed ``(i, j)`` pairs (:mod:`czo.topology`).
    method : ``"auto"`` (:func:`init_automatic`), ``"landmarks"``
        (:func:`init_from_landmarks`) or ``"rigid"`` (:func:`init_rigid`).
    landmarks : per shape ``(L,)`` vertex ids, consistently ordered (``"landmarks"`` only).
    n_jobs : worker threads (default: all cores).
    k, n_descriptors, w_lap, w_orient, w_comm : as in :func:`init_automatic`.

    Returns
    -------
    dict mapping ``(i, j)`` to ``p2p_ij`` ``(n_i,)`` int64, for every edge.
    """
    n = len(meshes)
    edges = [(int(i), int(j)) for i, j in edges]
    for i, j in edges:
        if not (0 <= i < n and 0 <= j < n) or i == j:
            raise ValueError(f"edge ({i}, {j}) is not a pair of distinct shapes in 0..{n - 1}")
    if method not in ("auto", "landmarks", "rigid"):
        raise ValueError(f"unknown method {method!r}; use 'auto', 'landmarks' or 'rigid'")
    if method == "landmarks" and (landmarks is None or len(landmarks) != n):
        raise ValueError(f"method 'landmarks' needs one landmark array per shape ({n})")
    if method != "rigid" and len(bases) != n:
        raise ValueError(f"got {len(bases)} bases for {n} meshes")
    n_jobs = n_jobs or os.cpu_count() or 1
    used = sorted({s for e in edges for s in e})

    with threadpool_limits(1), ThreadPoolExecutor(n_jobs) as pool:
        if method == "rigid":
            maps = pool.map(lambda e: init_rigid(meshes[e[0]], meshes[e[1]]), edges)
            return dict(zip(edges, maps, strict=True))

        def features(s: int) -> ShapeFeatures:
            lms = None if landmarks is None or method != "landmarks" else landmarks[s]
            return shape_features(
                meshes[s], bases[s], k=k, n_descriptors=n_descriptors, landmarks=lms
            )

        feats = dict(zip(used, pool.map(features, used), strict=True))
        maps = pool.map(
            lambda e: _p2p_from_features(
                feats[e[0]], feats[e[1]], 1, w_lap=w_lap, w_orient=w_orient, w_comm=w_comm
            ),
            edges,
        )
        return dict(zip(edges, maps, strict=True))
