"""Automatic initial maps for a pair: descriptor-based functional maps, then Eq. (2).

A descriptor-based map ``T_ij`` comes from solving the reverse problem ``C_ji`` (functions
``S_j -> S_i``), so Eq. (2) (:func:`czo.maps.convert.p2p_from_fmap`) is used in its own
direction and no orthogonality of ``C`` is assumed.  :func:`init_automatic` treats the pair
as a network of its two directions (:func:`czo.initial_maps.hypotheses.automatic_network`):
hypotheses per direction, chosen by their own cost and by agreeing with the reverse map.
"""

from __future__ import annotations

from concurrent.futures import Executor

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
from czo.initial_maps.hypotheses import automatic_network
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
    executor: Executor | None = None,
) -> np.ndarray:
    """Initial map ``T_ij : S_i -> S_j`` from WKS and orientation-preserving functional maps.

    Solves both directions, keeps the hypotheses of
    :func:`czo.initial_maps.hypotheses.automatic_network` for each and returns the one
    chosen for ``(i, j)``.

    Parameters
    ----------
    mesh_i, mesh_j : consistently wound meshes (area-normalised).
    basis_i, basis_j : their bases, at least ``k`` eigenpairs (more sharpen the WKS).
    k : functional map size.
    n_descriptors : WKS bands.
    w_lap, w_orient, w_comm : weights (module docstring).
    executor : where the per-direction tasks run (default: a thread pool over the cores,
        :func:`czo.parallel.run_tasks`).

    Returns
    -------
    p2p_ij : ndarray, shape (n_i,), int64
    """
    feats = [
        shape_features(m, b, k=k, n_descriptors=n_descriptors)
        for m, b in ((mesh_i, basis_i), (mesh_j, basis_j))
    ]
    auto = automatic_network(
        [mesh_i, mesh_j],
        feats,
        [basis_i, basis_j],
        [(0, 1), (1, 0)],
        executor=executor,
        w_lap=w_lap,
        w_orient=w_orient,
        w_comm=w_comm,
    )
    return auto.maps[(0, 1)]
