"""Mesh files: OFF and OBJ (own readers), PLY (through trimesh, header checked), OFF writing.

:func:`load_mesh` reads, validates and cleans a file (:mod:`czo.geometry.mesh`), optionally
area-normalised.  Every problem is a :class:`~czo.errors.MeshError` that names the file,
and for the text formats the line: a malformed number, a face index out of range, a
polygon, a file that ends before its header's counts are reached or goes on after them.
A file with vertices and no faces is reported as a point cloud.  Polygons are refused
rather than triangulated, so a mesh is always used with the faces its file lists.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from czo.errors import MeshError
from czo.geometry.mesh import Mesh, clean_mesh, normalize_area, validate_arrays
from czo.io.atomic import atomic_write_text

MESH_SUFFIXES = (".off", ".obj", ".ply")

Line = tuple[int, list[str]]  # (1-based line number, whitespace-separated fields)


def _text_lines(path: Path, data: bytes) -> list[Line]:
    """Non-blank lines of ``data`` without ``#`` comments, with their line numbers."""
    try:
        text = data.decode("utf-8-sig")  # a byte-order mark is not part of the first line
    except UnicodeDecodeError as exc:
        line = data.count(b"\n", 0, exc.start) + 1
        raise MeshError(
            f"{path}: line {line}: not a text file (byte {data[exc.start]:#04x})"
        ) from None
    if "\x00" in text:
        line = text.count("\n", 0, text.index("\x00")) + 1
        raise MeshError(f"{path}: line {line}: not a text file (NUL byte)")
    out = []
    for no, line in enumerate(text.split("\n"), start=1):
        fields = line.split("#", 1)[0].split()
        if fields:
            out.append((no, fields))
    return out


def _point_cloud(path: Path, n_vertices: int) -> MeshError:
    return MeshError(
        f"{path}: {n_vertices} vertices and no faces: a point cloud, not a triangle mesh"
    )


def _is_float(token: str) -> bool:
    try:
        float(token)
    except ValueError:
        return False
    return True


def _vertices(path: Path, lines: list[Line], first: int) -> np.ndarray:
    """``(n, 3)`` coordinates from ``lines``, whose x y z start at field ``first``."""
    try:
        v = np.array([f[first : first + 3] for _, f in lines], dtype=np.float64)
        ok = v.ndim == 2 and v.shape[1] == 3
    except ValueError:
        ok = False
    if not ok:
        for t, (no, f) in enumerate(lines):
            xyz = f[first : first + 3]
            if len(xyz) < 3 or not all(_is_float(x) for x in xyz):
                raise MeshError(
                    f"{path}: line {no}: vertex {t}: expected x y z coordinates, got "
                    f"{' '.join(f)[:60]!r}"
                )
        v = np.array([[float(x) for x in f[first : first + 3]] for _, f in lines])
    bad = np.flatnonzero(~np.isfinite(v).all(axis=1))
    if bad.size:
        no = lines[bad[0]][0]
        raise MeshError(
            f"{path}: line {no}: vertex {bad[0]} has non-finite coordinates "
            f"({bad.size} such vertices)"
        )
    return v


def _check_faces(path: Path, faces: np.ndarray, lines: list[Line], n_vertices: int) -> None:
    """Face indices (0-based) in range; names the line of the first bad face."""
    bad = np.flatnonzero(((faces < 0) | (faces >= n_vertices)).any(axis=1))
    if bad.size:
        t = int(bad[0])
        raise MeshError(
            f"{path}: line {lines[t][0]}: face {t}: vertex index out of range "
            f"[0, {n_vertices - 1}] (the file has {n_vertices} vertices)"
        )


def _off_common(data: bytes) -> tuple[np.ndarray, np.ndarray] | None:
    """The usual OFF layout by NumPy's C parser: ``OFF``, a line ``nv nf ne``, ``nv`` lines
    ``x y z`` of finite numbers, ``nf`` lines ``3 i j k`` with indices in range, no comments
    or blank lines before the end.  ``None`` for anything else, which :func:`_read_off`'s
    line reader then reads or reports with its line.  A FAUST_r mesh (5k vertices): 13 ms
    against the line reader's 40 ms, the same bits."""
    try:
        text = data.decode("utf-8-sig")
    except UnicodeDecodeError:
        return None
    if "#" in text or "\x00" in text:
        return None
    lines = text.rstrip().split("\n")
    counts = lines[1].split() if len(lines) > 2 and lines[0].strip() == "OFF" else []
    if len(counts) != 3 or not all(c.isascii() and c.isdigit() for c in counts):
        return None
    nv, nf = int(counts[0]), int(counts[1])
    if nv == 0 or nf == 0 or len(lines) != 2 + nv + nf:
        return None
    try:
        vertices = np.loadtxt(lines[2 : 2 + nv], dtype=np.float64, ndmin=2)
        rows = np.loadtxt(lines[2 + nv :], dtype=np.int64, ndmin=2)
    except ValueError:  # a field that is no number, or a line with more or fewer fields
        return None
    faces = rows[:, 1:]
    if (
        vertices.shape != (nv, 3)
        or rows.shape != (nf, 4)
        or not np.isfinite(vertices).all()
        or not (rows[:, 0] == 3).all()
        or faces.min() < 0
        or faces.max() >= nv
    ):
        return None
    return vertices, faces


def _read_off(path: Path) -> tuple[np.ndarray, np.ndarray]:
    # Hand-written: OFF is trivial and this is ~5x faster than a generic loader on 5k meshes.
    data = path.read_bytes()
    common = _off_common(data)
    if common is not None:
        return common
    lines = _text_lines(path, data)
    if not lines:
        raise MeshError(f"{path}: empty file")
    head_no, head = lines[0]
    keyword = head[0].upper()
    if not keyword.endswith("OFF"):
        raise MeshError(f"{path}: line {head_no}: not an OFF file (starts with {head[0][:20]!r})")
    if any(c not in "STCN" for c in keyword[:-3]) or "BINARY" in (h.upper() for h in head):
        raise MeshError(
            f"{path}: line {head_no}: {' '.join(head)!r}: only ASCII 3-D OFF files are read"
        )
    # Counts may sit on the header line ("OFF 5000 9996 0") or on the next one.
    if len(head) > 1:
        count_no, counts, body = head_no, head[1:], lines[1:]
    elif len(lines) > 1:
        (count_no, counts), body = lines[1], lines[2:]
    else:
        count_no, counts, body = head_no, [], []
    try:
        nv, nf = int(counts[0]), int(counts[1])
        if nv < 0 or nf < 0:
            raise ValueError
    except (ValueError, IndexError):
        raise MeshError(
            f"{path}: line {count_no}: expected the vertex, face and edge counts, got "
            f"{' '.join(counts)[:60]!r}"
        ) from None
    if nv == 0:
        raise MeshError(f"{path}: line {count_no}: the header announces no vertices")
    announced = f"the header (line {count_no}) announces {nv} vertices and {nf} faces"
    if len(body) < nv + nf:
        what = (
            f"{len(body)} of {nv} vertex lines"
            if len(body) < nv
            else f"{len(body) - nv} of {nf} face lines"
        )
        last = body[-1][0] if body else count_no
        raise MeshError(
            f"{path}: {announced}, but the file ends after {what} (line {last}): cut short, "
            "or a header that does not match the file"
        )
    if len(body) > nv + nf:
        raise MeshError(
            f"{path}: line {body[nv + nf][0]}: more lines than {announced}: "
            "the file does not match its header"
        )
    if nf == 0:
        raise _point_cloud(path, nv)
    vertices = _vertices(path, body[:nv], 0)
    face_lines = body[nv:]
    try:
        rows = np.array([f[:4] for _, f in face_lines], dtype=np.int64)
        ok = rows.ndim == 2 and rows.shape[1] == 4 and bool((rows[:, 0] == 3).all())
    except ValueError:
        ok = False
    if not ok:
        for t, (no, f) in enumerate(face_lines):
            _check_off_face(path, no, t, f, nv)
        rows = np.array([[int(x) for x in f[:4]] for _, f in face_lines], dtype=np.int64)
    faces = rows[:, 1:]
    _check_faces(path, faces, face_lines, nv)
    return vertices, faces


def _is_int(token: str) -> bool:
    try:
        int(token)
    except ValueError:
        return False
    return True


def _check_off_face(path: Path, no: int, t: int, fields: list[str], nv: int) -> None:
    """Raise on face line ``no`` (face ``t``) unless it reads ``3 i j k``."""
    if not _is_int(fields[0]):
        raise MeshError(
            f"{path}: line {no}: face {t}: expected '3 i j k', got {' '.join(fields)[:60]!r}; "
            f"does the header's vertex count {nv} match the file?"
        )
    if int(fields[0]) != 3:
        raise MeshError(
            f"{path}: line {no}: face {t} has {fields[0]} vertices: czo needs a triangle mesh "
            "(non-triangle faces; triangulate it first)"
        )
    if len(fields) < 4 or not all(_is_int(x) for x in fields[1:4]):
        raise MeshError(
            f"{path}: line {no}: face {t}: expected 3 integer vertex indices after '3', got "
            f"{' '.join(fields[1:])[:60]!r}"
        )


def _obj_index(ref: str, n_seen: int) -> int:
    """0-based vertex index of an OBJ face reference ``i``, ``i/t``, ``i//n`` or ``i/t/n``."""
    i = int(ref.split("/", 1)[0])
    if i == 0:
        raise ValueError
    return i - 1 if i > 0 else n_seen + i


def _read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    lines = _text_lines(path, path.read_bytes())
    v_lines: list[Line] = []
    f_lines: list[Line] = []
    faces = []
    for no, f in lines:
        if f[0] == "v":
            v_lines.append((no, f))
        elif f[0] == "f":
            refs = f[1:]
            if len(refs) != 3:
                reason = "fewer than 3 vertices" if len(refs) < 3 else f"{len(refs)} vertices"
                raise MeshError(
                    f"{path}: line {no}: face {len(faces)} has {reason}: czo needs a triangle "
                    "mesh (non-triangle faces; triangulate it first)"
                )
            try:
                faces.append([_obj_index(r, len(v_lines)) for r in refs])
            except ValueError:
                raise MeshError(
                    f"{path}: line {no}: face {len(faces)}: expected vertex numbers "
                    f"(1-based, or negative), got {' '.join(refs)[:60]!r}"
                ) from None
            f_lines.append((no, f))
    if not v_lines:
        raise MeshError(f"{path}: no 'v' vertex lines: not an OBJ mesh")
    vertices = _vertices(path, v_lines, 1)
    if not faces:
        raise _point_cloud(path, len(v_lines))
    faces_arr = np.array(faces, dtype=np.int64)
    _check_faces(path, faces_arr, f_lines, len(v_lines))
    return vertices, faces_arr


def _ply_header(path: Path, data: bytes) -> tuple[str, dict[str, int], int]:
    """``(format, {element: count}, offset of the data)`` from a PLY header."""
    end = data.find(b"end_header")
    if not data[:3] == b"ply" or end < 0:
        raise MeshError(f"{path}: not a PLY file (no 'ply' ... 'end_header' header)")
    header = data[:end].decode("ascii", errors="replace").split("\n")
    fmt, counts = "", {}
    for line in header:
        fields = line.split()
        if fields[:1] == ["format"] and len(fields) > 1:
            fmt = fields[1]
        elif fields[:1] == ["element"] and len(fields) == 3:
            try:
                counts[fields[1]] = int(fields[2])
            except ValueError:
                raise MeshError(f"{path}: PLY header: bad element line {line.strip()!r}") from None
    newline = data.find(b"\n", end)
    return fmt, counts, len(data) if newline < 0 else newline + 1


def _read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import trimesh

    data = path.read_bytes()
    fmt, counts, offset = _ply_header(path, data)
    nv, nf = counts.get("vertex", 0), counts.get("face", 0)
    if nv == 0:
        raise MeshError(f"{path}: the PLY header announces no vertices")
    if nf == 0:
        raise _point_cloud(path, nv)
    announced = f"the PLY header announces {nv} vertices and {nf} faces"
    if fmt == "ascii":
        rows = sum(1 for line in data[offset:].split(b"\n") if line.strip())
        if rows != sum(counts.values()):
            raise MeshError(
                f"{path}: {announced} ({sum(counts.values())} data lines), the file has "
                f"{rows}: cut short or not matching its header"
            )
    try:
        tm = trimesh.load(path, process=False, maintain_order=True)
    except Exception as exc:  # trimesh raises many kinds
        raise MeshError(f"{path}: cannot read PLY file ({type(exc).__name__}: {exc})") from None
    vertices = np.asarray(getattr(tm, "vertices", np.zeros((0, 3))), dtype=np.float64)
    faces = np.asarray(getattr(tm, "faces", np.zeros((0, 3))))
    if len(vertices) != nv or len(faces) != nf:
        raise MeshError(
            f"{path}: {announced}, {len(vertices)} vertices and {len(faces)} triangles were "
            "read: non-triangle faces, or a file that does not match its header"
        )
    return vertices, faces


_READERS = {".off": _read_off, ".obj": _read_obj, ".ply": _read_ply}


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
        Both name the file (and the line, for OFF and OBJ).
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise MeshError(f"{path}: unsupported mesh format {path.suffix!r} (use OFF, OBJ or PLY)")
    v, f = reader(path)
    v, f = validate_arrays(v, f, where=str(path))
    mesh = clean_mesh(
        Mesh(v, f, name=name or path.stem), drop_unreferenced=drop_unreferenced, where=str(path)
    )
    return normalize_area(mesh) if normalize else mesh


def save_off(path: str | Path, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Write a triangle mesh as OFF, atomically (:func:`czo.io.atomic.atomic_write`), with
    every float64 coordinate to the last bit (17 significant digits: 10 lost the shape of a
    mesh far from the origin)."""
    buf = io.StringIO()
    buf.write(f"OFF\n{len(vertices)} {len(faces)} 0\n")
    np.savetxt(buf, vertices, fmt="%.17g")
    np.savetxt(buf, np.column_stack([np.full(len(faces), 3), faces]), fmt="%d")
    atomic_write_text(path, buf.getvalue())
