"""Input folders: the meshes of a collection, its map files and landmark files.

Shape name = file stem.  Map files are ``{source}_{target}.map`` (text, one line per source
vertex) or ``.npy``; landmark files ``{name}.vts``.  Problems raise
:class:`~czo.errors.InputError` (or the reader's :class:`~czo.errors.MapError` /
:class:`~czo.errors.MeshError`) naming the folder or file.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np

from czo.datasets.described import _parse_edge_path
from czo.errors import InputError
from czo.geometry.mesh import Mesh
from czo.io.mapfiles import read_landmarks, read_p2p
from czo.io.meshes import MESH_SUFFIXES, load_mesh

MAP_SUFFIXES = (".map", ".npy")


def find_meshes(folder: str | Path) -> list[Path]:
    """The OFF/OBJ/PLY files of ``folder``, sorted by name; shape name = file stem.

    Raises
    ------
    InputError
        Missing folder, no mesh in it, or two files with the same stem.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"mesh folder not found: {folder}")
    paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
    if not paths:
        raise InputError(f"no OFF, OBJ or PLY mesh in {folder}")
    seen: dict[str, Path] = {}
    for p in paths:
        if p.stem in seen:
            raise InputError(f"two meshes named {p.stem!r}: {seen[p.stem]} and {p}")
        seen[p.stem] = p
    return paths


def load_meshes(
    paths: Sequence[Path], progress: Callable[[Iterable], Iterable] | None = None
) -> list[Mesh]:
    """Load and area-normalise every mesh (:func:`czo.io.meshes.load_mesh`; errors name it)."""
    items = progress(paths) if progress is not None else paths
    return [load_mesh(p, normalize=True) for p in items]


def map_files(folder: Path, known: Sequence[str]) -> dict[tuple[str, str], Path]:
    """``{(source, target): path}`` of the ``{source}_{target}.map|.npy`` files in ``folder``.

    File names are parsed against the known shape names (names may contain ``_``) by the
    dataset loader's parser; a name that reads two ways is an error, one that names no pair
    of known shapes is skipped with a warning.
    """
    names = dict.fromkeys(known, "")
    found: dict[tuple[str, str], Path] = {}
    skipped = []
    for path in sorted(folder.iterdir()):
        if not path.is_file() or path.suffix.lower() not in MAP_SUFFIXES:
            continue
        readings = _parse_edge_path(path.name, ("", "_", path.suffix), True, names)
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
    folder: str | Path, names: Sequence[str], n_vertices: Sequence[int], base: int
) -> dict[tuple[int, int], np.ndarray]:
    """Read every ``{source}_{target}.map`` (or ``.npy``) of ``folder``.

    Returns
    -------
    ``{(i, j): p2p_ij}``, ``p2p_ij`` int64 ``(n_i,)`` 0-based, mapping shape ``i`` (source)
    to shape ``j`` (target), indices into ``names``.

    Raises
    ------
    InputError
        Missing folder or no map file in it.
    MapError
        A file of the wrong length or with out-of-range indices (names the file).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"map folder not found: {folder}")
    files = map_files(folder, names)
    if not files:
        raise InputError(
            f"no map files named {{source}}_{{target}}.map or .npy for these shapes in {folder}"
        )
    index = {n: t for t, n in enumerate(names)}
    maps = {}
    for (s, t), path in files.items():
        i, j = index[s], index[t]
        maps[(i, j)] = read_p2p(path, base=base, n_source=n_vertices[i], n_target=n_vertices[j])
    return maps


def read_landmark_folder(
    folder: str | Path, names: Sequence[str], n_vertices: Sequence[int], base: int
) -> list[np.ndarray]:
    """Per shape the 0-based landmark ids of ``folder/{name}.vts`` (line ``l`` = landmark ``l``)."""
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(f"landmark folder not found: {folder}")
    out = []
    for name, n in zip(names, n_vertices, strict=True):
        path = folder / f"{name}.vts"
        if not path.is_file():
            raise InputError(f"landmark file of shape {name!r} not found: {path}")
        out.append(read_landmarks(path, base=base, n_vertices=n))
    counts = {len(lm) for lm in out}
    if len(counts) > 1:
        raise InputError(f"{folder}: landmark files differ in length ({sorted(counts)})")
    return out
