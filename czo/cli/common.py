"""What the sub-commands share: the CLI error, option parsers, output checks, progress bars,
looking up shapes and maps of a result, and reloading a result's meshes."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable, Iterable, Sequence
from pathlib import Path

import numpy as np
from tqdm import tqdm

from czo.errors import CZOError, NetworkError
from czo.geometry.mesh import Mesh, mesh_hash
from czo.initial_maps.hypotheses import DEFAULT_HYPOTHESES, check_hypotheses
from czo.io.atomic import unwritable_reason
from czo.io.folders import find_meshes, unique_stems
from czo.io.meshes import MESH_SUFFIXES, load_mesh
from czo.io.results import FORMAT_NAME, ResultMeta, file_sha256
from czo.maps.result import MapResult
from czo.maps.topology import complete_graph, component_labels, edges_from_list, knn_graph


class CLIError(CZOError):
    """Bad command-line input (an option value, a missing file); printed as one line."""


def progress_bar(desc: str, total: int, quiet: bool) -> Callable[[Iterable], Iterable]:
    """A ``progress(iterable)`` wrapper drawing a tqdm bar on stderr (nothing if ``quiet``)."""

    def wrap(items: Iterable) -> Iterable:
        # disable=None: no bar when stderr is not a terminal (logs, pipes, tests).
        disable = True if quiet else None
        return tqdm(items, total=total, desc=desc, file=sys.stderr, disable=disable, leave=False)

    return wrap


MIN_K_FINAL = 3
"""Least final dimension of ``--k``: the spectral method choice and the quality estimate
need two eigenvalues above the constant eigenfunction's 0."""


def parse_schedule(text: str) -> tuple[int, int, int]:
    """``"20:100:5"`` -> ``(k_init, k_final, step)``; ``"100"`` is a single dimension
    (``K_FINAL`` at least :data:`MIN_K_FINAL`)."""
    try:
        parts = [int(p) for p in text.split(":")]
    except ValueError:
        raise CLIError(f"--k must be K_INIT:K_FINAL:STEP (e.g. 20:100:5), got {text!r}") from None
    if len(parts) == 1:
        parts = [parts[0], parts[0], 1]
    if len(parts) != 3 or not (1 <= parts[0] <= parts[1]) or parts[2] < 1:
        raise CLIError(f"--k must be K_INIT:K_FINAL:STEP with 1 <= K_INIT <= K_FINAL, got {text!r}")
    if parts[1] < MIN_K_FINAL:
        # The constant eigenfunction and one more are not a spectrum: the method choice and
        # the quality estimate (WKS) need two non-zero eigenvalues.
        raise CLIError(f"--k {text}: K_FINAL must be at least {MIN_K_FINAL}, got {parts[1]}")
    return parts[0], parts[1], parts[2]


def add_hypotheses_option(parser: argparse.ArgumentParser) -> None:
    """``--hypotheses``: the candidate maps per edge of the automatic initial maps."""
    parser.add_argument(
        "--hypotheses",
        default=",".join(DEFAULT_HYPOTHESES),
        metavar="H,H",
        help="automatic maps: candidates per edge the network chooses from, among "
        "fmap,transpose,extremities,rigid (default fmap,transpose,extremities; 'fmap': one "
        "map per edge, no choice)",
    )


def parse_hypotheses(text: str) -> tuple[str, ...]:
    """``--hypotheses`` checked (:func:`czo.initial_maps.hypotheses.check_hypotheses`)."""
    try:
        return check_hypotheses(text)
    except ValueError as exc:
        raise CLIError(f"--hypotheses: {exc}") from None


def parse_topology(spec: str, names: Sequence[str], bases: Sequence) -> list[tuple[int, int]]:
    """Edges of ``complete``, ``knn:K`` (shape-DNA neighbours) or a pairs file ``A B`` per line.

    A pairs file asks for maps in both directions of every listed pair, and must connect
    every shape; only ``knn:K`` uses ``bases``, so the others can be parsed before them.
    """
    if spec == "complete":
        return complete_graph(len(names))
    if spec.startswith("knn:"):
        try:
            k = int(spec[4:])
        except ValueError:
            raise CLIError(f"--topology knn:K needs an integer K, got {spec!r}") from None
        if k < 1:
            raise CLIError(f"--topology knn:K needs K >= 1, got {spec!r}")
        return knn_graph(list(bases), k)
    path = Path(spec)
    if not path.is_file():
        raise CLIError(f"--topology must be complete, knn:K or a pairs file; no file {spec!r}")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise CLIError(f"{path}: not a UTF-8 text file of shape pairs ({exc.reason})") from None
    pairs = []
    for t, line in enumerate(text.splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 2:
            raise CLIError(f"{path}: line {t}: expected two shape names, got {line!r}")
        pairs.append((fields[0], fields[1]))
    if not pairs:
        raise CLIError(f"{path}: no shape pairs (one 'A B' per line)")
    try:
        edges = edges_from_list(pairs, names, symmetric=True)
    except NetworkError as exc:
        raise CLIError(f"{path}: {exc}") from None
    labels = component_labels(len(names), edges)
    lone = [n for n, c in zip(names, labels, strict=True) if c != labels[0]]
    if lone:
        raise CLIError(
            f"{path}: the pairs do not connect the shapes; not reachable from {names[0]}: "
            f"{', '.join(lone[:5])}" + (" ..." if len(lone) > 5 else "")
        )
    return edges


def format_error(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.4f}"


def is_result_file(path: Path) -> bool:
    """Whether ``path`` is a readable ``.npz`` archive carrying the czo result marker."""
    try:
        with np.load(path, allow_pickle=False) as z:
            return "format" in z.files and str(z["format"][()]) == FORMAT_NAME
    except Exception:  # any unreadable file is "not a czo result"
        return False


def check_out(path: Path, kind: str = "result") -> None:
    """Refuse, before any work, an output file that cannot or must not be written.

    Parameters
    ----------
    path : the output file (``--out``).
    kind : ``"result"``: an existing file is replaced only if it is a czo result (so no
        input mesh, map or other file is ever overwritten); ``"map"``: an existing czo
        result or mesh file is never replaced.

    Raises
    ------
    CLIError
        A folder, a pipe or device, a missing or read-only output folder, a read-only file,
        or a file that must not be replaced; the message names the path.
    """
    _refuse_non_file(path, "--out", "result.npz")
    reason = unwritable_reason(path.parent)
    if reason is not None:
        raise CLIError(f"--out {path}: the output folder {path.parent} {reason}")
    if not (path.exists() or path.is_symlink()):
        return
    if kind == "result" and not is_result_file(path):
        raise CLIError(
            f"--out {path} exists and is not a czo result: refusing to replace it "
            "(an input file?); choose another name"
        )
    if kind == "map" and (is_result_file(path) or path.suffix.lower() in MESH_SUFFIXES):
        what = "a mesh file" if path.suffix.lower() in MESH_SUFFIXES else "a czo result"
        raise CLIError(f"--out {path} is {what}: refusing to write a map over it")
    _refuse_read_only(path, "--out")


def _refuse_non_file(path: Path, option: str, example: str) -> None:
    """Refuse an output path that is a folder, a pipe or a device."""
    if path.is_dir():
        raise CLIError(f"{option} {path} is a folder; give a file name such as {example}")
    if path.exists() and not path.is_file():
        # Reading a pipe to see what it holds would wait for a writer forever.
        raise CLIError(f"{option} {path} is not a regular file (a pipe or a device?)")


def _refuse_read_only(path: Path, option: str) -> None:
    """Refuse to replace an existing read-only output file."""
    if path.exists() and (not path.stat().st_mode & 0o222 or not os.access(path, os.W_OK)):
        raise CLIError(f"{option} {path} is read-only: refusing to replace it")


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def check_png_out(path: Path) -> None:
    """Refuse, before any work, a picture (``--png``) that cannot or must not be written.

    Its folder is created if missing (:func:`czo.viz.plot.render_meshes`), so the nearest
    existing folder above it must be writable; an existing file is replaced only if it is a
    PNG picture, so no input mesh, map, result or other file is ever overwritten.

    Raises
    ------
    CLIError
        A folder, a pipe or device, an unwritable folder, a read-only file or a file that
        is not a PNG picture; the message names the path.
    """
    _refuse_non_file(path, "--png", "map.png")
    existing = path.parent
    while not (existing.exists() or existing == existing.parent):
        existing = existing.parent
    reason = unwritable_reason(existing)
    if reason is not None:
        raise CLIError(f"--png {path}: the folder {existing} {reason}")
    if not (path.exists() or path.is_symlink()):
        return
    try:
        with path.open("rb") as fh:
            is_png = fh.read(len(PNG_SIGNATURE)) == PNG_SIGNATURE
    except OSError:
        is_png = False
    if not is_png:
        raise CLIError(
            f"--png {path} exists and is not a PNG picture: refusing to replace it "
            "(an input file?); choose another name"
        )
    _refuse_read_only(path, "--png")


def check_out_folder(folder: Path) -> None:
    """Refuse, before any work, an output folder (created if missing) that cannot be written."""
    if folder.exists() and not folder.is_dir():
        raise CLIError(f"--out {folder} is a file, not a folder")
    existing = folder
    while not existing.exists():
        existing = existing.parent
    reason = unwritable_reason(existing)
    if reason is not None:
        raise CLIError(f"--out {folder}: the folder {existing} {reason}")


def shape_position(names: Sequence[str], name: str) -> int:
    if name not in names:
        shown = ", ".join(names[:6]) + (" ..." if len(names) > 6 else "")
        raise CLIError(f"unknown shape {name!r}; the result holds {len(names)}: {shown}")
    return list(names).index(name)


def map_of(result: MapResult, i: int, j: int) -> np.ndarray:
    try:
        return result.p2p(i, j)
    except KeyError:
        raise CLIError(
            f"the result has no map {result.names[i]} -> {result.names[j]}: per-edge results "
            "(zoomout) only hold maps along the input edges"
        ) from None


def _find_in(folder: Path, name: str) -> Path:
    path = unique_stems(find_meshes(folder)).get(name)
    if path is None:
        raise CLIError(f"no mesh file for shape {name!r} in {folder}")
    return path


def load_result_mesh(meta: ResultMeta, i: int, mesh_dir: str | Path | None = None) -> Mesh:
    """Reload shape ``i`` of a result from its stored path (or ``mesh_dir``), checking its hash.

    Raises
    ------
    CLIError
        Missing file, or a mesh that differs from the one the result was computed on.
    """
    name = meta.names[i]
    path = _find_in(Path(mesh_dir), name) if mesh_dir else Path(meta.source_paths[i])
    if not meta.source_paths[i] and not mesh_dir:
        raise CLIError(f"the result stores no mesh file for shape {name!r}; pass --mesh-dir")
    if not path.is_file():
        raise CLIError(f"mesh file of shape {name!r} not found: {path} (moved? pass --mesh-dir)")
    mesh = load_mesh(path, name=name, normalize=True)
    same_file = meta.file_hashes[i] and file_sha256(path) == meta.file_hashes[i]
    if not same_file and mesh_hash(mesh.vertices, mesh.faces) != meta.mesh_hashes[i]:
        raise CLIError(
            f"{path}: mesh of shape {name!r} changed since the result was computed "
            "(its hash differs); re-run czo sync"
        )
    return mesh
