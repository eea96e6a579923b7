"""The ``czo`` command: synchronise a folder of meshes, export maps, draw pictures, add shapes.

Subcommands (``czo COMMAND --help`` for each; ``docs/cli.md`` for the whole story):

* ``czo sync MESH_DIR --out RESULT`` -- load every mesh of a folder, build the initial map
  network (map files, landmarks or automatic), refine it, write a result file
  (:mod:`czo.results`) and print a one-screen summary;
* ``czo export RESULT A B`` -- the dense map ``A -> B`` as a text or ``.npy`` file;
* ``czo show RESULT A B --png FILE`` -- colour-transfer picture; ``--curves --gt DIR`` for
  error curves against a dataset's ground truth;
* ``czo add RESULT NEW_MESH --maps ...`` -- add a shape through the limit shape
  (:mod:`czo.extend`);
* ``czo bench DATASET_DIR --init SET --out DIR`` -- methods side by side
  (:mod:`czo.benchmark`).

Map files follow ``docs/conventions.md``: ``{source}_{target}.map`` (or ``.npy``) is a
point-wise map ``source -> target``, one line per source vertex giving its target vertex.
Bad input ends the command with exit status 1 and one line ``czo: error: ...`` on stderr;
wrong usage with status 2.  The functions below the parser helpers are also what
:mod:`czo.demo` runs.
"""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from pathlib import Path

import numpy as np
from tqdm import tqdm

from . import __version__
from .baselines import EdgeMapsResult
from .benchmark import add_bench_arguments, bench_from_args
from .consistent import CZOResult
from .datasets.described import _parse_edge_path, load_dataset
from .extend import extend_result
from .geodesic import GeodesicSolver
from .initialization import DEFAULT_K, init_network
from .mapio import read_p2p, write_p2p
from .mesh import MESH_SUFFIXES, Mesh, load_mesh, mesh_hash
from .metrics import bijectivity_error, cumulative_curve, geodesic_error
from .network import MapNetwork, prepare_shapes
from .pipeline import (
    SYNC_METHODS,
    CachedMaps,
    CLIError,
    find_meshes,
    format_error,
    load_meshes,
    map_files,
    network_quality,
    parse_schedule,
    parse_topology,
    progress_bar,
    read_landmark_folder,
    read_map_folder,
    refine,
)
from .results import ResultMeta, file_sha256, read_result, save_result

__all__ = ["main", "build_parser"]

_GEODESIC_CACHE = 256 * 2**20  # bytes of distance fields kept per target in show --curves


def _check_out(path: Path) -> None:
    if not path.parent.is_dir():
        raise CLIError(f"output folder does not exist: {path.parent}")
    if path.is_dir():
        raise CLIError(f"--out {path} is a folder; give a file name such as result.npz")


def cmd_sync(args: argparse.Namespace) -> int:
    _check_out(Path(args.out))
    schedule = parse_schedule(args.k)
    if args.method not in SYNC_METHODS:
        raise CLIError(f"unknown method {args.method!r}; use one of {', '.join(SYNC_METHODS)}")
    if args.maps is not None and args.map_base is None:
        raise CLIError("--maps needs --map-base 0 or 1 (the index base of the map files)")
    if args.maps is not None and args.topology is not None:
        raise CLIError(
            "--topology applies to --landmarks and --auto; with --maps the edges are the map files"
        )
    if args.samples < 1:
        raise CLIError(f"--samples must be >= 1, got {args.samples}")
    if args.jobs is not None and args.jobs < 1:
        raise CLIError(f"--jobs must be >= 1, got {args.jobs}")
    with ThreadPoolExecutor(args.jobs) if args.jobs else nullcontext() as executor:
        return _sync(args, schedule, executor)


def _sync(
    args: argparse.Namespace,
    schedule: tuple[int, int, int],
    executor: ThreadPoolExecutor | None,
) -> int:
    out = Path(args.out)
    init = "maps" if args.maps else "landmarks" if args.landmarks else "auto"
    times: dict[str, float] = {}

    t0 = time.perf_counter()
    paths = find_meshes(args.mesh_dir)
    meshes = load_meshes(paths, progress_bar("meshes", len(paths), args.quiet))
    if len(meshes) < 2:
        raise CLIError(f"{args.mesh_dir}: a collection needs at least 2 meshes, found 1")
    names = [m.name for m in meshes]
    nv = [m.n_vertices for m in meshes]
    times["load"] = time.perf_counter() - t0

    # Input files and the network are checked before the bases, so bad input fails fast.
    t0 = time.perf_counter()
    maps = read_map_folder(args.maps, names, nv, args.map_base) if init == "maps" else None
    landmarks = (
        read_landmark_folder(args.landmarks, names, nv, args.landmark_base)
        if init == "landmarks"
        else None
    )
    network = MapNetwork.from_shapes(meshes, maps) if maps is not None else None
    if init != "auto":
        times["read"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    k_basis = schedule[1] if init == "maps" else max(schedule[1], DEFAULT_K)
    shapes = prepare_shapes(
        meshes,
        k_basis,
        n_samples=args.samples,
        laplacian=args.laplacian,
        cache=args.cache if args.cache else True,
        executor=executor,
        progress=progress_bar("bases", len(meshes), args.quiet),
    )
    times["bases"] = time.perf_counter() - t0

    if network is None:
        t0 = time.perf_counter()
        edges = parse_topology(args.topology or "complete", names, [s.basis for s in shapes])
        maps = init_network(
            meshes,
            [s.basis for s in shapes],
            edges,
            method=init,
            landmarks=landmarks,
            n_jobs=args.jobs,
        )
        times["init"] = time.perf_counter() - t0
        network = MapNetwork.from_shapes(shapes, maps)

    t0 = time.perf_counter()
    result = refine(args.method, shapes, network, schedule, executor=executor, quiet=args.quiet)
    times["refine"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    info = {
        "command": "czo " + " ".join(args.argv),
        "mesh_dir": str(Path(args.mesh_dir).resolve()),
        "init": init,
        "maps": str(Path(args.maps).resolve()) if args.maps else None,
        "map_base": args.map_base,
        "landmarks": str(Path(args.landmarks).resolve()) if args.landmarks else None,
        "topology": args.topology,
        "k_init": schedule[0],
        "k_final": schedule[1],
        "step": schedule[2],
        "samples": args.samples,
        "laplacian": args.laplacian,
    }
    meta = ResultMeta.from_meshes(meshes, paths, network.edges, method=args.method, info=info)
    save_result(result, out, meta)
    times["write"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    before = network_quality(meshes, network.edges, lambda i, j: network.maps[(i, j)])
    after = network_quality(meshes, network.edges, CachedMaps(result, args.jobs))
    times["metrics"] = time.perf_counter() - t0

    n_v = np.array(nv)
    shown = f"{names[0]} ... {names[-1]}" if len(names) > 2 else ", ".join(names)
    where = (
        f"map files in {args.maps}"
        if init == "maps"
        else f"{init} on {args.topology or 'complete'}"
    )
    k0, k1, st = schedule
    print(f"czo sync: {len(names)} shapes ({shown}), {n_v.min()}-{n_v.max()} vertices")
    print(f"network: {len(network.edges)} directed edges, initial maps: {where}")
    print(f"method: {args.method}, k {k0}:{k1}:{st}, {args.samples} samples, {args.laplacian}")
    print(f"{'':24s}{'input':>9s}{'output':>9s}")
    print(
        f"{'mean bijectivity error':24s}{format_error(before['bijectivity']):>9s}"
        f"{format_error(after['bijectivity']):>9s}   ({before['n_pairs']} pairs of opposite edges)"
    )
    print(
        f"{'mean 3-cycle error':24s}{format_error(before['cycle']):>9s}"
        f"{format_error(after['cycle']):>9s}"
        f"   ({before['n_cycles']} directed 3-cycles of edges)"
    )
    print("errors: Euclidean distance on unit-area shapes")
    print("time: " + " | ".join(f"{name} {t:.1f} s" for name, t in times.items()))
    if len(result.seconds) > 1:
        print("refine: " + ", ".join(f"{s} {t:.1f} s" for s, t in result.seconds.items()))
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB)")
    return 0


def _shape_index(names: Sequence[str], name: str) -> int:
    if name not in names:
        shown = ", ".join(names[:6]) + (" ..." if len(names) > 6 else "")
        raise CLIError(f"unknown shape {name!r}; the result holds {len(names)}: {shown}")
    return list(names).index(name)


def _map_of(result: CZOResult | EdgeMapsResult, i: int, j: int) -> np.ndarray:
    try:
        return result.p2p(i, j)
    except KeyError:
        raise CLIError(
            f"the result has no map {result.names[i]} -> {result.names[j]}: per-edge results "
            "(zoomout) only hold maps along the input edges"
        ) from None


def cmd_export(args: argparse.Namespace) -> int:
    result, meta = read_result(args.result)
    if args.all:
        if args.a is not None or not args.out:
            raise CLIError("export --all takes no shape names and needs --out DIR")
        fmt = args.format or "txt"
        folder = Path(args.out)
        folder.mkdir(parents=True, exist_ok=True)
        n = len(meta.names)
        pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
        suffix = ".npy" if fmt == "npy" else ".map"
        for i, j in progress_bar("export", len(pairs), args.quiet)(pairs):
            p2p = _map_of(result, i, j)
            write_p2p(folder / f"{meta.names[i]}_{meta.names[j]}{suffix}", p2p, base=args.base)
        print(f"wrote {len(pairs)} maps ({args.base}-based {fmt}) to {folder}")
        return 0
    if args.a is None or args.b is None:
        raise CLIError("export needs two shape names A B (or --all --out DIR)")
    i, j = _shape_index(meta.names, args.a), _shape_index(meta.names, args.b)
    fmt = args.format or ("npy" if args.out and args.out.endswith(".npy") else "txt")
    p2p = _map_of(result, i, j)
    if args.out is None:
        if fmt == "npy":
            raise CLIError("--format npy needs --out FILE")
        sys.stdout.write("".join(f"{v}\n" for v in (p2p + args.base).tolist()))
        return 0
    out = Path(args.out)
    _check_out(out)
    if fmt == "npy" and out.suffix != ".npy":
        raise CLIError(f"--format npy needs a .npy file name, got {out}")
    if fmt == "txt" and out.suffix == ".npy":
        raise CLIError(f"--format txt would write text to {out}; use another suffix")
    write_p2p(out, p2p, base=args.base)
    print(f"wrote {args.a} -> {args.b} ({len(p2p)} lines, {args.base}-based) to {out}")
    return 0


def _find_in(folder: Path, name: str) -> Path:
    for suffix in MESH_SUFFIXES:
        for cand in (folder / f"{name}{suffix}", folder / f"{name}{suffix.upper()}"):
            if cand.is_file():
                return cand
    raise CLIError(f"no mesh file for shape {name!r} in {folder}")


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


def cmd_show(args: argparse.Namespace) -> int:
    result, meta = read_result(args.result)
    png = Path(args.png)
    if args.curves:
        if args.gt is None:
            raise CLIError("show --curves needs --gt DATASET_DIR (a folder with dataset.toml)")
        return _show_curves(result, meta, args.gt, png)
    if args.a is None or args.b is None:
        raise CLIError("show needs two shape names A B (or --curves --gt DATASET_DIR)")
    from .plot import render_color_transfer  # matplotlib: imported only when drawing

    i, j = _shape_index(meta.names, args.a), _shape_index(meta.names, args.b)
    source = load_result_mesh(meta, i, args.mesh_dir)
    target = load_result_mesh(meta, j, args.mesh_dir)
    # Colours live on A and are pulled back to B through T_BA, so B shows where A maps.
    p2p_ba = _map_of(result, j, i)
    render_color_transfer(
        source, target, p2p_ba, png, titles=(f"{args.a} (source)", args.b), texture=args.texture
    )
    print(f"wrote {png}: colours of {args.a} carried to {args.b} by the map ({args.texture})")
    return 0


def _show_curves(result, meta: ResultMeta, gt_dir: str, png: Path) -> int:
    from .plot import plot_error_curves

    ds = load_dataset(gt_dir)
    if ds.gt_kind is None:
        raise CLIError(f"{gt_dir}: the dataset has no [ground_truth]")
    index = {n: t for t, n in enumerate(meta.names)}
    missing = [n for n in meta.names if n not in ds.shape_names]
    if missing:
        raise CLIError(f"{gt_dir}: dataset has no shape {missing[0]!r} of the result")
    if ds.pairs is not None:
        pairs = [(a, b) for a, b in ds.pairs if a in index and b in index]
    else:
        pairs = [
            (a, b)
            for a in meta.names
            for b in meta.names
            if a != b and ds.collection_of(a) == ds.collection_of(b)
        ]
    if not pairs:
        raise CLIError(f"{gt_dir}: no ground-truth pair between shapes of the result")
    meshes = {}
    for n in {s for p in pairs for s in p}:
        mesh = ds.load_mesh(n)
        if mesh_hash(mesh.vertices, mesh.faces) != meta.mesh_hashes[index[n]]:
            raise CLIError(f"{ds.mesh_path(n)}: mesh of shape {n!r} differs from the result's")
        meshes[n] = mesh
    errors = []
    # Pairs grouped by target: one solver per target keeps the distance fields from its
    # ground-truth points, which every pair into that target reuses.
    for b in sorted({b for _, b in pairs}):
        solver = GeodesicSolver(meshes[b], cache_bytes=_GEODESIC_CACHE)
        for a in [a for a, t in pairs if t == b]:
            ids_a, ids_b = ds.gt_correspondence(a, b)
            p2p = _map_of(result, index[a], index[b])
            errors.append(geodesic_error(meshes[b], p2p, ids_a, ids_b, solver))
    err = np.concatenate(errors)
    label = meta.method or "result"
    plot_error_curves(
        {label: cumulative_curve(err)},
        png,
        title=f"{ds.name}: {len(pairs)} pairs",
        mean_errors={label: float(err.mean())},
    )
    print(f"mean geodesic error {err.mean():.4f} on {len(pairs)} pairs; wrote {png}")
    return 0


def _add_maps(
    spec: Path, names: Sequence[str], new: Mesh, n_vertices: Sequence[int], base: int
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Maps ``new -> j`` and ``j -> new`` from a file or a folder of ``{source}_{target}`` files."""
    known = [*names, new.name]
    if spec.is_dir():
        files = map_files(spec, known)
    elif spec.is_file():
        readings = _parse_edge_path(spec.name, ("", "_", spec.suffix), True, dict.fromkeys(known))
        if len(readings) != 1:
            raise CLIError(
                f"{spec}: name the map file {new.name}_TARGET.map or SOURCE_{new.name}.map "
                "with TARGET / SOURCE a shape of the result"
            )
        files = {readings[0]: spec}
    else:
        raise CLIError(f"--maps: no such file or folder: {spec}")
    nv = [*n_vertices, new.n_vertices]
    index = {n: t for t, n in enumerate(known)}
    out_maps, in_maps = {}, {}
    for (s, t), path in files.items():
        if new.name not in (s, t):
            continue
        i, j = index[s], index[t]
        p2p = read_p2p(path, base=base, n_source=nv[i], n_target=nv[j])
        if s == new.name:
            out_maps[j] = p2p
        else:
            in_maps[i] = p2p
    if not out_maps and not in_maps:
        raise CLIError(f"--maps {spec}: no map between {new.name!r} and a shape of the result")
    return out_maps, in_maps


def cmd_add(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    result, meta = read_result(args.result)
    if not isinstance(result, CZOResult):
        raise CLIError(
            f"{args.result}: add needs a czo or czo-iso result (embeddings); this one holds "
            f"per-edge maps ({meta.method})"
        )
    out = Path(args.out or args.result)
    _check_out(out)
    new_path = Path(args.mesh)
    new = load_mesh(new_path, normalize=True)
    if new.name in meta.names:
        raise CLIError(f"shape {new.name!r} is already in {args.result}")
    out_maps, in_maps = _add_maps(Path(args.maps), meta.names, new, meta.n_vertices, args.map_base)
    info = meta.info
    k_final = result.cclb[0].shape[0]
    k_init, k_last, step = (
        parse_schedule(args.k)
        if args.k
        else (int(info.get("k_init", 20)), k_final, int(info.get("step", 5)))
    )
    if k_last != k_final:
        raise CLIError(f"--k must end at the collection's dimension {k_final}, got {args.k!r}")
    n_samples = int(info.get("samples", 1000))
    (shape,) = prepare_shapes(
        [new],
        k_final,
        n_samples=n_samples,
        laplacian=info.get("laplacian", "cotan"),
        cache=args.cache if args.cache else True,
    )
    extended = extend_result(
        result,
        shape,
        out_maps,
        in_maps,
        k_init=min(k_init, k_final),  # a collection synced at one k has k_init = K
        step=step,
        latent_fraction=float(result.params.get("latent_fraction", 0.9)),
        n_samples=n_samples,
        seed=int(result.params.get("seed", 0)),
    )
    t = len(meta.names)
    new_edges = [(t, j) for j in out_maps] + [(i, t) for i in in_maps]
    new_meta = meta.appended(new, new_path, new_edges)
    added = {"shape": new.name, "maps": str(Path(args.maps).resolve()), "map_base": args.map_base}
    new_meta.info["added"] = [*info.get("added", []), added]
    save_result(extended, out, new_meta)
    linked = sorted({meta.names[j] for j in [*out_maps, *in_maps]})
    n_maps = len(out_maps) + len(in_maps)
    print(
        f"czo add: {new.name} ({new.n_vertices} vertices) joined {t} shapes through the limit "
        f"shape, from {n_maps} map{'s' if n_maps > 1 else ''} with {', '.join(linked)}"
    )
    maps = CachedMaps(extended)
    linked_ids = sorted({*out_maps, *in_maps})
    bij_after = [bijectivity_error(new, maps(t, j), maps(j, t)).mean() for j in linked_ids]
    both = [j for j in linked_ids if j in out_maps and j in in_maps]
    bij_given = [bijectivity_error(new, out_maps[j], in_maps[j]).mean() for j in both]
    print(
        f"mean bijectivity error {new.name} <-> linked shapes: input "
        f"{format_error(float(np.mean(bij_given)) if bij_given else float('nan'))}, "
        f"output {format_error(float(np.mean(bij_after)))}"
    )
    print(f"time {time.perf_counter() - t_start:.1f} s; wrote {out}")
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    bench_from_args(args, say=lambda text: print(text, flush=True))
    return 0


# ---- parser -----------------------------------------------------------------------------

_EXAMPLES = """\
examples:
  czo sync meshes/ --maps init_maps/ --map-base 0 --out result.npz
  czo sync meshes/ --auto --topology knn:4 --method czo-iso --k 20:100:5 --out result.npz
  czo sync meshes/ --landmarks landmarks/ --landmark-base 0 --out result.npz
  czo export result.npz cat0 cat1 --out cat0_cat1.map --base 1
  czo export result.npz --all --out maps/
  czo show result.npz cat0 cat1 --png cat0_cat1.png --texture checker
  czo show result.npz --curves --gt my_dataset/ --png curves.png
  czo add result.npz new/cat11.off --maps new_maps/ --map-base 0 --out result2.npz
  czo bench my_dataset/ --init WKSini_direct --methods zoomout,czo-iso --out bench_out/

Map files: {source}_{target}.map, one line per vertex of the source giving its image on the
target (0- or 1-based, say which with --map-base), or a .npy integer array.
See docs/cli.md for every option and docs/results.md for the result file format.
"""


def build_parser() -> argparse.ArgumentParser:
    """The ``czo`` argument parser (subcommands sync, export, show, add)."""
    parser = argparse.ArgumentParser(
        prog="czo",
        description="Dense, cycle-consistent correspondences across a collection of 3-D\n"
        "triangle meshes (Consistent ZoomOut, Huang et al. SGP 2020).",
        epilog=_EXAMPLES,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--version", action="version", version=f"czo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)

    p = sub.add_parser(
        "sync",
        help="synchronise every mesh of a folder and write a result file",
        description="Load every OFF/OBJ/PLY mesh of MESH_DIR (sorted, area-normalised), build\n"
        "the initial map network, refine it and write RESULT.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="initial maps: --maps DIR (files {source}_{target}.map|.npy: one line per source\n"
        "vertex, its image on the target), --landmarks DIR (one {name}.vts per shape, line l =\n"
        "landmark l) or --auto (WKS descriptors, the default).",
    )
    p.add_argument("mesh_dir", metavar="MESH_DIR", help="folder of OFF/OBJ/PLY meshes")
    p.add_argument("--out", "-o", required=True, metavar="RESULT", help="result file (.npz)")
    init = p.add_mutually_exclusive_group()
    init.add_argument("--maps", metavar="DIR", help="folder of initial map files")
    init.add_argument("--landmarks", metavar="DIR", help="folder of {name}.vts landmark files")
    init.add_argument("--auto", action="store_true", help="automatic WKS initial maps (default)")
    p.add_argument("--map-base", type=int, choices=(0, 1), help="index base of the map files")
    p.add_argument(
        "--landmark-base", type=int, choices=(0, 1), default=0, help="base of landmark ids (0)"
    )
    p.add_argument(
        "--topology",
        metavar="complete|knn:K|FILE",
        help="edges for --landmarks/--auto: all pairs (default), K shape-DNA neighbours, or a "
        "file of 'A B' pairs (both directions)",
    )
    p.add_argument("--method", default="czo-iso", help="czo-iso (default), czo or zoomout")
    p.add_argument(
        "--k", default="20:100:5", metavar="K0:K1:STEP", help="dimension schedule (20:100:5)"
    )
    p.add_argument("--samples", type=int, default=1000, help="samples per shape (1000)")
    p.add_argument("--jobs", type=int, help="worker threads (default: all cores)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    p.add_argument("--cache", metavar="DIR", help="eigenbasis cache ($CZO_CACHE or ~/.cache/czo)")
    p.add_argument(
        "--laplacian", choices=("cotan", "robust"), default="cotan", help="Laplacian (cotan)"
    )
    p.set_defaults(func=cmd_sync)

    p = sub.add_parser(
        "export",
        help="write the dense map A -> B (or every map) to files",
        description="Write the dense map A -> B: line p is the vertex of B that vertex p of A "
        "maps to. Without --out the text goes to stdout.",
    )
    p.add_argument("result", metavar="RESULT", help="result file written by czo sync")
    p.add_argument("a", metavar="A", nargs="?", help="source shape name")
    p.add_argument("b", metavar="B", nargs="?", help="target shape name")
    p.add_argument("--all", action="store_true", help="every ordered pair, as DIR/{A}_{B}.map")
    p.add_argument("--format", choices=("txt", "npy"), help="txt (default) or npy")
    p.add_argument("--base", type=int, choices=(0, 1), default=0, help="index base written (0)")
    p.add_argument("--out", "-o", metavar="FILE|DIR", help="output file (folder with --all)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser(
        "show",
        help="picture of a map (colour transfer) or error curves",
        description="Render A (coloured) beside B coloured through the map, or with --curves "
        "the cumulative geodesic error curve against a dataset's ground truth.",
    )
    p.add_argument("result", metavar="RESULT", help="result file written by czo sync")
    p.add_argument("a", metavar="A", nargs="?", help="source shape (coloured)")
    p.add_argument("b", metavar="B", nargs="?", help="target shape")
    p.add_argument("--png", required=True, metavar="FILE", help="output picture")
    p.add_argument("--texture", choices=("color", "checker"), default="color")
    p.add_argument("--curves", action="store_true", help="error curves (needs --gt)")
    p.add_argument("--gt", metavar="DATASET_DIR", help="folder with a dataset.toml")
    p.add_argument("--mesh-dir", metavar="DIR", help="look for the meshes here instead")
    p.set_defaults(func=cmd_show)

    p = sub.add_parser(
        "add",
        help="add a shape to a synchronised collection without re-running it",
        description="Match NEW_MESH to the limit shape of RESULT from maps between it and "
        "some shapes of the collection, and write the result with it appended.",
    )
    p.add_argument("result", metavar="RESULT", help="result file written by czo sync")
    p.add_argument("mesh", metavar="NEW_MESH", help="OFF/OBJ/PLY file; shape name = file stem")
    p.add_argument(
        "--maps",
        required=True,
        metavar="FILE_OR_DIR",
        help="{new}_{j}.map and/or {j}_{new}.map files (a folder, or one file)",
    )
    p.add_argument("--map-base", type=int, choices=(0, 1), default=0, help="map index base (0)")
    p.add_argument("--out", "-o", metavar="RESULT2", help="output result (default: RESULT)")
    p.add_argument(
        "--k", metavar="K0:K:STEP", help="schedule ending at the result's K (default: its own)"
    )
    p.add_argument("--cache", metavar="DIR", help="eigenbasis cache")
    p.set_defaults(func=cmd_add)

    p = sub.add_parser(
        "bench",
        help="compare refinement methods on a dataset with ground truth",
        description="Run methods side by side on a dataset folder (dataset.toml) and write\n"
        "results.json, results.md and error curves (czo.benchmark).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(p)
    p.set_defaults(func=cmd_bench)
    return parser


def _close_bars() -> None:
    # A bar left open by the failed step would share its line with the error message.
    for bar in list(getattr(tqdm, "_instances", ())):
        bar.close()


def _warn_line(message, category, filename, lineno, file=None, line=None) -> None:
    print(f"czo: warning: {message}", file=sys.stderr)


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``czo`` with ``argv`` (default ``sys.argv[1:]``); return the exit status.

    0 on success, 1 on bad input (one line ``czo: error: ...`` on stderr), 2 on wrong usage.
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # --help, --version and usage errors
        return int(exc.code or 0)
    args.argv = argv
    with warnings.catch_warnings():
        warnings.showwarning = _warn_line
        try:
            return args.func(args)
        except (ValueError, OSError) as exc:
            # ValueError covers MeshError, MapError, NetworkError, ResultError, DatasetError.
            _close_bars()
            print(f"czo: error: {exc}", file=sys.stderr)
            return 1
        except KeyboardInterrupt:
            _close_bars()
            print("czo: interrupted", file=sys.stderr)
            return 130


if __name__ == "__main__":
    raise SystemExit(main())
