"""Shapes and the map network.

A :class:`Shape` bundles what the refinement needs of one mesh: its eigenbasis and its
farthest-point samples.  A :class:`MapNetwork` holds directed point-wise maps
``p2p_ij : S_i -> S_j`` (int ``(n_i,)``) on edges ``(i, j)`` between shapes ``0..n-1``.

Validation (:meth:`MapNetwork.validate`, run on construction) raises :class:`NetworkError`
naming the edge for: unknown shapes, self-loops, wrong map lengths, out-of-range indices,
and a graph that is not connected (treating edges as undirected).  An edge present in one
direction only is allowed.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from .maps import MapError, check_p2p
from .mesh import Mesh
from .sampling import farthest_point_sampling
from .spectral import Basis, compute_basis

__all__ = [
    "NetworkError",
    "Shape",
    "MapNetwork",
    "prepare_shapes",
    "connected_components",
    "shape_index",
    "run_tasks",
    "iter_tasks",
    "n_cores",
]


class NetworkError(ValueError):
    """A map network that cannot be refined; the message names the edge or shape."""


@dataclass(frozen=True, eq=False)
class Shape:
    """One shape of a collection, ready for refinement.

    Attributes
    ----------
    mesh : Mesh (area-normalised)
    basis : Basis with at least ``k_final`` eigenpairs
    samples : (n_samples,) int64 farthest-point sample indices
    """

    mesh: Mesh
    basis: Basis
    samples: np.ndarray

    @property
    def name(self) -> str:
        return self.mesh.name

    @property
    def n_vertices(self) -> int:
        return self.mesh.n_vertices


def iter_tasks(fn: Callable, items: Sequence, executor: Executor | None = None) -> Iterator:
    """Yield ``fn(item)`` in order, computed in ``executor`` (default: a thread pool).

    BLAS is limited to one thread per task while the tasks run, so the pools never stack.
    Any :class:`concurrent.futures.Executor` works, e.g. ``dask.distributed.Client(...)
    .get_executor()`` for a cluster.
    """
    items = list(items)
    if executor is None and len(items) <= 1:
        yield from (fn(x) for x in items)
        return
    with threadpool_limits(1):
        if executor is None:
            with ThreadPoolExecutor(n_cores()) as pool:
                yield from pool.map(fn, items)
        else:
            yield from executor.map(fn, items)


def run_tasks(fn: Callable, items: Sequence, executor: Executor | None = None) -> list:
    """``list(iter_tasks(...))``."""
    return list(iter_tasks(fn, items, executor))


def n_cores() -> int:
    """Cores this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def prepare_shapes(
    meshes: Sequence[Mesh],
    k: int,
    *,
    n_samples: int | None = 1000,
    seed: int = 0,
    laplacian: str = "cotan",
    cache: bool | str = True,
    executor: Executor | None = None,
    progress: Callable[[Iterable], Iterable] | None = None,
) -> list[Shape]:
    """Eigenbases (cached) and farthest-point samples for every mesh, one task per shape.

    Meshes are used as given: normalise them to unit area first (``czo.mesh.normalize_area``)
    so eigenvalues are comparable across shapes.
    """

    def one(mesh: Mesh) -> Shape:
        basis = compute_basis(mesh, k, laplacian=laplacian, cache=cache)
        if n_samples is None or n_samples >= mesh.n_vertices:
            samples = np.arange(mesh.n_vertices)
        else:
            samples = farthest_point_sampling(mesh.vertices, n_samples, seed=seed)
        return Shape(mesh, basis, samples)

    results = iter_tasks(one, meshes, executor)
    return list(progress(results) if progress is not None else results)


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


def connected_components(n: int, edges: Iterable[tuple[int, int]]) -> np.ndarray:
    """Component label ``(n,)`` of every shape, edges taken as undirected."""
    parent = np.arange(n)

    def find(a: int) -> int:
        while parent[a] != a:
            parent[a] = parent[parent[a]]
            a = parent[a]
        return a

    for i, j in edges:
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[max(ri, rj)] = min(ri, rj)
    return np.array([find(a) for a in range(n)])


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
            labels = connected_components(n, self.maps)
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
