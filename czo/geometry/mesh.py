"""Triangle meshes as arrays: validation, cleaning, areas, hashing and area normalisation.

A :class:`Mesh` holds ``vertices`` of shape ``(n_vertices, 3)`` (float64) and ``faces`` of
shape ``(n_faces, 3)`` (int64, 0-based).  :func:`validate_arrays` raises :class:`MeshError`
naming the mesh on non-finite coordinates, out-of-range face indices, empty meshes or
non-triangle faces.

Cleaning policy (applied by :func:`czo.io.meshes.load_mesh` and :func:`clean_mesh`):

* degenerate faces (zero area, or repeated vertex indices) are **removed**, with a
  ``UserWarning`` giving their count;
* unreferenced vertices are **reported** as an error by default, because removing them
  would renumber the vertices and silently break any map file that indexes the original
  mesh.  Pass ``drop_unreferenced=True`` to remove them; the kept original indices are then
  stored in :attr:`Mesh.original_index`;
* several connected components are kept (:func:`vertex_components`); the eigenbasis is
  computed on the largest one (:func:`czo.geometry.spectral.compute_basis`);
* faces whose winding disagrees with their neighbours' (two faces that run through their
  shared edge in the same direction) are **re-oriented**, with a ``UserWarning`` giving
  their count (:func:`orient_faces`): the vertex numbering is unchanged, and the normals
  that the orientation-aware steps use (descriptor maps, the map quality estimate) are
  consistent again.
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.sparse import coo_matrix, csr_matrix
from scipy.sparse.csgraph import breadth_first_order, connected_components

from czo.errors import MeshError


@dataclass(frozen=True, eq=False)
class Mesh:
    """A triangle mesh.

    Attributes
    ----------
    vertices : ndarray, shape (n_vertices, 3), float64
    faces : ndarray, shape (n_faces, 3), int64
        0-based vertex indices.
    name : str
        Shape name (file stem when loaded from a file).
    scale : float
        Factor that was applied to the original coordinates (``vertices = scale * original``);
        1.0 unless :func:`normalize_area` was used.
    original_index : ndarray, shape (n_vertices,), int64, optional
        Index of each vertex in the file it was loaded from, when unreferenced vertices
        were dropped; ``None`` when the numbering is the file's.
    """

    vertices: np.ndarray
    faces: np.ndarray
    name: str = ""
    scale: float = 1.0
    original_index: np.ndarray | None = field(default=None, repr=False)

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @property
    def area(self) -> float:
        """Total surface area."""
        return float(face_areas(self.vertices, self.faces).sum())

    def __repr__(self) -> str:
        return f"Mesh(name={self.name!r}, n_vertices={self.n_vertices}, n_faces={self.n_faces})"


def face_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Triangle areas, shape ``(n_faces,)``."""
    v0, v1, v2 = (vertices[faces[:, c]] for c in range(3))
    return 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1)


def vertex_areas(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Lumped barycentric vertex areas (a third of each incident face), shape ``(n_vertices,)``."""
    a = face_areas(vertices, faces) / 3.0
    return np.bincount(faces.ravel(), weights=np.repeat(a, 3), minlength=len(vertices))


def mesh_hash(vertices: np.ndarray, faces: np.ndarray) -> str:
    """SHA-256 of the vertex and face arrays (dtype-normalised), as hex."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(vertices, dtype=np.float64).tobytes())
    h.update(np.ascontiguousarray(faces, dtype=np.int64).tobytes())
    return h.hexdigest()


def validate_arrays(vertices, faces, where: str = "mesh") -> tuple[np.ndarray, np.ndarray]:
    """Check and convert mesh arrays; raise :class:`MeshError` naming ``where``.

    Returns ``vertices`` as float64 ``(n, 3)`` and ``faces`` as int64 ``(m, 3)``.
    """
    try:
        vertices = np.asarray(vertices)
        faces = np.asarray(faces)
    except ValueError:
        raise MeshError(f"{where}: vertices and faces must be rectangular arrays") from None
    if vertices.ndim != 2 or vertices.shape[1] != 3:
        raise MeshError(f"{where}: vertices must have shape (n, 3), got {vertices.shape}")
    if vertices.shape[0] == 0:
        raise MeshError(f"{where}: mesh has no vertices")
    if faces.size == 0:
        raise MeshError(
            f"{where}: {vertices.shape[0]} vertices and no faces: a point cloud, not a "
            "triangle mesh"
        )
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise MeshError(f"{where}: faces must be triangles with shape (m, 3), got {faces.shape}")
    if np.iscomplexobj(vertices):
        raise MeshError(f"{where}: vertex coordinates must be real numbers, got {vertices.dtype}")
    try:
        vertices = vertices.astype(np.float64, copy=False)
    except (ValueError, TypeError):
        raise MeshError(f"{where}: vertex coordinates are not numbers ({vertices.dtype})") from None
    if not np.isfinite(vertices).all():
        bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
        raise MeshError(
            f"{where}: {bad.size} vertices have non-finite coordinates (first: vertex {bad[0]})"
        )
    if faces.dtype == bool or not np.issubdtype(faces.dtype, np.number):
        raise MeshError(f"{where}: face indices must be integers, got {faces.dtype}")
    if not np.issubdtype(faces.dtype, np.integer):
        if np.iscomplexobj(faces) or not np.all(np.mod(faces, 1) == 0):
            raise MeshError(f"{where}: face indices are not integers")
    faces = faces.astype(np.int64, copy=False)
    lo, hi = int(faces.min()), int(faces.max())
    if lo < 0 or hi >= vertices.shape[0]:
        raise MeshError(
            f"{where}: face indices out of range [0, {vertices.shape[0] - 1}] (min {lo}, max {hi})"
        )
    return np.ascontiguousarray(vertices), np.ascontiguousarray(faces)


def clean_mesh(mesh: Mesh, drop_unreferenced: bool = False, where: str | None = None) -> Mesh:
    """Apply the cleaning policy of this module (see the module docstring)."""
    where = where or (mesh.name or "mesh")
    v, f = mesh.vertices, mesh.faces
    repeated = (f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])
    areas = face_areas(v, f)
    # Relative threshold: "zero" area at the precision of the coordinates.
    tiny = areas <= 1e-14 * max(float(np.median(areas)), np.finfo(float).tiny)
    bad = repeated | tiny
    if bad.any():
        warnings.warn(
            f"{where}: removed {int(bad.sum())} degenerate (zero-area) faces",
            UserWarning,
            stacklevel=2,
        )
        f = f[~bad]
        if f.shape[0] == 0:
            raise MeshError(f"{where}: every face is degenerate")
    f, n_flipped = orient_faces(f, v.shape[0])
    if n_flipped:
        warnings.warn(
            f"{where}: re-oriented {n_flipped} faces whose winding disagreed with their "
            "neighbours'",
            UserWarning,
            stacklevel=2,
        )
    used = np.zeros(v.shape[0], dtype=bool)
    used[f.ravel()] = True
    original_index = mesh.original_index
    if not used.all():
        n_unused = int((~used).sum())
        if not drop_unreferenced:
            in_file = np.zeros(v.shape[0], dtype=bool)
            in_file[mesh.faces.ravel()] = True
            n_degenerate = int((~used & in_file).sum())
            what = (
                f"{n_unused - n_degenerate} vertices are not referenced by any face"
                if n_degenerate < n_unused
                else ""
            )
            if n_degenerate:
                what += (" and " if what else "") + (
                    f"{n_degenerate} vertices belong only to the degenerate faces removed"
                )
            raise MeshError(
                f"{where}: {what} (first: vertex {int(np.flatnonzero(~used)[0])}); pass "
                "drop_unreferenced=True to remove them (vertex numbering then changes, see "
                "Mesh.original_index)"
            )
        keep = np.flatnonzero(used)
        remap = np.full(v.shape[0], -1, dtype=np.int64)
        remap[keep] = np.arange(keep.size)
        original_index = keep if original_index is None else original_index[keep]
        v, f = v[keep], remap[f]
    return replace(mesh, vertices=v, faces=f, original_index=original_index)


def orient_faces(faces: np.ndarray, n_vertices: int) -> tuple[np.ndarray, int]:
    """Faces re-wound so that neighbouring faces agree, and how many were re-wound.

    Two faces that share an edge (used by exactly these two faces) agree when they run
    through it in opposite directions.  Each group of faces connected through such edges
    keeps the winding of most of its faces; edges of three or more faces are ignored, and
    on a non-orientable surface some edges stay in disagreement.

    Parameters
    ----------
    faces : int64 ``(m, 3)``.
    n_vertices : number of vertices.

    Returns
    -------
    faces : ``faces`` itself when every shared edge agrees, else a re-wound copy.
    n_flipped : number of faces re-wound.
    """
    m = faces.shape[0]
    a = faces.ravel()
    b = np.roll(faces, -1, axis=1).ravel()
    # Fast path: on a consistently wound manifold no edge is run through twice the same way.
    directed = np.sort(a * np.int64(n_vertices) + b)
    if not (directed[1:] == directed[:-1]).any():
        return faces, 0
    key = np.minimum(a, b) * np.int64(n_vertices) + np.maximum(a, b)
    order = np.argsort(key, kind="stable")
    key = key[order]
    start = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    count = np.diff(np.r_[start, key.size])
    first = order[start[count == 2]]
    second = order[start[count == 2] + 1]
    # The two faces run through the edge the same way: one of them must be re-wound.
    differ = (a[first] < b[first]) == (a[second] < b[second])
    if not differ.any():
        return faces, 0
    f1, f2 = first // 3, second // 3
    graph = coo_matrix((np.ones(f1.size, dtype=np.int8), (f1, f2)), shape=(m + 1, m + 1)).tocsr()
    n_comp, label = connected_components(graph, directed=False)
    # A root joined to one face of every group: one traversal for all of them.
    roots = np.unique(label[:m], return_index=True)[1]
    graph = graph + coo_matrix(
        (np.ones(roots.size, dtype=np.int8), (np.full(roots.size, m), roots)), shape=graph.shape
    )
    bfs, pred = breadth_first_order(graph, m, directed=False, return_predecessors=True)
    # Whether a face's winding differs from its BFS parent's, through their shared edge.
    pair = np.minimum(f1, f2) * np.int64(m) + np.maximum(f1, f2)
    pair_order = np.argsort(pair)
    child = bfs[1:]
    parent = pred[child]
    flip_edge = np.zeros(m + 1, dtype=bool)
    tree = parent != m
    c, p = child[tree], parent[tree]
    at = pair_order[
        np.searchsorted(pair[pair_order], np.minimum(c, p) * np.int64(m) + np.maximum(c, p))
    ]
    flip_edge[c] = differ[at]
    flip = np.zeros(m + 1, dtype=bool)
    for t in child:
        flip[t] = flip[pred[t]] ^ flip_edge[t]
    flip = flip[:m]
    # Each group keeps the winding of most of its faces.
    group = label[:m]
    majority = np.bincount(group, weights=flip, minlength=n_comp) > 0.5 * np.bincount(
        group, minlength=n_comp
    )
    flip ^= majority[group]
    out = faces.copy()
    out[flip] = out[flip][:, ::-1]
    return out, int(flip.sum())


def normalize_area(mesh: Mesh, target_area: float = 1.0) -> Mesh:
    """Scale the mesh so that its total area is ``target_area``; the factor goes to ``scale``."""
    with np.errstate(over="ignore", invalid="ignore"):
        area = mesh.area
    if not np.isfinite(area):
        raise MeshError(
            f"{mesh.name or 'mesh'}: total area overflows (coordinates up to "
            f"{np.abs(mesh.vertices).max():.3g})"
        )
    if not area > 0:
        raise MeshError(f"{mesh.name or 'mesh'}: total area is zero")
    s = float(np.sqrt(target_area / area))
    return replace(mesh, vertices=mesh.vertices * s, scale=mesh.scale * s)


def edge_graph(mesh: Mesh) -> csr_matrix:
    """Symmetric ``(n_vertices, n_vertices)`` matrix of the mesh's edge lengths (its
    edge graph, for :func:`scipy.sparse.csgraph.dijkstra`)."""
    v, f = mesh.vertices, mesh.faces
    e = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
    w = np.linalg.norm(v[e[:, 0]] - v[e[:, 1]], axis=1)
    g = coo_matrix((w, (e[:, 0], e[:, 1])), shape=(len(v), len(v))).tocsr()
    return g.maximum(g.T)


def vertex_components(mesh: Mesh) -> np.ndarray:
    """Connected component of each vertex through the faces, int64 ``(n_vertices,)``.

    Components are numbered from 0 in order of their smallest vertex; a vertex used by no
    face is a component of its own.
    """
    n = mesh.n_vertices
    f = mesh.faces
    rows = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    cols = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    graph = coo_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


AREA_TOLERANCE = 1e-9
"""Relative deviation from unit area below which a mesh counts as area-normalised."""


def unit_area(mesh: Mesh) -> Mesh:
    """``mesh`` itself when its area is 1 (within :data:`AREA_TOLERANCE`), else
    :func:`normalize_area` of it (the factor goes to ``scale``)."""
    return mesh if abs(mesh.area - 1.0) <= AREA_TOLERANCE else normalize_area(mesh)


def check_mesh(mesh: Mesh, where: str) -> Mesh:
    """``mesh`` validated but not cleaned: a :class:`Mesh` built from raw arrays may hold
    anything, one from :func:`czo.io.meshes.load_mesh` or :func:`clean_mesh` passes.

    Returns ``mesh`` itself, or a copy with its arrays converted to float64 / int64.

    Raises
    ------
    MeshError
        Arrays that :func:`validate_arrays` refuses, or a face that repeats a vertex (it
        breaks the cotangent Laplacian); the message starts with ``where``.
    """
    v, f = validate_arrays(mesh.vertices, mesh.faces, where=where)
    repeated = np.flatnonzero((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2]))
    if repeated.size:
        raise MeshError(
            f"{where}: {repeated.size} faces repeat a vertex (first: face {repeated[0]}), "
            "which breaks the Laplacian; clean the mesh first (czo.geometry.mesh.clean_mesh "
            "removes degenerate faces), or pass its (vertices, faces) arrays"
        )
    return mesh if v is mesh.vertices and f is mesh.faces else replace(mesh, vertices=v, faces=f)


def as_mesh(obj, where: str) -> Mesh:
    """A :class:`Mesh` from a ``Mesh``, an object with ``vertices`` and ``faces`` arrays
    (e.g. ``trimesh.Trimesh``) or a ``(vertices, faces)`` pair, validated and cleaned.

    A ``Mesh`` is validated (:func:`validate_arrays`, faces without a repeated vertex) but
    not cleaned, so that it stays the mesh its maps and network were built on.

    Raises
    ------
    TypeError
        For anything else, saying what to pass; ``where`` names the item.
    MeshError
        Arrays that :func:`validate_arrays` refuses, or a ``Mesh`` with a face that repeats a
        vertex.
    """
    if isinstance(obj, Mesh):
        return check_mesh(obj, f"{where} ({obj.name})" if obj.name else where)
    if hasattr(obj, "vertices") and hasattr(obj, "faces"):
        meta = getattr(obj, "metadata", None)
        name = str(meta.get("file_name", "")) if isinstance(meta, dict) else ""
        v, f, name = obj.vertices, obj.faces, name.rsplit(".", 1)[0]
    elif isinstance(obj, (tuple, list)) and len(obj) == 2:
        (v, f), name = obj, ""
    else:
        raise TypeError(
            f"{where} is a {type(obj).__name__}: pass a czo.Mesh (czo.load_mesh(path)), a "
            "trimesh.Trimesh or a (vertices, faces) pair"
        )
    v, f = validate_arrays(v, f, where=where)
    return clean_mesh(Mesh(v, f, name=name), where=where)
