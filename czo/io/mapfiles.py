"""Reading and writing point-wise map files and landmark / ground-truth vertex lists.

File formats
------------
* **Point-wise map** ``T_ij : S_i -> S_j``: a text file with one integer per line, line ``p``
  giving the vertex of ``S_j`` that vertex ``p`` of ``S_i`` maps to (so the file has ``n_i``
  lines), or a ``.npy`` file holding the same 1-D integer array.
* **Vertex list** (``.vts``, landmarks, template ground truth): one vertex id per line,
  optionally followed by the vertex's ``x y z`` coordinates (which are not returned).

Files may be 0- or 1-based; every reader takes an explicit ``base`` (0 or 1) and returns
0-based ``int64`` arrays.  Trailing blank lines are ignored; any other malformed line raises
:class:`MapError` naming the file and the line.

A wrong base is caught by the range check when the file holds 0 (read as 1-based) or ``n``
(read as 0-based).  When both readings fit, :func:`read_p2p` given the two meshes compares
them: a map read with the wrong base sends every vertex one vertex number away from its
image, so mesh neighbours land far apart.  With ``spread`` the median distance on the target
between the images of the two ends of each source edge, a reading whose spread is more than
:data:`BASE_RATIO` times that of the other reading is refused.  Measured on the benchmark
data, the wrong reading spreads 1.7 to 2.2 times more than the right one (TOSCA_r
``WKSini_direct``, whose vertex numbering is spatially coherent) and 6.7 to 8 times more
(camel_gallop); maps that are not smooth either way spread the same both ways.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from czo.errors import MapError
from czo.geometry.mesh import Mesh
from czo.io.atomic import atomic_write, atomic_write_text

__all__ = ["BASE_RATIO", "MapError", "read_p2p", "write_p2p", "read_landmarks"]

BASE_RATIO = 1.25


def _check_base(base: int, path: Path) -> None:
    if isinstance(base, bool) or base not in (0, 1):
        raise MapError(f"{path}: index base must be 0 or 1, got {base!r}")


def _read_lines(path: Path) -> list[str]:
    if not path.is_file():
        raise FileNotFoundError(f"file not found: {path}")
    try:
        # ASCII only: int() would otherwise accept non-ASCII digits.
        text = path.read_bytes().decode("ascii")
    except UnicodeDecodeError as exc:
        raise MapError(
            f"{path}: not an ASCII text file ({exc.reason} at byte {exc.start})"
        ) from None
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if not lines:
        raise MapError(f"{path}: file holds no indices")
    return lines


def _first_bad_int(tokens: list[str]) -> int:
    """Index of the first token that is not a base-10 integer fitting in int64."""
    for k, tok in enumerate(tokens):
        try:
            if not -(2**63) <= int(tok) < 2**63:
                return k
        except ValueError:
            return k
    return -1


def _to_int_array(tokens: list[str], path: Path, what: str) -> np.ndarray:
    try:
        return np.array(tokens, dtype=np.int64)
    except (ValueError, OverflowError):
        k = _first_bad_int(tokens)
        raise MapError(
            f"{path}: line {k + 1}: expected {what}, got {tokens[k].strip()!r}"
        ) from None


def _check_range(
    ids: np.ndarray, base: int, n: int | None, path: Path, what: str, unit: str = "line"
) -> np.ndarray:
    """Shift ``ids`` (as read, ``base``-based) to 0-based and check them against ``n``."""
    out = ids - base
    bad_mask = out < 0
    if n is not None:
        bad_mask |= out >= n
    if bad_mask.any():
        bad = int(np.flatnonzero(bad_mask)[0])
        lo, hi = int(out.min()), int(out.max())
        allowed = f"[{base}, {n - 1 + base}]" if n is not None else f">= {base}"
        hint = ""
        if base == 1 and lo == -1:
            hint = " (the file contains 0: is it 0-based?)"
        elif base == 0 and n is not None and hi == n:
            hint = f" (the file contains {n}: is it 1-based?)"
        raise MapError(
            f"{path}: {unit} {bad + 1}: {what} {int(ids[bad])} out of range {allowed} "
            f"for a {base}-based file{hint}"
        )
    return out


def _neighbour_spread(p2p: np.ndarray, source: Mesh, target: Mesh) -> float:
    """Median distance on ``target`` between the images of the two ends of each edge of
    ``source`` under ``p2p`` (int ``(n_source,)``): small for a smooth map."""
    f = source.faces
    a, b = f.ravel(), np.roll(f, -1, axis=1).ravel()
    return float(
        np.median(np.linalg.norm(target.vertices[p2p[a]] - target.vertices[p2p[b]], axis=1))
    )


def _check_base_reading(p2p: np.ndarray, base: int, source: Mesh, target: Mesh, path: Path) -> None:
    """Refuse ``p2p`` (read ``base``-based) when the other base reads a far smoother map."""
    other_base = 1 - base
    other = p2p + (1 if base == 1 else -1)
    if other.min() < 0 or other.max() >= target.n_vertices:
        return
    given = _neighbour_spread(p2p, source, target)
    alt = _neighbour_spread(other, source, target)
    if given > BASE_RATIO * alt:
        raise MapError(
            f"{path}: read as {base}-based this map tears {source.name!r} apart (neighbouring "
            f"vertices land {given:.3g} apart on {target.name!r}, {alt:.3g} when read as "
            f"{other_base}-based): the file looks {other_base}-based (--map-base {other_base})"
        )


def read_p2p(
    path: str | os.PathLike,
    *,
    base: int,
    n_source: int | None = None,
    n_target: int | None = None,
    source: Mesh | None = None,
    target: Mesh | None = None,
) -> np.ndarray:
    """Read a point-wise map ``T_ij : S_i -> S_j``.

    Parameters
    ----------
    path : text file (one integer per line) or ``.npy`` file (1-D integer array).
    base : 0 or 1, the index base of the values in the file (for ``.npy`` too).
    n_source : expected number of entries ``n_i`` (vertices of the source), checked if given.
    n_target : number of vertices ``n_j`` of the target; values are range-checked if given.
    source, target : the two meshes; when given they set ``n_source`` and ``n_target`` and
        the base is checked against the other reading (module docstring).

    Returns
    -------
    p2p_ij : ndarray, shape (n_i,), int64
        0-based: vertex ``p`` of ``S_i`` maps to vertex ``p2p_ij[p]`` of ``S_j``.

    Raises
    ------
    FileNotFoundError, MapError
        Both name the file.
    """
    path = Path(path)
    _check_base(base, path)
    if source is not None and target is not None:
        n_source, n_target = source.n_vertices, target.n_vertices
    if path.suffix.lower() == ".npy":
        if not path.is_file():
            raise FileNotFoundError(f"file not found: {path}")
        try:
            arr = np.load(path, allow_pickle=False)
        except (ValueError, OSError) as exc:
            raise MapError(f"{path}: cannot read .npy file ({exc})") from None
        if not isinstance(arr, np.ndarray):  # numpy reads a zip archive whatever its name
            arr.close()
            raise MapError(
                f"{path}: an .npz archive, not a .npy array (write the map with numpy.save)"
            )
        if arr.ndim != 1 or not np.issubdtype(arr.dtype, np.integer):
            raise MapError(
                f"{path}: expected a 1-D integer array, got shape {arr.shape} dtype {arr.dtype}"
            )
        if arr.size == 0:
            raise MapError(f"{path}: file holds no indices")
        too_big = np.flatnonzero(arr > np.iinfo(np.int64).max) if arr.dtype.kind == "u" else []
        if len(too_big):
            raise MapError(
                f"{path}: entry {too_big[0] + 1}: target vertex {arr[too_big[0]]} out of range"
            )
        ids, unit = arr.astype(np.int64), "entry"
    else:
        ids, unit = _to_int_array(_read_lines(path), path, "one integer vertex index"), "line"
    if n_source is not None and ids.shape[0] != n_source:
        raise MapError(
            f"{path}: {ids.shape[0]} entries, expected {n_source} (one per source vertex)"
        )
    p2p = _check_range(ids, base, n_target, path, "target vertex", unit)
    if source is not None and target is not None:
        _check_base_reading(p2p, base, source, target, path)
    return p2p


def write_p2p(path: str | os.PathLike, p2p: np.ndarray, *, base: int = 0) -> None:
    """Write a point-wise map atomically (text, or ``.npy`` when the suffix is ``.npy``).

    Parameters
    ----------
    path : destination; written through a temporary file in the same folder and
        ``os.replace``, so readers never see a partial file.
    p2p : ndarray, shape (n_i,), integer, 0-based map ``S_i -> S_j``.
    base : index base to write (0 or 1).
    """
    path = Path(path)
    _check_base(base, path)
    p2p = np.asarray(p2p)
    if p2p.ndim != 1 or not np.issubdtype(p2p.dtype, np.integer):
        raise MapError(
            f"{path}: map must be a 1-D integer array, got shape {p2p.shape} dtype {p2p.dtype}"
        )
    if p2p.size and int(p2p.min()) < 0:
        raise MapError(f"{path}: map has negative indices")
    values = p2p.astype(np.int64) + base
    if path.suffix.lower() == ".npy":
        atomic_write(path, lambda fh: np.save(fh, values))
    else:
        atomic_write_text(path, "".join(f"{v}\n" for v in values.tolist()))


def read_landmarks(
    path: str | os.PathLike, *, base: int, n_vertices: int | None = None
) -> np.ndarray:
    """Read a vertex list (``.vts``): one vertex id per line, optionally followed by ``x y z``.

    Used for sparse landmarks and for dense template ground truth alike: line ``k`` of
    every shape's file is the same feature / template point.

    Parameters
    ----------
    path : text file.
    base : 0 or 1, the index base of the vertex ids in the file.
    n_vertices : number of vertices of the shape; ids are range-checked if given.

    Returns
    -------
    ids : ndarray, shape (n_points,), int64
        0-based vertex ids, one per line.

    Raises
    ------
    FileNotFoundError, MapError
        Both name the file.
    """
    path = Path(path)
    _check_base(base, path)
    rows = [ln.split() for ln in _read_lines(path)]
    counts = np.fromiter((len(r) for r in rows), dtype=np.int64, count=len(rows))
    bad = np.flatnonzero((counts != 1) & (counts != 4))
    if bad.size:
        k = int(bad[0])
        raise MapError(
            f"{path}: line {k + 1}: expected a vertex id, optionally followed by x y z; "
            f"got {counts[k]} fields"
        )
    ids = _to_int_array([r[0] for r in rows], path, "an integer vertex id")
    if (counts == 4).any():
        coords = [r[1:] for r in rows if len(r) == 4]
        try:
            np.array(coords, dtype=np.float64)
        except ValueError:
            k = next(i for i, r in enumerate(rows) if len(r) == 4 and _not_floats(r[1:]))
            raise MapError(f"{path}: line {k + 1}: coordinates are not numbers") from None
    return _check_range(ids, base, n_vertices, path, "vertex id")


def _not_floats(tokens: list[str]) -> bool:
    try:
        [float(t) for t in tokens]
    except ValueError:
        return True
    return False
