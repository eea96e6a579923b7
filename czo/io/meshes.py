"""Mesh files: OFF (own reader), OBJ and PLY (through trimesh), and OFF writing.

:func:`load_mesh` reads, validates and cleans a file (:mod:`czo.geometry.mesh`), optionally
area-normalised; errors are :class:`~czo.errors.MeshError` naming the file.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from czo.errors import MeshError
from czo.geometry.mesh import Mesh, clean_mesh, normalize_area, validate_arrays
from czo.io.atomic import atomic_write_text

MESH_SUFFIXES = (".off", ".obj", ".ply")


def _read_off(path: Path) -> tuple[np.ndarray, np.ndarray]:
    # Hand-written: OFF is trivial and this is ~5x faster than a generic loader on 5k meshes.
    with open(path, encoding="utf-8", errors="replace") as fh:
        tokens = []
        for line in fh:
            line = line.split("#", 1)[0].strip()
            if line:
                tokens.append(line)
    if not tokens:
        raise MeshError(f"{path}: empty file")
    head = tokens[0]
    if not head.split()[0].upper().endswith("OFF"):
        raise MeshError(f"{path}: not an OFF file (first line {head[:20]!r})")
    # Counts may sit on the header line ("OFF 5000 9996 0") or on the next one.
    extra = head.upper().split("OFF", 1)[1].split()
    counts_line = 0 if extra else 1
    counts = extra if extra else tokens[1].split()
    try:
        nv, nf = int(counts[0]), int(counts[1])
    except (ValueError, IndexError) as exc:
        raise MeshError(f"{path}: cannot read vertex/face counts") from exc
    body = tokens[counts_line + 1 :]
    if len(body) < nv + nf:
        raise MeshError(f"{path}: expected {nv} vertices and {nf} faces, file is truncated")
    try:
        vertices = np.array([ln.split()[:3] for ln in body[:nv]], dtype=np.float64)
    except ValueError as exc:
        raise MeshError(f"{path}: malformed vertex line") from exc
    if nv == 0 or nf == 0:
        raise MeshError(f"{path}: mesh has no {'vertices' if nv == 0 else 'faces'}")
    face_rows = [ln.split() for ln in body[nv : nv + nf]]
    sizes = {int(r[0]) for r in face_rows}
    if sizes != {3}:
        raise MeshError(f"{path}: non-triangle faces (polygon sizes {sorted(sizes)})")
    try:
        faces = np.array([r[1:4] for r in face_rows], dtype=np.int64)
    except ValueError as exc:
        raise MeshError(f"{path}: malformed face line") from exc
    if vertices.shape != (nv, 3):
        raise MeshError(f"{path}: vertex lines must have 3 coordinates")
    return vertices, faces


def _read_with_trimesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    try:
        tm = trimesh.load(path, force="mesh", process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises many kinds
        raise MeshError(f"{path}: cannot read mesh ({exc})") from exc
    faces = np.asarray(tm.faces)
    if faces.size and faces.shape[1] != 3:
        raise MeshError(f"{path}: non-triangle faces")
    return np.asarray(tm.vertices, dtype=np.float64), faces


def load_mesh(
    path: str | Path,
    name: str | None = None,
    *,
    normalize: bool = False,
    drop_unreferenced: bool = False,
) -> Mesh:
    """Load an OFF, OBJ or PLY triangle mesh, validate and clean it.

    Parameters
    ----------
    path : path to the file.
    name : shape name; defaults to the file stem.
    normalize : scale to unit total area (factor kept in ``Mesh.scale``).
    drop_unreferenced : remove vertices used by no face instead of raising.

    Raises
    ------
    FileNotFoundError, MeshError
        Both name the file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    suffix = path.suffix.lower()
    if suffix == ".off":
        v, f = _read_off(path)
    elif suffix in (".obj", ".ply"):
        v, f = _read_with_trimesh(path)
    else:
        raise MeshError(f"{path}: unsupported mesh format {suffix!r} (use OFF, OBJ or PLY)")
    v, f = validate_arrays(v, f, where=str(path))
    mesh = clean_mesh(
        Mesh(v, f, name=name or path.stem), drop_unreferenced=drop_unreferenced, where=str(path)
    )
    return normalize_area(mesh) if normalize else mesh


def save_off(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh as OFF, atomically (:func:`czo.io.atomic.atomic_write`)."""
    buf = io.StringIO()
    buf.write(f"OFF\n{len(vertices)} {len(faces)} 0\n")
    np.savetxt(buf, vertices, fmt="%.10g")
    np.savetxt(buf, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d")
    atomic_write_text(path, buf.getvalue())
