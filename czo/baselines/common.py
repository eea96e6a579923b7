"""What the baselines share: the edge-map result, input checks, encoding and Eq. (2) per edge.

Directions follow ``docs/conventions.md``: a network edge ``(i, j)`` holds ``p2p_ij``
(``S_i -> S_j``, int ``(n_i,)``), whose functional map ``C_ji = Phi_i^+ Pi_ij Phi_j``
(``(k, k)``) carries functions of ``S_j`` to ``S_i``.  Functional maps are keyed by their own
direction: ``fmaps[(j, i)]`` is ``C_ji``, the encoding of the point-wise edge ``(i, j)``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from czo.geometry.shape import Shape
from czo.maps.convert import compose_p2p, fmap_from_p2p, p2p_from_fmap
from czo.maps.network import MapNetwork, shape_index
from czo.parallel import run_tasks
from czo.sync.encode import sample_pinv

__all__ = ["EdgeMapsResult", "encode_edges", "edge_maps_from_fmaps"]


@dataclass(eq=False)
class EdgeMapsResult:
    """Refined point-wise maps on the edges of a network.

    Attributes
    ----------
    names : shape names, in network order.
    maps : ``{(i, j): p2p_ij}``, each int64 ``(n_i,)`` mapping ``S_i -> S_j`` (dense).
    seconds : wall time per stage, ``{stage: seconds}``; the stages of a hybrid add up.
    params : the parameters used.
    n_vertices : ``(n,)`` vertex counts of the shapes (used for ``p2p(i, i)``).
    """

    names: list[str]
    maps: dict[tuple[int, int], np.ndarray]
    seconds: dict[str, float] = field(default_factory=dict)
    params: dict = field(default_factory=dict)
    n_vertices: tuple[int, ...] = ()

    def index(self, shape: int | str) -> int:
        """Position of a shape given by index or name."""
        return shape_index(self.names, shape)

    @property
    def edges(self) -> list[tuple[int, int]]:
        """Directed edges ``(i, j)`` that carry a map, sorted."""
        return sorted(self.maps)

    def path(self, i: int | str, j: int | str) -> list[int]:
        """Fewest-edge directed path ``[i, ..., j]`` (breadth-first, smaller indices first).

        Raises
        ------
        KeyError
            When no chain of directed edges leads from ``S_i`` to ``S_j``.
        """
        a, b = self.index(i), self.index(j)
        out: dict[int, list[int]] = {}
        for s, t in self.edges:
            out.setdefault(s, []).append(t)
        parent = {a: a}
        queue = deque([a])
        while queue and b not in parent:
            s = queue.popleft()
            for t in out.get(s, ()):
                if t not in parent:
                    parent[t] = s
                    queue.append(t)
        if b not in parent:
            raise KeyError(f"no directed path of edges from {self.names[a]} to {self.names[b]}")
        nodes = [b]
        while nodes[-1] != a:
            nodes.append(parent[nodes[-1]])
        return nodes[::-1]

    def p2p(self, i: int | str, j: int | str) -> np.ndarray:
        """Dense map ``T_ij : S_i -> S_j``, int64 ``(n_i,)``.

        On an edge this is the refined map itself.  For any other pair it is the composition
        ``T_{v_{L-1} j} o ... o T_{i v_1}`` of the refined maps along :meth:`path` (fewest
        edges, ties to smaller shape indices); ``p2p(i, i)`` is the identity.

        Raises
        ------
        KeyError
            When no directed path of edges leads from ``S_i`` to ``S_j``.
        """
        nodes = self.path(i, j)
        if len(nodes) == 1:
            return np.arange(self.n_vertices[nodes[0]], dtype=np.int64)
        p2p = self.maps[(nodes[0], nodes[1])]
        for s, t in zip(nodes[1:-1], nodes[2:], strict=True):
            p2p = compose_p2p(p2p, self.maps[(s, t)])
        return p2p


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
        self.fmaps = fmaps

    def __call__(self, edge: tuple[int, int]) -> np.ndarray:
        i, j = edge
        # p2p_from_fmap(C_ab, Phi_a, Phi_b) returns T_ba; here a = j, b = i.
        return p2p_from_fmap(self.fmaps[(j, i)], self.evecs[j], self.evecs[i], n_jobs=1)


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
