"""``czo show``: a colour-transfer picture of the map ``A -> B`` (beside the ground-truth map
with ``--gt``), or error curves of the result and its initial maps against a dataset's
ground truth (``--curves``)."""

from __future__ import annotations

import argparse
import warnings
from pathlib import Path

import numpy as np

from czo.cli.common import CLIError, check_png_out, load_result_mesh, map_of, shape_position
from czo.datasets.described import load_dataset
from czo.evaluation.evaluate import GroundTruth, evaluate, ground_truth_map
from czo.evaluation.metrics import cumulative_curve
from czo.geometry.mesh import Mesh, mesh_hash
from czo.io.folders import read_map_folder
from czo.io.results import ResultMeta, load_result, read_result
from czo.maps.result import InputMaps, MapResult


def cmd_show(args: argparse.Namespace) -> int:
    png = Path(args.png)
    check_png_out(png)
    result, meta = read_result(args.result)
    if args.curves:
        if args.a is not None:
            named = " ".join(n for n in (args.a, args.b) if n is not None)
            raise CLIError(
                f"show --curves draws every ground-truth pair of the result, not {named}: "
                "give either A B or --curves"
            )
        if args.gt is None:
            raise CLIError("show --curves needs --gt DATASET_DIR (a folder with dataset.toml)")
        return _show_curves(result, meta, args.gt, png)
    if args.a is None or args.b is None:
        raise CLIError("show needs two shape names A B (or --curves --gt DATASET_DIR)")
    from czo.viz.colors import transfer_colors
    from czo.viz.plot import render_meshes

    i, j = shape_position(meta.names, args.a), shape_position(meta.names, args.b)
    domain = load_result_mesh(meta, i, args.mesh_dir)
    codomain = load_result_mesh(meta, j, args.mesh_dir)
    # The map A -> B, the one `czo export A B` writes: B carries the colours, and each
    # vertex of A takes the colour of its image on B.
    p2p_ab = map_of(result, i, j)
    label = meta.method or "result"
    colors_a, colors_b = transfer_colors(domain, codomain, p2p_ab, texture=args.texture)
    meshes, colors = [domain, codomain], [colors_a, colors_b]
    titles = [f"{args.a} -> {args.b} ({label})", f"{args.b} (colours)"]
    if args.gt is not None:
        ds = load_dataset(args.gt)
        _check_dataset_meshes(ds, meta, [args.a, args.b])
        ids_a, ids_b = ds.gt_correspondence(args.a, args.b)
        p2p_true = ground_truth_map(domain, ids_a, ids_b)
        meshes.insert(1, domain)
        colors.insert(1, transfer_colors(domain, codomain, p2p_true, texture=args.texture)[0])
        titles.insert(1, f"{args.a} -> {args.b} (ground truth)")
    render_meshes(meshes, colors, png, titles)
    print(
        f"wrote {png}: the map {args.a} -> {args.b}, {args.a} painted with the colours of "
        f"its images on {args.b} ({args.texture})"
        + (", beside the ground-truth map" if args.gt is not None else "")
    )
    return 0


def _check_dataset_meshes(ds, meta: ResultMeta, names: list[str]) -> dict[str, Mesh]:
    """The dataset's meshes of ``names``, which must be the result's (same hashes)."""
    index = {n: t for t, n in enumerate(meta.names)}
    meshes = {}
    for n in names:
        if n not in ds.shape_names:
            raise CLIError(f"{ds.root}: dataset has no shape {n!r} of the result")
        mesh = ds.load_mesh(n)
        if mesh_hash(mesh.vertices, mesh.faces) != meta.mesh_hashes[index[n]]:
            raise CLIError(f"{ds.mesh_path(n)}: mesh of shape {n!r} differs from the result's")
        meshes[n] = mesh
    return meshes


def _initial_maps(meta: ResultMeta, meshes: list[Mesh]) -> MapResult | None:
    """The initial maps the result was refined from, where it says where they are.

    ``czo bench --save-maps`` names its ``initial.npz``; ``czo sync --maps`` its map folder,
    read against ``meshes`` (the result's shapes, in its order).
    """
    info = meta.info
    try:
        if info.get("initial"):
            return load_result(info["initial"])
        if info.get("init") == "maps" and info.get("maps"):
            maps = read_map_folder(info["maps"], meshes, info["map_base"])
            nv = tuple(int(n) for n in meta.n_vertices)
            return InputMaps(list(meta.names), maps, n_vertices=nv)
    except (OSError, ValueError) as exc:
        warnings.warn(f"initial maps not read, curve of the result only: {exc}", stacklevel=1)
        return None
    warnings.warn(
        f"the result does not say where its initial maps are (init {info.get('init')!r}): "
        "curve of the result only",
        stacklevel=1,
    )
    return None


def _show_curves(result: MapResult, meta: ResultMeta, gt_dir: str, png: Path) -> int:
    from czo.viz.plot import plot_error_curves

    ds = load_dataset(gt_dir)
    if ds.gt_kind is None:
        raise CLIError(f"{gt_dir}: the dataset has no [ground_truth]")
    missing = [n for n in meta.names if n not in ds.shape_names]
    if missing:
        raise CLIError(f"{gt_dir}: dataset has no shape {missing[0]!r} of the result")
    index = {n: t for t, n in enumerate(meta.names)}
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
    by_name = _check_dataset_meshes(ds, meta, meta.names)
    meshes = [by_name[n] for n in meta.names]
    label = meta.method or "result"
    results = {label: result}
    initial = _initial_maps(meta, meshes)
    if initial is not None:
        results = {"initial": initial, **results}
    evals = evaluate(
        results,
        meshes,
        [(index[a], index[b]) for a, b in pairs],
        GroundTruth.from_dataset(ds, meta.names),
        bijectivity=False,
    )
    curves, means = {}, {}
    for name, ev in evals.items():
        if ev.errors:
            curves[name] = cumulative_curve(np.concatenate([e for _, e in ev.errors]))
            means[name] = ev.mean_error
    if label not in curves:
        raise CLIError(f"the result holds no map of any of the {len(pairs)} ground-truth pairs")
    plot_error_curves(curves, png, title=f"{ds.name}: {len(pairs)} pairs", mean_errors=means)
    text = f"mean geodesic error {means[label]:.4f} on {len(evals[label].errors)} pairs"
    if "initial" in means:
        n_init = len(evals["initial"].errors)
        text += f" (initial maps {means['initial']:.4f} on {n_init} pairs)"
    print(f"{text}; wrote {png}")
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
    p.add_argument(
        "--curves",
        action="store_true",
        help="error curves of the result and of its initial maps (needs --gt)",
    )
    p.add_argument(
        "--gt",
        metavar="DATASET_DIR",
        help="folder with a dataset.toml: its ground truth for --curves, or drawn beside A -> B",
    )
    p.add_argument("--mesh-dir", metavar="DIR", help="look for the meshes here instead")
    p.set_defaults(func=cmd_show)
