"""Initial maps on every directed edge of a topology, sharing the per-shape work."""

from __future__ import annotations

import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from threadpoolctl import threadpool_limits

from czo.geometry.mesh import Mesh
from czo.geometry.spectral import Basis
from czo.initial_maps.automatic import _p2p_from_features
from czo.initial_maps.features import (
    DEFAULT_K,
    DEFAULT_N_DESCRIPTORS,
    DEFAULT_W_COMM,
    DEFAULT_W_LAP,
    DEFAULT_W_ORIENT,
    ShapeFeatures,
    shape_features,
)
from czo.initial_maps.rigid import init_rigid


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
    edges : directed ``(i, j)`` pairs (:mod:`czo.maps.topology`).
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
