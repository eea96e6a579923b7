"""``czo add``: add one shape to a synchronised collection through its limit shape."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from czo.cli.common import CLIError, check_out, format_error, load_result_mesh, parse_schedule
from czo.errors import CZOError
from czo.evaluation.metrics import bijectivity_error
from czo.evaluation.summary import CachedMaps
from czo.geometry.mesh import Mesh
from czo.geometry.shape import prepare_shapes
from czo.io.folders import map_file_readings, map_files
from czo.io.mapfiles import read_p2p
from czo.io.meshes import load_mesh
from czo.io.results import ResultMeta, read_result, save_result
from czo.sync.extend import extend_result
from czo.sync.result import CZOResult


def _add_maps(
    spec: Path, meta: ResultMeta, new: Mesh, base: int
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray]]:
    """Maps ``new -> j`` and ``j -> new`` from a file or a folder of ``{source}_{target}`` files.

    The base is checked against the other reading (:func:`czo.io.mapfiles.read_p2p`) when the
    linked shape's mesh file is still where the result says and unchanged.
    """
    names = meta.names
    known = [*names, new.name]
    if spec.is_dir():
        files = map_files(spec, known)
    elif spec.is_file():
        readings = map_file_readings(spec, known)
        if len(readings) != 1:
            raise CLIError(
                f"{spec}: name the map file {new.name}_TARGET.map or SOURCE_{new.name}.map "
                "with TARGET / SOURCE a shape of the result"
            )
        files = {readings[0]: spec}
    else:
        raise CLIError(f"--maps: no such file or folder: {spec}")
    nv = [*meta.n_vertices, new.n_vertices]
    index = {n: t for t, n in enumerate(known)}
    out_maps, in_maps = {}, {}
    for (s, t), path in files.items():
        if new.name not in (s, t):
            continue
        i, j = index[s], index[t]
        linked = _linked_mesh(meta, j if s == new.name else i)
        meshes = {index[new.name]: new}
        if linked is not None:
            meshes[index[linked.name]] = linked
        p2p = read_p2p(
            path,
            base=base,
            n_source=nv[i],
            n_target=nv[j],
            source=meshes.get(i),
            target=meshes.get(j),
        )
        if s == new.name:
            out_maps[j] = p2p
        else:
            in_maps[i] = p2p
    if not out_maps and not in_maps:
        raise CLIError(f"--maps {spec}: no map between {new.name!r} and a shape of the result")
    return out_maps, in_maps


def _linked_mesh(meta: ResultMeta, j: int) -> Mesh | None:
    """Shape ``j`` of the result reloaded from its file, or ``None`` if it moved or changed."""
    try:
        return load_result_mesh(meta, j)
    except (CZOError, OSError):
        return None


def cmd_add(args: argparse.Namespace) -> int:
    t_start = time.perf_counter()
    if args.map_base is None:
        raise CLIError("--maps needs --map-base 0 or 1 (the index base of the map files)")
    out = Path(args.out or args.result)
    check_out(out)
    result, meta = read_result(args.result)
    if meta.kind != CZOResult.kind:
        raise CLIError(
            f"{args.result}: add needs a czo or czo-iso result (embeddings); this one holds "
            f"per-edge maps ({meta.method})"
        )
    new_path = Path(args.mesh)
    new = load_mesh(new_path, normalize=True)
    if new.name in meta.names:
        raise CLIError(f"shape {new.name!r} is already in {args.result}")
    out_maps, in_maps = _add_maps(Path(args.maps), meta, new, args.map_base)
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


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``czo add`` sub-command to ``sub``."""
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
    p.add_argument(
        "--map-base", type=int, choices=(0, 1), help="index base of the map files (required)"
    )
    p.add_argument("--out", "-o", metavar="RESULT2", help="output result (default: RESULT)")
    p.add_argument(
        "--k", metavar="K0:K:STEP", help="schedule ending at the result's K (default: its own)"
    )
    p.add_argument("--cache", metavar="DIR", help="eigenbasis cache")
    p.set_defaults(func=cmd_add)
