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
  computed on the largest one (:func:`czo.geometry.spectral.compute_basis`).
"""

from __future__ import annotations

import hashlib
import warnings
from dataclasses import dataclass, field, replace

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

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
    vertices = np.asarray(vertices)
    faces = np.asarray(faces)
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
    vertices = vertices.astype(np.float64, copy=False)
    if not np.isfinite(vertices).all():
        bad = np.flatnonzero(~np.isfinite(vertices).all(axis=1))
        raise MeshError(
            f"{where}: {bad.size} vertices have non-finite coordinates (first: vertex {bad[0]})"
        )
    if not np.issubdtype(faces.dtype, np.integer):
        if not np.all(np.mod(faces, 1) == 0):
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
    used = np.zeros(v.shape[0], dtype=bool)
    used[f.ravel()] = True
    original_index = mesh.original_index
    if not used.all():
        n_unused = int((~used).sum())
        if not drop_unreferenced:
            raise MeshError(
                f"{where}: {n_unused} vertices are not referenced by any face "
                f"(first: vertex {int(np.flatnonzero(~used)[0])}); pass drop_unreferenced=True "
                "to remove them (vertex numbering then changes, see Mesh.original_index)"
            )
        keep = np.flatnonzero(used)
        remap = np.full(v.shape[0], -1, dtype=np.int64)
        remap[keep] = np.arange(keep.size)
        original_index = keep if original_index is None else original_index[keep]
        v, f = v[keep], remap[f]
    return replace(mesh, vertices=v, faces=f, original_index=original_index)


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


def as_mesh(obj, where: str) -> Mesh:
    """A :class:`Mesh` from a ``Mesh``, an object with ``vertices`` and ``faces`` arrays
    (e.g. ``trimesh.Trimesh``) or a ``(vertices, faces)`` pair, validated and cleaned.

    Raises
    ------
    TypeError
        For anything else, saying what to pass; ``where`` names the item.
    """
    if isinstance(obj, Mesh):
        return obj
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
