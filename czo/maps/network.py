"""The map network: directed point-wise maps between the shapes of a collection.

A :class:`MapNetwork` holds maps ``p2p_ij : S_i -> S_j`` (int ``(n_i,)``) on edges ``(i, j)``
between shapes ``0..n-1``.  Validation (:meth:`MapNetwork.validate`, run on construction)
raises :class:`NetworkError` naming the edge for: unknown shapes, self-loops, wrong map
lengths, out-of-range indices, and a graph that is not connected (treating edges as
undirected).  An edge present in one direction only is allowed.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from czo.errors import MapError, MeshError, NetworkError
from czo.geometry.mesh import Mesh, mesh_hash, unit_area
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
    require_connected : refuse a network whose edges do not connect every shape
    mesh_hashes : per shape :func:`czo.geometry.mesh.mesh_hash` of its area-normalised
        mesh, recorded by :meth:`from_shapes` so that :func:`check_fit_inputs` can tell
        that a method is given the shapes the maps were made for; ``None`` if unknown
    trusted : edges ``(i, j)`` of ``maps`` whose initial maps are known to be right
        (landmark maps among automatic ones, ``czo sync --landmarks DIR --auto``).  CZO's
        consistency voting gives them weight 1 at every iteration and blames the
        inconsistency of their cycles on the other edges
        (:func:`czo.sync.voting.voting_weights`); their maps are re-encoded and refined like
        the others, and other methods ignore the trust.  Under CZO-iso trust both directions
        of a pair: the symmetrization may keep either direction's map.
    """

    names: list[str]
    n_vertices: np.ndarray
    maps: dict[tuple[int, int], np.ndarray] = field(default_factory=dict)
    require_connected: bool = True
    mesh_hashes: list[str] | None = None
    trusted: frozenset[tuple[int, int]] = field(default_factory=frozenset)

    def __post_init__(self) -> None:
        self.names = list(self.names)
        self.n_vertices = np.asarray(self.n_vertices, dtype=np.int64)
        if len(self.names) != len(self.n_vertices):
            raise NetworkError("names and n_vertices differ in length")
        self.maps = {(int(i), int(j)): m for (i, j), m in self.maps.items()}
        self.trusted = frozenset((int(i), int(j)) for i, j in self.trusted)
        self.validate()

    @classmethod
    def from_shapes(
        cls,
        shapes: Sequence[Shape | Mesh],
        maps: Mapping[tuple[int | str, int | str], np.ndarray],
        *,
        require_connected: bool = True,
        trusted: Iterable[tuple[int | str, int | str]] = (),
    ) -> MapNetwork:
        """Build from shapes (or meshes) and maps keyed by index or shape name; ``trusted``
        edges (by index or name) as :attr:`trusted`.

        Any item with ``name`` and ``n_vertices`` will do; when every item is a
        :class:`~czo.geometry.shape.Shape` or :class:`~czo.geometry.mesh.Mesh`, the hash of
        each area-normalised mesh is recorded (:attr:`mesh_hashes`).
        """
        for t, s in enumerate(shapes):
            if not (hasattr(s, "name") and hasattr(s, "n_vertices")):
                raise TypeError(
                    f"shapes[{t}] is a {type(s).__name__}: MapNetwork.from_shapes takes czo.Shape "
                    "(czo.prepare_shapes) or czo.Mesh objects"
                )
        names = [s.name for s in shapes]
        index = {nm: t for t, nm in enumerate(names)}
        if len(index) != len(names):
            dup = next(nm for nm in names if names.count(nm) > 1)
            raise NetworkError(
                f"shape names must be unique: {dup!r} is the name of {names.count(dup)} shapes"
            )
        if not isinstance(maps, Mapping):
            raise TypeError(f"maps must be a dict {{(i, j): p2p_ij}}, got a {type(maps).__name__}")
        out = {}
        for (a, b), m in maps.items():
            out[(_resolve(a, index, names), _resolve(b, index, names))] = m
        meshes = [s.mesh if isinstance(s, Shape) else s for s in shapes]
        hashes = (
            [mesh_hash(u.vertices, u.faces) for u in map(unit_area, meshes)]
            if all(isinstance(m, Mesh) for m in meshes)
            else None
        )
        trust = [(_resolve(a, index, names), _resolve(b, index, names)) for a, b in trusted]
        return cls(
            names, [s.n_vertices for s in shapes], out, require_connected, hashes, frozenset(trust)
        )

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
        for i, j in sorted(self.trusted):
            if (i, j) not in self.maps:
                raise NetworkError(f"trusted edge ({i}, {j}) has no map in the network")
        if self.require_connected:
            self.check_connected()

    def check_connected(self, who: str = "") -> None:
        """Raise :class:`NetworkError` unless the edges (as undirected) connect every shape.

        ``who`` (a method name) starts the message when given.
        """
        n = self.n_shapes
        labels = component_labels(n, self.maps)
        if len(set(labels.tolist())) > 1:
            lone = [self.names[t] for t in range(n) if labels[t] != labels[0]]
            raise NetworkError(
                f"{who + ': ' if who else ''}the network is not connected: "
                f"{len(set(labels.tolist()))} components; not reachable from "
                f"{self.names[0]}: {', '.join(lone[:5])}"
                + (" ..." if len(lone) > 5 else "")
                + (
                    "; a synchronisation needs one connected network (refine each part "
                    "separately, or leave out the shapes without maps)"
                    if who
                    else ""
                )
            )


def check_fit_inputs(
    shapes: Sequence[Shape],
    network: MapNetwork,
    k: int,
    who: str,
    k_name: str = "k_final",
    *,
    connected: bool = False,
) -> None:
    """The one check of what every refinement method's ``fit(shapes, network)`` is given.

    Parameters
    ----------
    shapes : the shapes, in the network's order (:func:`czo.geometry.shape.prepare_shapes`).
    network : the initial maps (:class:`MapNetwork`).
    k : the largest spectral dimension the method uses.
    who, k_name : the method and its parameter ``k`` is, for messages.
    connected : the method synchronises the whole network (CZO, FN), so the network must be
        connected even when it was built with ``require_connected=False``: an isolated shape
        would get an arbitrary latent basis and spoil the others'.

    Raises
    ------
    TypeError
        ``shapes`` that are not :class:`~czo.geometry.shape.Shape` objects (e.g. meshes) or
        a ``network`` that is not a :class:`MapNetwork`; the message says what to pass.
    NetworkError
        Shapes that are not the network's, in its order: another count, name, vertex count
        or mesh (hash, when the network recorded them); with ``connected``, a network that
        is not connected.
    MeshError
        A shape that cannot be refined to ``k``: a basis with fewer than ``k`` eigenpairs
        or non-finite values, fewer than ``k`` samples, a mesh that is not area-normalised.
    """
    if not isinstance(network, MapNetwork):
        raise TypeError(
            f"{who}.fit(shapes, network): network is a {type(network).__name__}; pass a "
            "czo.MapNetwork (czo.MapNetwork.from_shapes(shapes, maps))"
        )
    if isinstance(shapes, (Shape, Mesh)) or not isinstance(shapes, Sequence):
        raise TypeError(
            f"{who}.fit(shapes, network): shapes is a {type(shapes).__name__}; pass a list "
            "of czo.Shape (czo.prepare_shapes(meshes, k))"
        )
    for t, s in enumerate(shapes):
        if not isinstance(s, Shape):
            hint = "prepare them with czo.prepare_shapes(meshes, k)"
            raise TypeError(
                f"{who}.fit(shapes, network): shapes[{t}] is a {type(s).__name__}, not a "
                f"czo.Shape; {hint}"
            )
    if network.n_shapes != len(shapes):
        raise NetworkError(f"{who}: network has {network.n_shapes} shapes, {len(shapes)} given")
    names = [s.name for s in shapes]
    if names != network.names:
        t = next(t for t, (a, b) in enumerate(zip(names, network.names, strict=True)) if a != b)
        where = (
            f"it is the network's shape {network.names.index(names[t])}"
            if names[t] in network.names
            else "the network has no shape of that name"
        )
        raise NetworkError(
            f"{who}: shapes[{t}] is {names[t]!r} but the network's shape {t} is "
            f"{network.names[t]!r} ({where}); pass the shapes in the order of network.names"
        )
    for t, s in enumerate(shapes):
        if s.n_vertices != network.n_vertices[t]:
            raise NetworkError(
                f"{who}: shape {s.name!r} has {s.n_vertices} vertices, network expects "
                f"{network.n_vertices[t]}"
            )
        unit = unit_area(s.mesh)
        if network.mesh_hashes is not None and (
            mesh_hash(unit.vertices, unit.faces) != network.mesh_hashes[t]
        ):
            raise NetworkError(
                f"{who}: shape {s.name!r} is not the mesh the network was built from "
                "(its hash differs)"
            )
        _check_shape(s, k, who, k_name)
    if connected:
        network.check_connected(who)


def _check_shape(s: Shape, k: int, who: str, k_name: str) -> None:
    if s.basis.k < k:
        raise MeshError(
            f"{who}: shape {s.name!r}: basis has {s.basis.k} eigenpairs, fewer than {k_name} = {k}"
        )
    if s.samples.size < min(k, s.n_vertices):
        raise MeshError(
            f"{who}: shape {s.name!r} has {s.samples.size} samples, fewer than the "
            f"{k_name} = {k} eigenfunctions they must determine; prepare it with "
            f"n_samples >= {k} (1000 by default)"
        )
    area = s.mesh.area
    if abs(area - 1.0) > 1e-6:
        raise MeshError(
            f"{who}: shape {s.name!r} has area {area:.6g}, not 1: its basis must be computed "
            "on the area-normalised mesh (czo.prepare_shapes normalises)"
        )
    if not (np.isfinite(s.basis.evecs[:, :k]).all() and np.isfinite(s.basis.evals[:k]).all()):
        raise MeshError(f"{who}: shape {s.name!r}: its basis holds non-finite values")


def _resolve(key: int | str, index: Mapping[str, int], names: Sequence[str]) -> int:
    if isinstance(key, (int, np.integer)):
        return int(key)
    if key not in index:
        raise NetworkError(f"unknown shape {key!r} (known: {', '.join(names[:5])} ...)")
    return index[key]
