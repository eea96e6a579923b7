"""What the baselines share: encoding and Eq. (2) per edge.

Their results are :class:`czo.maps.result.EdgeMapsResult` (re-exported here).

Directions follow ``docs/conventions.md``: a network edge ``(i, j)`` holds ``p2p_ij``
(``S_i -> S_j``, int ``(n_i,)``), whose functional map ``C_ji = Phi_i^+ Pi_ij Phi_j``
(``(k, k)``) carries functions of ``S_j`` to ``S_i``.  Functional maps are keyed by their own
direction: ``fmaps[(j, i)]`` is ``C_ji``, the encoding of the point-wise edge ``(i, j)``.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from concurrent.futures import Executor

import numpy as np

from czo.geometry.shape import Shape, mesh_patches
from czo.maps.convert import fmap_from_p2p, p2p_from_fmap
from czo.maps.network import MapNetwork
from czo.maps.result import EdgeMapsResult
from czo.parallel import run_tasks
from czo.sync.encode import sample_pinv

__all__ = ["EdgeMapsResult", "encode_edges", "edge_maps_from_fmaps"]


def encode_edges(
    shapes: Sequence[Shape], network: MapNetwork, k: int
) -> dict[tuple[int, int], np.ndarray]:
    """Eq. (1) on the samples for every edge: ``{(j, i): C_ji}`` from ``p2p_ij``.

    ``C_ji = Phi_i[samples_i]^+ Phi_j[p2p_ij[samples_i]]`` (least squares, ``(k, k)``) carries
    functions of ``S_j`` to ``S_i``; keys are the functional direction ``(j, i)``.
    """
    pinvs = [sample_pinv(s, k) for s in shapes]
    return {
        (j, i): fmap_from_p2p(p2p[shapes[i].samples], shapes[j].basis.evecs[:, :k], pinvs[i])
        for (i, j), p2p in network.maps.items()
    }


class _EdgeFromFmap:
    """Per-edge task: ``p2p_ij`` from ``C_ji`` by Eq. (2) (picklable for any executor)."""

    def __init__(self, shapes: Sequence[Shape], fmaps: Mapping[tuple[int, int], np.ndarray]):
        self.evecs = [s.basis.evecs for s in shapes]
        self.patches = [mesh_patches(s.mesh) for s in shapes]  # the exact map, pruned search
        self.fmaps = fmaps

    def __call__(self, edge: tuple[int, int]) -> np.ndarray:
        i, j = edge
        # p2p_from_fmap(C_ab, Phi_a, Phi_b) returns T_ba; here a = j, b = i.
        return p2p_from_fmap(
            self.fmaps[(j, i)],
            self.evecs[j],
            self.evecs[i],
            n_jobs=1,
            patches_i=self.patches[j],
            patches_j=self.patches[i],
        )


def edge_maps_from_fmaps(
    shapes: Sequence[Shape],
    fmaps: Mapping[tuple[int, int], np.ndarray],
    edges: Sequence[tuple[int, int]],
    executor: Executor | None = None,
) -> dict[tuple[int, int], np.ndarray]:
    """Dense ``{(i, j): p2p_ij}`` for the point-wise ``edges`` from ``fmaps[(j, i)] = C_ji``.

    ``T_ij(p) = argmin_q || Phi_j(q) C_ji^T - Phi_i(p) ||`` over all vertices (Eq. 2), one
    task per edge through :func:`czo.parallel.run_tasks`.
    """
    maps = run_tasks(_EdgeFromFmap(shapes, fmaps), edges, executor)
    return dict(zip(edges, maps, strict=True))
