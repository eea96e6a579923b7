"""``czo show``: a colour-transfer picture of the map ``A -> B``, or error curves against a
dataset's ground truth."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from czo.cli.common import CLIError, load_result_mesh, map_of, shape_position
from czo.datasets.described import load_dataset
from czo.evaluation.metrics import cumulative_curve, geodesic_error
from czo.geometry.geodesic import GeodesicSolver
from czo.geometry.mesh import mesh_hash
from czo.io.results import ResultMeta, read_result

_GEODESIC_CACHE = 256 * 2**20  # bytes of distance fields kept per target in show --curves


def cmd_show(args: argparse.Namespace) -> int:
    result, meta = read_result(args.result)
    png = Path(args.png)
    if args.curves:
        if args.gt is None:
            raise CLIError("show --curves needs --gt DATASET_DIR (a folder with dataset.toml)")
        return _show_curves(result, meta, args.gt, png)
    if args.a is None or args.b is None:
        raise CLIError("show needs two shape names A B (or --curves --gt DATASET_DIR)")
    from czo.viz.plot import render_color_transfer

    i, j = shape_position(meta.names, args.a), shape_position(meta.names, args.b)
    domain = load_result_mesh(meta, i, args.mesh_dir)
    codomain = load_result_mesh(meta, j, args.mesh_dir)
    # The map A -> B, the one `czo export A B` writes: B carries the colours, and each
    # vertex of A takes the colour of its image on B.
    p2p_ab = map_of(result, i, j)
    label = meta.method or "result"
    render_color_transfer(
        domain,
        codomain,
        p2p_ab,
        png,
        titles=(f"{args.a} -> {args.b} ({label})", f"{args.b} (colours)"),
        texture=args.texture,
    )
    print(
        f"wrote {png}: the map {args.a} -> {args.b}, {args.a} painted with the colours of "
        f"its images on {args.b} ({args.texture})"
    )
    return 0


def _show_curves(result, meta: ResultMeta, gt_dir: str, png: Path) -> int:
    from czo.viz.plot import plot_error_curves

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
            p2p = map_of(result, index[a], index[b])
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


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``czo show`` sub-command to ``sub``."""
    p = sub.add_parser(
        "show",
        help="picture of the map A -> B (colour transfer) or error curves",
        description="Picture of the map A -> B (the one czo export A B writes): B is coloured "
        "and each vertex of A takes the colour of its image on B. With --curves: the "
        "cumulative geodesic error curve against a dataset's ground truth.",
    )
    p.add_argument("result", metavar="RESULT", help="result file written by czo sync")
    p.add_argument(
        "a", metavar="A", nargs="?", help="domain of the map A -> B (painted through the map)"
    )
    p.add_argument("b", metavar="B", nargs="?", help="codomain of the map A -> B (coloured)")
    p.add_argument("--png", required=True, metavar="FILE", help="output picture")
    p.add_argument("--texture", choices=("color", "checker"), default="color")
    p.add_argument("--curves", action="store_true", help="error curves (needs --gt)")
    p.add_argument("--gt", metavar="DATASET_DIR", help="folder with a dataset.toml")
    p.add_argument("--mesh-dir", metavar="DIR", help="look for the meshes here instead")
    p.set_defaults(func=cmd_show)
