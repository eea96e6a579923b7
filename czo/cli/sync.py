"""``czo sync``: load a folder of meshes, build and refine the map network, write the result
file and print a summary of the input and output networks."""

from __future__ import annotations

import argparse
import warnings
from collections.abc import Iterator
from concurrent.futures import Executor, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager, nullcontext
from pathlib import Path
from typing import Any

import numpy as np

from czo.cli.common import (
    CLIError,
    add_hypotheses_option,
    check_out,
    format_error,
    parse_hypotheses,
    parse_schedule,
    parse_topology,
    progress_bar,
)
from czo.evaluation.quality import (
    input_map_quality,
    network_map_quality,
    network_probes,
    summary_lines,
)
from czo.evaluation.summary import SUMMARY_VERTICES, network_consistency
from czo.geometry.shape import prepare_shapes
from czo.initial_maps.features import DEFAULT_K
from czo.initial_maps.network import automatic_init, init_network
from czo.io.folders import find_meshes, load_meshes, read_landmark_folder, read_map_folder
from czo.io.results import ResultMeta, save_result
from czo.maps.network import MapNetwork
from czo.maps.result import InputMaps
from czo.methods import SYNC_METHODS, refine
from czo.sync.choice import MethodChoice
from czo.sync.zoomout import dimension_schedule
from czo.timing import Stopwatch


def cmd_sync(args: argparse.Namespace) -> int:
    check_out(Path(args.out))
    schedule = parse_schedule(args.k)
    if args.method not in SYNC_METHODS:
        raise CLIError(f"unknown method {args.method!r}; use one of {', '.join(SYNC_METHODS)}")
    if args.maps is not None and args.auto:
        raise CLIError("--maps and --auto exclude each other (--auto combines with --landmarks)")
    if args.maps is not None and args.map_base is None:
        raise CLIError("--maps needs --map-base 0 or 1 (the index base of the map files)")
    if args.maps is not None and args.topology is not None:
        raise CLIError(
            "--topology applies to --landmarks and --auto; with --maps the edges are the map files"
        )
    if args.samples < schedule[1]:
        raise CLIError(
            f"--samples {args.samples} is fewer than the final dimension {schedule[1]} of --k: "
            f"each shape needs at least {schedule[1]} samples to determine its "
            f"{schedule[1]} eigenfunctions (default 1000)"
        )
    for option, folder in (("--maps", args.maps), ("--landmarks", args.landmarks)):
        if folder is not None and not Path(folder).is_dir():
            raise CLIError(f"{option}: folder not found: {folder}")
    args.hypotheses = parse_hypotheses(args.hypotheses)
    if args.jobs is not None and args.jobs < 1:
        raise CLIError(f"--jobs must be >= 1, got {args.jobs}")
    if args.scheduler is not None:
        if args.jobs is not None:
            raise CLIError("--jobs sets a local thread pool: not with --scheduler")
        with _dask_client(args.scheduler) as client:
            return _sync(args, schedule, client)
    with ThreadPoolExecutor(args.jobs) if args.jobs else nullcontext() as executor:
        return _sync(args, schedule, executor)


@contextmanager
def _dask_client(scheduler: str) -> Iterator[Any]:
    """:func:`czo.cluster.dask_client`, with a missing Dask, a bad ``local:N`` or an
    unreachable scheduler reported as a :class:`CLIError`."""
    from czo.cluster import dask_client

    with ExitStack() as stack:
        try:
            client = stack.enter_context(dask_client(scheduler))
        except (ImportError, ValueError, OSError) as exc:
            raise CLIError(f"--scheduler {scheduler}: {exc}") from None
        yield client


def _sync(
    args: argparse.Namespace,
    schedule: tuple[int, int, int],
    executor: Executor | Any | None,
) -> int:
    out = Path(args.out)
    init = "maps" if args.maps else "landmarks" if args.landmarks else "auto"
    watch = Stopwatch()
    paths = find_meshes(args.mesh_dir)
    meshes = load_meshes(paths, progress_bar("meshes", len(paths), args.quiet))
    if len(meshes) < 2:
        raise CLIError(f"{args.mesh_dir}: a collection needs at least 2 meshes, found 1")
    names = [m.name for m in meshes]
    nv = [m.n_vertices for m in meshes]
    watch.lap("load")

    # Input files and the network are checked before the bases, so bad input fails fast.
    maps = read_map_folder(args.maps, meshes, args.map_base) if init == "maps" else None
    landmarks = (
        read_landmark_folder(args.landmarks, names, nv, args.landmark_base, missing_ok=args.auto)
        if init == "landmarks"
        else None
    )
    # Landmarks on some shapes only: automatic maps for the others, chosen by the network
    # with the landmark maps fixed (czo.initial_maps.network.automatic_init).
    partial = landmarks is not None and any(lm is None for lm in landmarks)
    network = MapNetwork.from_shapes(meshes, maps) if maps is not None else None
    # The topology too, unless it needs the bases (knn:K).
    topology = args.topology or "complete"
    edges = (
        parse_topology(topology, names, ())
        if network is None and not topology.startswith("knn:")
        else None
    )
    if init != "auto":
        watch.lap("read")

    k_basis = schedule[1] if init == "maps" else max(schedule[1], DEFAULT_K)
    small = [t for t, m in enumerate(meshes) if m.n_vertices <= k_basis + 1]
    if small and k_basis > schedule[1]:
        # Not the --k the user gave: say what needs the larger basis.
        raise CLIError(
            f"{paths[small[0]]}: {nv[small[0]]} vertices, too few for the {k_basis} "
            f"eigenpairs of the --{init} initial maps (they need more than {k_basis + 1} "
            "vertices); give maps with --maps"
        )
    shapes = prepare_shapes(
        meshes,
        k_basis,
        n_samples=args.samples,
        laplacian=args.laplacian,
        cache=args.cache if args.cache else True,
        executor=executor,
        progress=progress_bar("bases", len(meshes), args.quiet),
    )
    watch.lap("bases")

    bases = [s.basis for s in shapes]
    auto = None
    if network is None:
        if edges is None:
            edges = parse_topology(topology, names, bases)
        if init == "auto" or partial:
            auto = automatic_init(
                meshes,
                bases,
                edges,
                executor=executor,
                hypotheses=args.hypotheses,
                landmarks=landmarks if partial else None,
            )
            maps = auto.maps
        else:
            maps = init_network(
                meshes, bases, edges, method=init, landmarks=landmarks, executor=executor
            )
        if partial and not auto.fixed:
            marked = [nm for nm, lm in zip(names, landmarks, strict=True) if lm is not None]
            warnings.warn(
                f"--landmarks: no edge joins two shapes with landmark files ({len(marked)} of "
                f"{len(names)}: {', '.join(marked[:5])}); every initial map is automatic",
                stacklevel=1,
            )
        # Landmark maps among automatic ones are trusted by the consistency voting.
        trusted = auto.fixed if partial else ()
        network = MapNetwork.from_shapes(shapes, maps, trusted=trusted)
        watch.lap("init")

    n_dims = len(dimension_schedule(*schedule))
    bar = progress_bar(args.method, n_dims, args.quiet)
    result = refine(args.method, shapes, network, schedule, executor=executor, progress=bar)
    watch.lap("refine")
    choice = result.params.get("method_choice")
    method = choice["method"] if choice else args.method

    # Ground-truth-free quality of the refined maps on the input edges, and of the input
    # maps against them.
    probes = network_probes(meshes, bases, range(len(meshes)), executor)
    quality_out = network_map_quality(
        meshes, bases, network.edges, result, probes=probes, n_jobs=args.jobs
    )
    quality_in = input_map_quality(
        meshes,
        bases,
        InputMaps.from_network(network),
        result,
        quality_out,
        probes=probes,
        n_jobs=args.jobs,
    )
    watch.lap("quality")

    info = {
        "command": "czo " + " ".join(args.argv),
        "mesh_dir": str(Path(args.mesh_dir).resolve()),
        "init": "landmarks+auto" if partial else init,
        "maps": str(Path(args.maps).resolve()) if args.maps else None,
        "map_base": args.map_base,
        "landmarks": str(Path(args.landmarks).resolve()) if args.landmarks else None,
        "topology": args.topology,
        "k_init": schedule[0],
        "k_final": schedule[1],
        "step": schedule[2],
        "samples": args.samples,
        "laplacian": args.laplacian,
        "method": args.method,
        "method_choice": choice,
    }
    if auto is not None:
        info["auto_hypotheses"] = auto.chosen_counts()
        info["auto_overruled"] = len(auto.overruled)
        info["auto_extremities_labelled"] = len(auto.extremities)
        info["trusted_edges"] = len(network.trusted)
    meta = ResultMeta.from_meshes(
        meshes, paths, network.edges, method=method, info=info, quality=quality_out
    )
    save_result(result, out, meta)
    watch.lap("write")

    quality = network_consistency(
        {"input": InputMaps.from_network(network), "output": result},
        meshes,
        network.edges,
        n_jobs=args.jobs,
    )
    before, after = quality["input"], quality["output"]
    watch.lap("metrics")

    n_v = np.array(nv)
    shown = f"{names[0]} ... {names[-1]}" if len(names) > 2 else ", ".join(names)
    if init == "maps":
        where = f"map files in {args.maps}"
    elif partial:
        n_marked = sum(lm is not None for lm in landmarks)
        where = (
            f"landmarks on {n_marked} of {len(names)} shapes, auto on the other edges, "
            f"on {args.topology or 'complete'}"
        )
    else:
        where = f"{init} on {args.topology or 'complete'}"
    k0, k1, st = schedule
    print(f"czo sync: {len(names)} shapes ({shown}), {n_v.min()}-{n_v.max()} vertices")
    print(f"network: {len(network.edges)} directed edges, initial maps: {where}")
    chosen = f"auto -> {method}" if choice else method
    print(f"method: {chosen}, k {k0}:{k1}:{st}, {args.samples} samples, {args.laplacian}")
    if choice:
        print(f"  chosen by {MethodChoice(**choice).reason}")
    params = result.params
    if params.get("selection_bijectivity"):
        scores = ", ".join(
            f"{t} {format_error(v)}" for t, v in params["selection_bijectivity"].items()
        )
        print(
            f"  latent truncation: {params['selected_truncation']}, the more bijective "
            f"between the samples ({scores})"
        )
    elif "selected_truncation" in params:
        print(
            f"  latent truncation: {params['selected_truncation']} (more than "
            f"{params['select_max_shapes']} shapes: the readings were not compared)"
        )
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
    for line in summary_lines(quality_in, quality_out, names, out):
        print(line)
    if auto is not None:
        counts = ", ".join(f"{k} {v}" for k, v in auto.chosen_counts().items())
        print(
            f"automatic maps: hypotheses chosen {counts}; the network overruled "
            f"{len(auto.overruled)} edges' own best; extremities labelled on "
            f"{len(auto.extremities)} of {len(meshes)} shapes"
        )
    print(
        "errors: Euclidean distance on unit-area shapes, at up to "
        f"{SUMMARY_VERTICES} seeded vertices per shape"
    )
    print("time: " + " | ".join(f"{name} {t:.1f} s" for name, t in watch.seconds.items()))
    if len(result.seconds) > 1:
        print("refine: " + ", ".join(f"{s} {t:.1f} s" for s, t in result.seconds.items()))
    print(f"wrote {out} ({out.stat().st_size / 2**20:.1f} MiB)")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``czo sync`` sub-command to ``sub``."""
    p = sub.add_parser(
        "sync",
        help="synchronise every mesh of a folder and write a result file",
        description="Load every OFF/OBJ/PLY mesh of MESH_DIR (sorted, area-normalised), build\n"
        "the initial map network, refine it and write RESULT.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="initial maps: --maps DIR (files {source}_{target}.map|.npy: one line per source\n"
        "vertex, its image on the target), --landmarks DIR (one {name}.vts per shape, line l =\n"
        "landmark l) or --auto (WKS descriptors, the default). --landmarks DIR --auto: landmark\n"
        "maps between shapes with a landmark file, automatic maps on every other edge.",
    )
    p.add_argument("mesh_dir", metavar="MESH_DIR", help="folder of OFF/OBJ/PLY meshes")
    p.add_argument("--out", "-o", required=True, metavar="RESULT", help="result file (.npz)")
    init = p.add_mutually_exclusive_group()
    init.add_argument("--maps", metavar="DIR", help="folder of initial map files")
    init.add_argument("--landmarks", metavar="DIR", help="folder of {name}.vts landmark files")
    p.add_argument(
        "--auto",
        action="store_true",
        help="automatic WKS initial maps (the default); with --landmarks, for the shapes "
        "that have no landmark file",
    )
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
    add_hypotheses_option(p)
    p.add_argument(
        "--method",
        default="auto",
        help="auto (default: czo-iso for near-isometric shapes, czo otherwise), czo-iso, czo "
        "or zoomout",
    )
    p.add_argument(
        "--k", default="20:100:5", metavar="K0:K1:STEP", help="dimension schedule (20:100:5)"
    )
    p.add_argument("--samples", type=int, default=1000, help="samples per shape (1000)")
    p.add_argument("--jobs", type=int, help="worker threads (default: all cores)")
    p.add_argument(
        "--scheduler",
        metavar="ADDRESS|local:N",
        help="run the per-shape and per-edge work on a Dask cluster: a scheduler address "
        "(tcp://host:8786) or scheduler file (.json), or local:N for N local worker processes",
    )
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bars")
    p.add_argument("--cache", metavar="DIR", help="eigenbasis cache ($CZO_CACHE or ~/.cache/czo)")
    p.add_argument(
        "--laplacian", choices=("cotan", "robust"), default="cotan", help="Laplacian (cotan)"
    )
    p.set_defaults(func=cmd_sync)
