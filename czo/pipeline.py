"""The steps of ``czo sync`` as functions: find and load meshes, read map and landmark
folders, build the network, refine, and measure the output network.

:mod:`czo.cli` parses arguments and prints; :mod:`czo.demo` runs the same steps.
Bad input raises :class:`CLIError` (a ``ValueError``) naming the file, shape or edge.
"""

from __future__ import annotations

import sys
import warnings
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .baselines import EdgeMapsResult
from .consistent import CZOResult
from .datasets.described import _parse_edge_path
from .mapio import read_landmarks, read_p2p
from .mesh import MESH_SUFFIXES, Mesh, load_mesh
from .methods import METHODS, make_method
from .metrics import bijectivity_error, cycle_error
from .network import MapNetwork, NetworkError, Shape
from .topology import complete_graph, edges_from_list, knn_graph
from .voting import three_cycles
from .zoomout import dimension_schedule

__all__ = [
    "SYNC_METHODS",
    "MAP_SUFFIXES",
    "CLIError",
    "progress_bar",
    "find_meshes",
    "load_meshes",
    "map_files",
    "read_map_folder",
    "read_landmark_folder",
    "parse_schedule",
    "parse_topology",
    "refine",
    "CachedMaps",
    "network_quality",
    "format_error",
]


SYNC_METHODS = ("czo-iso", "czo", "zoomout")
MAP_SUFFIXES = (".map", ".npy")
_MAX_CYCLES = 20  # 3-cycles evaluated by the summary


class CLIError(ValueError):
    """Bad command-line input (an option value, a missing file); printed as one line."""


# ---- reading a folder -------------------------------------------------------------------


def progress_bar(desc: str, total: int, quiet: bool) -> Callable[[Iterable], Iterable]:
    """A ``progress(iterable)`` wrapper drawing a tqdm bar on stderr (nothing if ``quiet``)."""

    def wrap(items: Iterable) -> Iterable:
        # disable=None: no bar when stderr is not a terminal (logs, pipes, tests).
        disable = True if quiet else None
        return tqdm(items, total=total, desc=desc, file=sys.stderr, disable=disable, leave=False)

    return wrap


def find_meshes(folder: str | Path) -> list[Path]:
    """The OFF/OBJ/PLY files of ``folder``, sorted by name; shape name = file stem.

    Raises
    ------
    CLIError
        Missing folder, no mesh in it, or two files with the same stem.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CLIError(f"mesh folder not found: {folder}")
    paths = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)
    if not paths:
        raise CLIError(f"no OFF, OBJ or PLY mesh in {folder}")
    seen: dict[str, Path] = {}
    for p in paths:
        if p.stem in seen:
            raise CLIError(f"two meshes named {p.stem!r}: {seen[p.stem]} and {p}")
        seen[p.stem] = p
    return paths


def load_meshes(
    paths: Sequence[Path], progress: Callable[[Iterable], Iterable] | None = None
) -> list[Mesh]:
    """Load and area-normalise every mesh (:func:`czo.mesh.load_mesh`, ``MeshError`` names it)."""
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
            raise CLIError(
                f"{path}: ambiguous file name, reads as " + " or ".join(map(str, readings))
            )
        edge = readings[0]
        if edge[0] == edge[1]:
            raise CLIError(f"{path}: maps shape {edge[0]!r} to itself")
        if edge in found:
            raise CLIError(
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
    CLIError
        Missing folder or no map file in it.
    MapError
        A file of the wrong length or with out-of-range indices (names the file).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise CLIError(f"map folder not found: {folder}")
    files = map_files(folder, names)
    if not files:
        raise CLIError(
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
        raise CLIError(f"landmark folder not found: {folder}")
    out = []
    for name, n in zip(names, n_vertices, strict=True):
        path = folder / f"{name}.vts"
        if not path.is_file():
            raise CLIError(f"landmark file of shape {name!r} not found: {path}")
        out.append(read_landmarks(path, base=base, n_vertices=n))
    counts = {len(lm) for lm in out}
    if len(counts) > 1:
        raise CLIError(f"{folder}: landmark files differ in length ({sorted(counts)})")
    return out


# ---- option values ----------------------------------------------------------------------


def parse_schedule(text: str) -> tuple[int, int, int]:
    """``"20:100:5"`` -> ``(k_init, k_final, step)``; ``"100"`` is a single dimension."""
    try:
        parts = [int(p) for p in text.split(":")]
    except ValueError:
        raise CLIError(f"--k must be K_INIT:K_FINAL:STEP (e.g. 20:100:5), got {text!r}") from None
    if len(parts) == 1:
        parts = [parts[0], parts[0], 1]
    if len(parts) != 3 or not (1 <= parts[0] <= parts[1]) or parts[2] < 1:
        raise CLIError(f"--k must be K_INIT:K_FINAL:STEP with 1 <= K_INIT <= K_FINAL, got {text!r}")
    return parts[0], parts[1], parts[2]


def parse_topology(spec: str, names: Sequence[str], bases: Sequence) -> list[tuple[int, int]]:
    """Edges of ``complete``, ``knn:K`` (shape-DNA neighbours) or a pairs file ``A B`` per line.

    A pairs file asks for maps in both directions of every listed pair.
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
    pairs = []
    for t, line in enumerate(path.read_text(encoding="utf-8").splitlines(), start=1):
        fields = line.split()
        if not fields:
            continue
        if len(fields) != 2:
            raise CLIError(f"{path}: line {t}: expected two shape names, got {line!r}")
        pairs.append((fields[0], fields[1]))
    try:
        return edges_from_list(pairs, names, symmetric=True)
    except NetworkError as exc:
        raise CLIError(f"{path}: {exc}") from None


# ---- running and measuring --------------------------------------------------------------


def refine(
    method: str,
    shapes: Sequence[Shape],
    network: MapNetwork,
    schedule: tuple[int, int, int],
    *,
    executor: ThreadPoolExecutor | None = None,
    quiet: bool = True,
) -> CZOResult | EdgeMapsResult:
    """Refine ``network`` with ``method`` (``czo-iso``, ``czo`` or ``zoomout``).

    Returns a :class:`CZOResult` (CZO variants) or an :class:`EdgeMapsResult` (ZoomOut).
    """
    if method not in SYNC_METHODS:
        raise CLIError(f"unknown method {method!r}; use one of {', '.join(SYNC_METHODS)}")
    k_init, k_final, step = schedule
    params = {"k_init": k_init, "k_final": k_final, "step": step, "executor": executor}
    if "progress" in METHODS[method].accepted():
        n_dims = len(dimension_schedule(k_init, k_final, step))
        params["progress"] = progress_bar(method, n_dims, quiet)
    return make_method(method, **params).fit(shapes, network)


class CachedMaps:
    """``maps(i, j)``: the dense map ``S_i -> S_j`` of a result, computed once per pair.

    A CZO map costs a nearest-neighbour search over the embeddings, so the summary, the
    metrics and the exports share one cache.
    """

    def __init__(self, result: CZOResult | EdgeMapsResult, n_jobs: int | None = None) -> None:
        self.result, self.n_jobs, self.cache = result, n_jobs, {}

    def __call__(self, i: int, j: int) -> np.ndarray:
        if (i, j) not in self.cache:
            r = self.result
            self.cache[(i, j)] = (
                r.p2p(i, j, n_jobs=self.n_jobs) if isinstance(r, CZOResult) else r.p2p(i, j)
            )
        return self.cache[(i, j)]


def network_quality(
    meshes: Sequence[Mesh],
    edges: Sequence[tuple[int, int]],
    p2p: Callable[[int, int], np.ndarray],
    *,
    max_cycles: int = _MAX_CYCLES,
    seed: int = 0,
) -> dict[str, float | int]:
    """Mean bijectivity and 3-cycle errors of maps on a network's edges (:mod:`czo.metrics`).

    Parameters
    ----------
    meshes : the shapes (area-normalised, so errors are in units of ``sqrt(area)``).
    edges : directed edges ``(i, j)``; bijectivity is measured on pairs with both
        directions, 3-cycle consistency on up to ``max_cycles`` directed cycles
        ``a -> b -> c -> a`` of edges (a seeded sample).
    p2p : ``p2p(i, j)`` returns the map ``S_i -> S_j``, int ``(n_i,)``.

    Returns
    -------
    ``{"bijectivity", "n_pairs", "cycle", "n_cycles"}``; a mean is NaN when there is
    nothing to measure.
    """
    edge_set = set(edges)
    pairs = sorted((i, j) for i, j in edge_set if i < j and (j, i) in edge_set)
    bij = [bijectivity_error(meshes[i], p2p(i, j), p2p(j, i)).mean() for i, j in pairs]
    cycles = three_cycles(sorted(edge_set))
    if len(cycles) > max_cycles:
        pick = np.random.default_rng(seed).choice(len(cycles), max_cycles, replace=False)
        cycles = cycles[np.sort(pick)]
    cyc = [cycle_error(meshes[a], [p2p(a, b), p2p(b, c), p2p(c, a)]).mean() for a, b, c in cycles]
    return {
        "bijectivity": float(np.mean(bij)) if bij else float("nan"),
        "n_pairs": len(pairs),
        "cycle": float(np.mean(cyc)) if cyc else float("nan"),
        "n_cycles": len(cycles),
    }


def format_error(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{x:.4f}"


# ---- commands ---------------------------------------------------------------------------
