"""The map network: directed point-wise maps between the shapes of a collection.

A :class:`MapNetwork` holds maps ``p2p_ij : S_i -> S_j`` (int ``(n_i,)``) on edges ``(i, j)``
between shapes ``0..n-1``.  Validation (:meth:`MapNetwork.validate`, run on construction)
raises :class:`NetworkError` naming the edge for: unknown shapes, self-loops, wrong map
lengths, out-of-range indices, and a graph that is not connected (treating edges as
undirected).  An edge present in one direction only is allowed.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from czo.errors import MapError, NetworkError
from czo.geometry.mesh import Mesh
from czo.geometry.shape import Shape
from czo.maps.convert import check_p2p
from czo.maps.topology import component_labels


def shape_index(names: Sequence[str], shape: int | str) -> int:
    """Position of a shape given by index or name (IndexError / KeyError otherwise)."""
    if isinstance(shape, (int, np.integer)):
        if not 0 <= int(shape) < len(names):
            raise IndexError(f"shape index {shape} out of range (n = {len(names)})")
        return int(shape)
    try:
        return list(names).index(shape)
    except ValueError:
        raise KeyError(f"unknown shape {shape!r}") from None


@dataclass(eq=False)
class MapNetwork:
    """Directed point-wise maps between shapes ``0..n-1``.

    Attributes
    ----------
    names : list of shape names (for messages and lookup)
    n_vertices : (n,) vertex counts
    maps : {(i, j): p2p_ij} with ``p2p_ij`` int ``(n_i,)`` mapping ``S_i -> S_j``
    """

    names: list[str]
    n_vertices: np.ndarray
    maps: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    require_connected: bool = True

    def __post_init__(self) -> None:
        self.names = list(self.names)
        self.n_vertices = np.asarray(self.n_vertices, dtype=np.int64)
        if len(self.names) != len(self.n_vertices):
            raise NetworkError("names and n_vertices differ in length")
        self.maps = {(int(i), int(j)): m for (i, j), m in self.maps.items()}
        self.validate()

    @classmethod
    def from_shapes(
        cls,
        shapes: Sequence[Shape | Mesh],
        maps: Mapping[tuple[int | str, int | str], np.ndarray],
        *,
        require_connected: bool = True,
    ) -> MapNetwork:
        """Build from shapes (or meshes) and maps keyed by index or shape name."""
        names = [s.name for s in shapes]
        index = {nm: t for t, nm in enumerate(names)}
        if len(index) != len(names):
            raise NetworkError("shape names must be unique")
        out = {}
        for (a, b), m in maps.items():
            out[(_resolve(a, index, names), _resolve(b, index, names))] = m
        return cls(names, [s.n_vertices for s in shapes], out, require_connected)

    @property
    def n_shapes(self) -> int:
        return len(self.names)

    @property
    def edges(self) -> list[tuple[int, int]]:
        """Directed edges ``(i, j)``, sorted."""
        return sorted(self.maps)

    def edge_name(self, i: int, j: int) -> str:
        return f"edge {self.names[i]} -> {self.names[j]}"

    def validate(self) -> None:
        n = self.n_shapes
        if n < 2:
            raise NetworkError(f"a network needs at least 2 shapes, got {n}")
        if not self.maps:
            raise NetworkError("the network has no maps")
        for (i, j), m in self.maps.items():
            if not (0 <= i < n and 0 <= j < n):
                raise NetworkError(f"edge ({i}, {j}) names an unknown shape (n = {n})")
            if i == j:
                raise NetworkError(f"self-loop on shape {self.names[i]}")
            try:
                self.maps[(i, j)] = check_p2p(
                    m, int(self.n_vertices[i]), int(self.n_vertices[j]), self.edge_name(i, j)
                )
            except MapError as exc:
                raise NetworkError(str(exc)) from None
        if self.require_connected:
            labels = component_labels(n, self.maps)
            if len(set(labels.tolist())) > 1:
                lone = [self.names[t] for t in range(n) if labels[t] != labels[0]]
                raise NetworkError(
                    f"the network is not connected: {len(set(labels.tolist()))} components; "
                    f"not reachable from {self.names[0]}: {', '.join(lone[:5])}"
                    + (" ..." if len(lone) > 5 else "")
                )


def _resolve(key: int | str, index: Mapping[str, int], names: Sequence[str]) -> int:
    if isinstance(key, (int, np.integer)):
        return int(key)
    if key not in index:
        raise NetworkError(f"unknown shape {key!r} (known: {', '.join(names[:5])} ...)")
    return index[key]
