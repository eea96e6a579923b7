"""The result interface every refined collection offers, and the per-edge result.

:class:`MapResult` is what code that reads a result needs: the shapes (``names``,
``n_vertices``), the map between any two of them (``p2p``) and the arrays of the result file
(``to_arrays`` / ``from_arrays``, :mod:`czo.io.results`).  Nothing that evaluates, exports,
draws or stores a result asks which class it is.  It is implemented by
:class:`czo.sync.result.CZOResult` (embeddings: a map for every pair by Eq. 5), by
:class:`EdgeMapsResult` (dense maps on the edges of a network, composed along edges for the
other pairs; the baselines' results derive from it) and by :class:`InputMaps` (the input maps
of a network, on its edges only).

Directions follow ``docs/conventions.md``: ``p2p(i, j)`` is ``T_ij : S_i -> S_j``, int
``(n_i,)``, entry ``p`` the vertex of ``S_j`` that vertex ``p`` of ``S_i`` goes to.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import ClassVar, Protocol

import numpy as np

from czo.errors import ResultError
from czo.maps.convert import compose_p2p
from czo.maps.network import MapNetwork, shape_index

__all__ = ["MapResult", "EdgeMapsResult", "InputMaps"]


class MapResult(Protocol):
    """A refined collection: its shapes, the map between any two, its result-file arrays.

    Attributes
    ----------
    kind : the result file's ``kind`` (``docs/results.md``), one per implementing class.
    names : shape names; shape ``i`` is ``names[i]``.
    params : the parameters of the method that computed it.
    """

    kind: ClassVar[str]
    names: list[str]
    params: dict

    @property
    def n_vertices(self) -> tuple[int, ...]:
        """Vertex count ``n_i`` of each shape."""
        ...

    @property
    def seconds(self) -> dict[str, float]:
        """Wall time per stage of the refinement."""
        ...

    def index(self, shape: int | str) -> int:
        """Position of a shape given by index or name."""
        ...

    def p2p(
        self,
        i: int | str,
        j: int | str,
        *,
        vertices: np.ndarray | None = None,
        n_jobs: int | None = None,
    ) -> np.ndarray:
        """Map ``T_ij : S_i -> S_j``.

        Parameters
        ----------
        i, j : shapes, by index or name.
        vertices : int ``(p,)`` vertices of ``S_i``; ``None``: all of them.
        n_jobs : threads of the nearest-neighbour search, where the map needs one.

        Returns
        -------
        int64 ``(n_i,)``, or ``(p,)`` with ``vertices``: the image of each vertex on ``S_j``.

        Raises
        ------
        KeyError
            When the result holds no map from ``S_i`` to ``S_j``.
        """
        ...

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The arrays of this result's kind in the result file (``docs/results.md``)."""
        ...

    @classmethod
    def from_arrays(
        cls,
        arrays: Mapping[str, np.ndarray],
        *,
        names: list[str],
        n_vertices: np.ndarray,
        params: dict,
        format_version: int,
    ) -> MapResult:
        """Rebuild a result from :meth:`to_arrays`'s arrays (read from a file).

        ``arrays[key]`` raises :class:`~czo.errors.ResultError` for a missing key; a
        result that does not fit ``names`` and ``n_vertices`` raises it too.
        """
        ...


@dataclass(eq=False)
class EdgeMapsResult:
    """Refined point-wise maps on the edges of a network.

    Attributes
    ----------
    names : shape names, in network order.
    maps : ``{(i, j): p2p_ij}``, each int64 ``(n_i,)`` mapping ``S_i -> S_j`` (dense).
    seconds : wall time per stage, ``{stage: seconds}``; the stages of a hybrid add up.
    params : the parameters used.
    n_vertices : ``(n,)`` vertex counts of the shapes.
    """

    kind: ClassVar[str] = "edge_maps"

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

    def p2p(
        self,
        i: int | str,
        j: int | str,
        *,
        vertices: np.ndarray | None = None,
        n_jobs: int | None = None,
    ) -> np.ndarray:
        """Map ``T_ij : S_i -> S_j``, int64 ``(n_i,)`` (``(p,)`` for ``vertices`` ``(p,)``).

        On an edge this is the refined map itself.  For any other pair it is the composition
        ``T_{v_{L-1} j} o ... o T_{i v_1}`` of the refined maps along :meth:`path` (fewest
        edges, ties to smaller shape indices); ``p2p(i, i)`` is the identity.  ``n_jobs`` is
        not used: the maps are stored.

        Raises
        ------
        KeyError
            When no directed path of edges leads from ``S_i`` to ``S_j``.
        """
        return self._along(self.path(i, j), vertices)

    def _along(self, nodes: Sequence[int], vertices: np.ndarray | None) -> np.ndarray:
        """Images of ``vertices`` of ``S_nodes[0]`` along the stored maps of ``nodes``."""
        if len(nodes) == 1:
            ids = np.arange(self.n_vertices[nodes[0]], dtype=np.int64)
            return ids if vertices is None else ids[vertices]
        p2p = self.maps[(nodes[0], nodes[1])]
        if vertices is not None:
            p2p = p2p[vertices]
        for s, t in zip(nodes[1:-1], nodes[2:], strict=True):
            p2p = compose_p2p(p2p, self.maps[(s, t)])
        return p2p

    def to_arrays(self) -> dict[str, np.ndarray]:
        """``map_edges``, ``map_offsets``, ``maps``, ``seconds_stages``, ``seconds``."""
        map_edges = sorted(self.maps)
        lengths = [self.maps[e].shape[0] for e in map_edges]
        for (i, j), n in zip(map_edges, lengths, strict=True):
            if n != self.n_vertices[i]:
                raise ValueError(
                    f"map {self.names[i]} -> {self.names[j]} has {n} entries for "
                    f"{self.n_vertices[i]} vertices"
                )
        stages = list(self.seconds)
        return {
            "map_edges": np.array(map_edges, dtype=np.int64).reshape(-1, 2),
            "map_offsets": np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            "maps": np.concatenate([self.maps[e] for e in map_edges]).astype(np.int64),
            "seconds_stages": np.array(stages, dtype=str).reshape(len(stages)),
            "seconds": np.array([self.seconds[s] for s in stages], dtype=np.float64),
        }

    @classmethod
    def from_arrays(
        cls,
        arrays: Mapping[str, np.ndarray],
        *,
        names: list[str],
        n_vertices: np.ndarray,
        params: dict,
        format_version: int,
    ) -> EdgeMapsResult:
        """The result of :meth:`to_arrays`'s arrays; every format version reads alike."""
        edges = arrays["map_edges"]
        offsets = arrays["map_offsets"]
        flat = arrays["maps"]
        if offsets.shape[0] != edges.shape[0] + 1 or offsets[-1] != flat.shape[0]:
            raise ResultError("corrupt result file: map offsets do not match maps")
        n = n_vertices
        maps = {}
        for t, (i, j) in enumerate(edges):
            m = flat[offsets[t] : offsets[t + 1]]
            if m.shape[0] != n[i] or (m.size and (m.min() < 0 or m.max() >= n[j])):
                raise ResultError(f"corrupt result file: map {i} -> {j} does not fit")
            maps[(int(i), int(j))] = m
        stages = [str(s) for s in arrays["seconds_stages"]]
        secs = arrays["seconds"]
        return cls(
            names=list(names),
            maps=maps,
            seconds={s: float(t) for s, t in zip(stages, secs, strict=True)},
            params=params,
            n_vertices=tuple(int(v) for v in n),
        )


@dataclass(eq=False)
class InputMaps(EdgeMapsResult):
    """The input maps of a network behind the result interface.

    A map exists on the network's edges only (``p2p`` raises :class:`KeyError` elsewhere):
    what is measured on the input is what was given, never a composition of it.  Stored as
    the result kind ``input_maps``, with the keys of ``edge_maps``.
    """

    kind: ClassVar[str] = "input_maps"

    @classmethod
    def from_network(cls, network: MapNetwork) -> InputMaps:
        """The maps of ``network`` (shared, not copied)."""
        return cls(
            names=list(network.names),
            maps=dict(network.maps),
            n_vertices=tuple(int(n) for n in network.n_vertices),
        )

    def p2p(
        self,
        i: int | str,
        j: int | str,
        *,
        vertices: np.ndarray | None = None,
        n_jobs: int | None = None,
    ) -> np.ndarray:
        """The input map ``T_ij`` (``(n_i,)``, or ``(p,)`` for ``vertices``).

        Raises
        ------
        KeyError
            When ``(i, j)`` is not an edge of the network.
        """
        a, b = self.index(i), self.index(j)
        if (a, b) not in self.maps:
            raise KeyError(f"no input map {self.names[a]} -> {self.names[b]}")
        return self._along([a, b], vertices)
