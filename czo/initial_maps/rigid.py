"""Initial maps for shapes already roughly aligned in 3-D: rigid ICP, then nearest
neighbours."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from czo.geometry.mesh import Mesh, vertex_areas


def fit_similarity(src: np.ndarray, dst: np.ndarray, w: np.ndarray, scale: bool):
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
        s, R, t = fit_similarity(src, dst[p2p], w, scale)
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
