"""Initial maps on every directed edge of a topology, sharing the per-shape work."""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from functools import partial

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
    ShapeFeatures,
    shape_features,
)
from czo.initial_maps.rigid import init_rigid
from czo.parallel import run_tasks


def init_network(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    edges: Sequence[tuple[int, int]],
    method: str = "auto",
    landmarks: Sequence[np.ndarray] | None = None,
    *,
    executor: Executor | None = None,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    w_lap: float = DEFAULT_W_LAP,
    w_orient: float = DEFAULT_W_ORIENT,
    w_comm: float = DEFAULT_W_COMM,
) -> dict[tuple[int, int], np.ndarray]:
    """Initial maps on every directed edge of a network.

    Per-shape features (descriptors, operators) are computed once per shape,
    then one functional map is solved per edge.  Shapes and edges are tasks of ``executor``
    (:func:`czo.parallel.run_tasks`: BLAS limited to one thread per task, never nested pools).

    Parameters
    ----------
    meshes : the ``n`` shapes; bases : their bases (not needed for ``"rigid"``).
    edges : directed ``(i, j)`` pairs (:mod:`czo.maps.topology`).
    method : ``"auto"`` (:func:`init_automatic`), ``"landmarks"``
        (:func:`init_from_landmarks`) or ``"rigid"`` (:func:`init_rigid`).
    landmarks : per shape ``(L,)`` vertex ids, consistently ordered (``"landmarks"`` only).
    executor : a :class:`concurrent.futures.Executor` for the per-shape and per-edge tasks
        (default: a thread pool over the cores).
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
    if method == "rigid":
        maps = run_tasks(partial(_rigid_edge, meshes), edges, executor)
        return dict(zip(edges, maps, strict=True))
    used = sorted({s for e in edges for s in e})
    lms = landmarks if method == "landmarks" else None
    features = partial(_features, meshes, bases, lms, k, n_descriptors)
    feats = dict(zip(used, run_tasks(features, used, executor), strict=True))
    weights = {"w_lap": w_lap, "w_orient": w_orient, "w_comm": w_comm}
    maps = run_tasks(partial(_edge_map, feats, weights), edges, executor)
    return dict(zip(edges, maps, strict=True))


# Module-level tasks, so that any executor (processes, Dask) can pickle them.


def _rigid_edge(meshes: Sequence[Mesh], edge: tuple[int, int]) -> np.ndarray:
    return init_rigid(meshes[edge[0]], meshes[edge[1]])


def _features(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    landmarks: Sequence[np.ndarray] | None,
    k: int,
    n_descriptors: int,
    s: int,
) -> ShapeFeatures:
    lms = None if landmarks is None else landmarks[s]
    return shape_features(meshes[s], bases[s], k=k, n_descriptors=n_descriptors, landmarks=lms)


def _edge_map(
    feats: dict[int, ShapeFeatures], weights: dict[str, float], edge: tuple[int, int]
) -> np.ndarray:
    return _p2p_from_features(feats[edge[0]], feats[edge[1]], 1, **weights)
