"""Automatic initial maps: descriptor-based functional maps, then Eq. (2).

``T_ij`` comes from solving the reverse problem ``C_ji`` (functions ``S_j -> S_i``), so
Eq. (2) (:func:`czo.maps.convert.p2p_from_fmap`) is used in its own direction and no
orthogonality of ``C`` is assumed.
"""

from __future__ import annotations

import numpy as np

from czo.geometry.mesh import Mesh
from czo.geometry.spectral import Basis
from czo.initial_maps.features import (
    DEFAULT_K,
    DEFAULT_N_DESCRIPTORS,
    DEFAULT_W_COMM,
    DEFAULT_W_LAP,
    DEFAULT_W_ORIENT,
    ShapeFeatures,
    shape_features,
)
from czo.initial_maps.fmap_solve import fmap_from_features
from czo.maps.convert import p2p_from_fmap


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
