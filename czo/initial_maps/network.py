"""Initial maps on every directed edge of a topology, sharing the per-shape work."""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from typing import Any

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
from czo.initial_maps.hypotheses import DEFAULT_HYPOTHESES, AutomaticMaps, choose_on_network
from czo.initial_maps.rigid import init_rigid
from czo.parallel import runner_for


def init_network(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    edges: Sequence[tuple[int, int]],
    method: str = "auto",
    landmarks: Sequence[np.ndarray | None] | None = None,
    *,
    executor: Executor | None = None,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    w_lap: float = DEFAULT_W_LAP,
    w_orient: float = DEFAULT_W_ORIENT,
    w_comm: float = DEFAULT_W_COMM,
) -> dict[tuple[int, int], np.ndarray]:
    """Initial maps on every directed edge of a network.

    Per-shape features (descriptors, operators) are computed once per shape, then one
    functional map is solved per edge.  With ``"auto"`` every edge gets several hypotheses and
    the network chooses among them (:func:`automatic_init`, which also returns the costs and
    choices).  Shapes and edges are tasks of ``executor`` (:class:`czo.parallel.Runner`: BLAS
    limited to one thread per task, never nested pools).

    Parameters
    ----------
    meshes : the ``n`` shapes; bases : their bases (not needed for ``"rigid"``).
    edges : directed ``(i, j)`` pairs (:mod:`czo.maps.topology`).
    method : ``"auto"`` (hypotheses chosen by the network), ``"landmarks"``
        (:func:`init_from_landmarks`) or ``"rigid"`` (:func:`init_rigid`).
    landmarks : per shape ``(L,)`` vertex ids, consistently ordered (``"landmarks"`` only),
        or ``None`` for a shape without landmarks: edges between two landmarked shapes then
        keep the landmark problem and the others get automatic maps, chosen by the network
        with the landmark maps fixed (:func:`automatic_init`).
    executor : a :class:`concurrent.futures.Executor` for the per-shape and per-edge tasks
        (default: a thread pool over the cores), or a ``dask.distributed.Client``
        (:mod:`czo.cluster`: each shape is sent once, its features stay on the cluster).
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
    if method == "landmarks":
        _check_landmarks(landmarks)
    if method != "rigid" and len(bases) != n:
        raise ValueError(f"got {len(bases)} bases for {n} meshes")
    partial = method == "landmarks" and any(lm is None for lm in landmarks)
    if method == "auto" or partial:
        return automatic_init(
            meshes,
            bases,
            edges,
            executor=executor,
            k=k,
            n_descriptors=n_descriptors,
            landmarks=landmarks if partial else None,
            w_lap=w_lap,
            w_orient=w_orient,
            w_comm=w_comm,
        ).maps
    with runner_for(executor) as run:
        if method == "rigid":
            parts = run.put(list(meshes))
            maps = run.gather([run.submit(init_rigid, parts[i], parts[j]) for i, j in edges])
            return dict(zip(edges, maps, strict=True))
        # One task per shape, whose features stay where they were computed (a Dask worker),
        # then one task per edge that receives just its two shapes' features.
        used = sorted({s for e in edges for s in e})
        feats = {
            s: run.submit(
                _features,
                meshes[s],
                bases[s],
                None if method != "landmarks" else landmarks[s],
                k,
                n_descriptors,
            )
            for s in used
        }
        weights = {"w_lap": w_lap, "w_orient": w_orient, "w_comm": w_comm}
        maps = run.gather([run.submit(_edge_map, feats[i], feats[j], weights) for i, j in edges])
    return dict(zip(edges, maps, strict=True))


def _check_landmarks(landmarks: Sequence[np.ndarray | None]) -> None:
    """Raise ``ValueError`` unless some shape has landmarks and all have the same count."""
    counts = {len(lm) for lm in landmarks if lm is not None}
    if not counts:
        raise ValueError("method 'landmarks': no shape has landmarks")
    if len(counts) > 1:
        raise ValueError(f"landmark arrays differ in length ({sorted(counts)})")


# Module-level tasks, so that any executor (processes, Dask) can pickle them.


def _features(
    mesh: Mesh, basis: Basis, landmarks: np.ndarray | None, k: int, n_descriptors: int
) -> ShapeFeatures:
    return shape_features(mesh, basis, k=k, n_descriptors=n_descriptors, landmarks=landmarks)


def _edge_map(
    feat_i: ShapeFeatures, feat_j: ShapeFeatures, weights: dict[str, float]
) -> np.ndarray:
    return _p2p_from_features(feat_i, feat_j, 1, **weights)


def automatic_init(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    edges: Sequence[tuple[int, int]],
    *,
    executor: Executor | Any | None = None,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    hypotheses: Sequence[str] = DEFAULT_HYPOTHESES,
    landmarks: Sequence[np.ndarray | None] | None = None,
    **weights: float,
) -> AutomaticMaps:
    """``init_network(..., method="auto")`` with the hypotheses, costs and choices.

    Each shape is placed once (:meth:`czo.parallel.Runner.put`) and its features stay where
    they were computed; each edge's tasks receive only its two shapes' data.

    Parameters
    ----------
    meshes, bases, edges, executor, k, n_descriptors : as in :func:`init_network`.
    hypotheses : candidates per edge (:data:`czo.initial_maps.hypotheses.HYPOTHESES`;
        ``("fmap",)`` is one descriptor map per edge, no choice).
    landmarks : per shape ``(L,)`` vertex ids or ``None`` (the same ``L`` wherever given).
        An edge between two shapes with landmarks gets the landmark map
        (:func:`init_from_landmarks`) as its only candidate; the other edges get the
        automatic hypotheses, and the cycles through the landmark maps take part in their
        choice (:attr:`AutomaticMaps.fixed` lists them: make them the network's ``trusted``
        edges, as ``czo sync`` does, so that the refinement's voting gives them weight 1;
        their maps are re-encoded and refined like the others).  The shapes
        with landmarks come out right; the others improve with the share of edges the
        landmarks fix (SHREC'07 human, 5 and 10 of 20 shapes: docs/benchmarks.md,
        "Landmarks on some shapes").
    **weights : ``w_lap``, ``w_orient``, ``w_comm`` of the functional map problem.

    Returns
    -------
    AutomaticMaps (:mod:`czo.initial_maps.hypotheses`); ``.maps`` is what
    :func:`init_network` returns.
    """
    edges = [(int(i), int(j)) for i, j in edges]
    used = sorted({s for e in edges for s in e})
    with runner_for(executor) as run:
        parts = dict(zip(used, run.put([meshes[s] for s in used]), strict=True))
        placed = dict(zip(used, run.put([bases[s] for s in used]), strict=True))
        feats = {
            s: run.submit(_features, parts[s], placed[s], None, k, n_descriptors) for s in used
        }
        fixed = {}
        if landmarks is not None:
            if len(landmarks) != len(meshes):
                raise ValueError(f"got {len(landmarks)} landmark entries for {len(meshes)} meshes")
            marked = {s for s in used if landmarks[s] is not None}
            if marked:
                _check_landmarks(landmarks)
            lm_feats = {
                s: run.submit(_features, parts[s], placed[s], landmarks[s], k, n_descriptors)
                for s in marked
            }
            fixed = {
                (i, j): run.submit(_edge_map, lm_feats[i], lm_feats[j], weights)
                for i, j in edges
                if i in marked and j in marked
            }
        return choose_on_network(
            run, meshes, parts, placed, feats, edges, hypotheses=hypotheses, fixed=fixed, **weights
        )
