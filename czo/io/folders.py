"""Input folders: the meshes of a collection, its map files and landmark files.

Shape name = file stem.  Map files are ``{source}_{target}.map`` (text, one line per source
vertex) or ``.npy``; landmark files ``{name}.vts``.  Problems raise
:class:`~czo.errors.InputError` (or the reader's :class:`~czo.errors.MapError` /
:class:`~czo.errors.MeshError`) naming the folder or file.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Container, Iterable, Sequence
from pathlib import Path

import numpy as np

from czo.errors import InputError
from czo.geometry.mesh import Mesh
from czo.io.mapfiles import read_landmarks, read_p2p, write_p2p
from czo.io.meshes import MESH_SUFFIXES, load_mesh

MAP_SUFFIXES = (".map", ".npy")


def unique_stems(paths: Iterable[Path]) -> dict[str, Path]:
    """``{stem: path}`` of mesh files, in the given order; shape name = file stem.

    Raises
    ------
    InputError
        Two files with the same stem (``cat0.off`` and ``cat0.ply``), naming both.
    """
    seen: dict[str, Path] = {}
    for p in paths:
        if p.stem in seen:
            raise InputError(f"two meshes named {p.stem!r}: {seen[p.stem]} and {p}")
        seen[p.stem] = p
    return seen


def find_meshes(folder: str | Path) -> list[Path]:
    """The OFF/OBJ/PLY files of ``folder``, sorted by name; shape name = file stem.

    Raises
    ------
    InputError
        Missing folder, no mesh in it, a mesh name that links to a missing file, or two
        files with the same stem.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"mesh folder not found: {folder}")
    named = sorted(p for p in folder.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
    dangling = [p for p in named if p.is_symlink() and not p.exists()]
    if dangling:
        raise InputError(
            f"{dangling[0]}: a symbolic link to a missing file ({dangling[0].readlink()}); "
            "remove it or point it at the mesh"
        )
    paths = [p for p in named if p.is_file()]
    if not paths:
        raise InputError(f"no OFF, OBJ or PLY mesh in {folder}")
    unique_stems(paths)
    return paths


def load_meshes(
    paths: Sequence[Path], progress: Callable[[Iterable], Iterable] | None = None
) -> list[Mesh]:
    """Load and area-normalise every mesh (:func:`czo.io.meshes.load_mesh`; errors name it)."""
    items = progress(paths) if progress is not None else paths
    return [load_mesh(p, normalize=True) for p in items]


def edge_readings(
    rel: str, parts: tuple[str, str, str], source_first: bool, known: Container[str]
) -> list[tuple[str, str]]:
    """All ``(source, target)`` readings of a file name ``rel`` = ``P0 X P1 Y P2``.

    Parameters
    ----------
    rel : the file's path (POSIX, relative to where the pattern is rooted).
    parts : the pattern's fixed parts ``(P0, P1, P2)`` around its two names.
    source_first : whether ``X`` is the source (else ``Y`` is).
    known : the known shape names.

    Returns
    -------
    Every ``(source, target)`` with both names known; names may contain the separator
    ``P1``, so there can be several (an ambiguous name) or none (no pair of known shapes).
    """
    p0, p1, p2 = parts
    if not (rel.startswith(p0) and rel.endswith(p2)) or len(rel) < len(p0) + len(p2):
        return []
    middle = rel[len(p0) : len(rel) - len(p2)]
    readings = []
    # Names may contain the separator, so try every place it occurs.
    for i in range(1, len(middle)):
        if middle.startswith(p1, i) and i + len(p1) < len(middle):
            x, y = middle[:i], middle[i + len(p1) :]
            if x in known and y in known:
                readings.append((x, y) if source_first else (y, x))
    return readings


def map_file_readings(path: Path, known: Container[str]) -> list[tuple[str, str]]:
    """Every ``(source, target)`` of known shapes that a file name ``{source}_{target}.map``
    (or ``.npy``) reads as: none, one, or several for an ambiguous name."""
    return edge_readings(path.name, ("", "_", path.suffix), True, known)


def map_files(folder: Path, known: Sequence[str]) -> dict[tuple[str, str], Path]:
    """``{(source, target): path}`` of the ``{source}_{target}.map|.npy`` files in ``folder``.

    File names are parsed against the known shape names (names may contain ``_``) by the
    dataset loader's parser; a name that reads two ways is an error, one that names no pair
    of known shapes is skipped with a warning.
    """
    names = set(known)
    found: dict[tuple[str, str], Path] = {}
    skipped = []
    for path in sorted(folder.iterdir()):
        if path.suffix.lower() in MAP_SUFFIXES and path.is_symlink() and not path.exists():
            raise InputError(f"{path}: a symbolic link to a missing file ({path.readlink()})")
        if not path.is_file() or path.suffix.lower() not in MAP_SUFFIXES:
            continue
        readings = map_file_readings(path, names)
        if not readings:
            skipped.append(path.name)
            continue
        if len(readings) > 1:
            raise InputError(
                f"{path}: ambiguous file name, reads as " + " or ".join(map(str, readings))
            )
        edge = readings[0]
        if edge[0] == edge[1]:
            raise InputError(f"{path}: maps shape {edge[0]!r} to itself")
        if edge in found:
            raise InputError(
                f"two files for the map {edge[0]} -> {edge[1]}: {found[edge]} and {path}"
            )
        found[edge] = path
    if skipped:
        warnings.warn(
            f"{folder}: ignored {len(skipped)} map file(s) that name no pair of known shapes "
            f"(first: {skipped[0]})",
            UserWarning,
            stacklevel=2,
        )
    return found


def read_map_folder(
    folder: str | Path, meshes: Sequence[Mesh], base: int
) -> dict[tuple[int, int], np.ndarray]:
    """Read every ``{source}_{target}.map`` (or ``.npy``) of ``folder``.

    Parameters
    ----------
    folder : the map files.
    meshes : the shapes the files name (by mesh name); lengths, ranges and the base are
        checked against them (:func:`czo.io.mapfiles.read_p2p`).
    base : 0 or 1, the index base of the files.

    Returns
    -------
    ``{(i, j): p2p_ij}``, ``p2p_ij`` int64 ``(n_i,)`` 0-based, mapping shape ``i`` (source)
    to shape ``j`` (target), indices into ``meshes``.

    Raises
    ------
    InputError
        Missing folder or no map file in it.
    MapError
        A file of the wrong length, with out-of-range indices or that reads as a far
        smoother map with the other base (names the file).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"map folder not found: {folder}")
    names = [m.name for m in meshes]
    files = map_files(folder, names)
    if not files:
        raise InputError(
            f"no map files named {{source}}_{{target}}.map or .npy for these shapes in {folder}"
        )
    index = {n: t for t, n in enumerate(names)}
    maps = {}
    for (s, t), path in files.items():
        i, j = index[s], index[t]
        maps[(i, j)] = read_p2p(path, base=base, source=meshes[i], target=meshes[j])
    return maps


def write_map_folder(
    folder: str | Path,
    maps: Iterable[tuple[tuple[int, int], np.ndarray]],
    names: Sequence[str],
    *,
    base: int = 0,
    suffix: str = ".map",
) -> int:
    """Write maps as ``folder/{source}_{target}.map`` files, which :func:`read_map_folder` reads.

    Parameters
    ----------
    folder : created if needed.
    maps : ``((i, j), p2p_ij)`` pairs, ``p2p_ij`` int ``(n_i,)`` 0-based ``S_i -> S_j``,
        ``i, j`` indices into ``names`` (a dict's ``items()``, or a generator that computes
        each map when it is written).
    names : the shape names.
    base : index base written (0 or 1).
    suffix : ``".map"`` (text) or ``".npy"`` (:func:`czo.io.mapfiles.write_p2p`).

    Returns
    -------
    The number of files written, each atomically.
    """
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    count = 0
    for (i, j), p2p in maps:
        write_p2p(folder / f"{names[i]}_{names[j]}{suffix}", p2p, base=base)
        count += 1
    return count


def read_landmark_folder(
    folder: str | Path,
    names: Sequence[str],
    n_vertices: Sequence[int],
    base: int,
    *,
    missing_ok: bool = False,
) -> list[np.ndarray | None]:
    """Per shape the 0-based landmark ids of ``folder/{name}.vts`` (line ``l`` = landmark ``l``).

    With ``missing_ok`` a shape without a file gets ``None`` (automatic maps for it, as
    ``czo sync --landmarks DIR --auto``); at least one file must exist.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"landmark folder not found: {folder}")
    out: list[np.ndarray | None] = []
    for name, n in zip(names, n_vertices, strict=True):
        path = folder / f"{name}.vts"
        if not path.is_file():
            if missing_ok:
                out.append(None)
                continue
            raise InputError(
                f"landmark file of shape {name!r} not found: {path} (add --auto for automatic "
                "maps to and from the shapes without landmarks)"
            )
        out.append(read_landmarks(path, base=base, n_vertices=n))
    given = [(name, len(lm)) for name, lm in zip(names, out, strict=True) if lm is not None]
    if not given:
        raise InputError(f"{folder}: no landmark file of any shape ({{name}}.vts)")
    first, n_first = given[0]
    for name, n in given[1:]:
        if n != n_first:
            raise InputError(
                f"{folder / f'{name}.vts'}: {n} landmarks, but {folder / f'{first}.vts'} has "
                f"{n_first}: every shape needs the same landmarks in the same order"
            )
    return out
