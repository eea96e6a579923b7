"""Initial maps from a few consistent landmarks: the automatic problem with heat/wave
kernel maps to the landmarks added (the SHREC'19 ZoomOut setting uses 5)."""

from __future__ import annotations

import numpy as np

from czo.geometry.mesh import Mesh
from czo.geometry.spectral import Basis
from czo.initial_maps.automatic import _p2p_from_features
from czo.initial_maps.features import (
    DEFAULT_K,
    DEFAULT_N_DESCRIPTORS,
    DEFAULT_W_COMM,
    DEFAULT_W_LAP,
    DEFAULT_W_ORIENT,
    shape_features,
)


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
