"""``czo export``: write the dense map ``A -> B`` (or every map) of a result to files."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from czo.cli.common import (
    CLIError,
    check_out,
    check_out_folder,
    map_of,
    progress_bar,
    shape_position,
)
from czo.io.folders import write_map_folder
from czo.io.mapfiles import write_p2p
from czo.io.results import read_result


def cmd_export(args: argparse.Namespace) -> int:
    if args.all and args.out:
        folder = Path(args.out)
        check_out_folder(folder)
    elif args.out:
        check_out(Path(args.out), kind="map")
    result, meta = read_result(args.result)
    if args.all:
        if args.a is not None or not args.out:
            raise CLIError("export --all takes no shape names and needs --out DIR")
        fmt = args.format or "txt"
        n = len(meta.names)
        pairs = [(i, j) for i in range(n) for j in range(n) if i != j]
        bar = progress_bar("export", len(pairs), args.quiet)
        write_map_folder(
            folder,
            ((e, map_of(result, *e)) for e in bar(pairs)),
            meta.names,
            base=args.base,
            suffix=".npy" if fmt == "npy" else ".map",
        )
        print(f"wrote {len(pairs)} maps ({args.base}-based {fmt}) to {folder}")
        return 0
    if args.a is None or args.b is None:
        raise CLIError("export needs two shape names A B (or --all --out DIR)")
    i, j = shape_position(meta.names, args.a), shape_position(meta.names, args.b)
    fmt = args.format or ("npy" if args.out and args.out.endswith(".npy") else "txt")
    if args.out is None:
        if fmt == "npy":
            raise CLIError("--format npy needs --out FILE")
        p2p = map_of(result, i, j)
        sys.stdout.write("".join(f"{v}\n" for v in (p2p + args.base).tolist()))
        return 0
    out = Path(args.out)
    if fmt == "npy" and out.suffix != ".npy":
        raise CLIError(f"--format npy needs a .npy file name, got {out}")
    if fmt == "txt" and out.suffix == ".npy":
        raise CLIError(f"--format txt would write text to {out}; use another suffix")
    p2p = map_of(result, i, j)
    write_p2p(out, p2p, base=args.base)
    print(f"wrote {args.a} -> {args.b} ({len(p2p)} lines, {args.base}-based) to {out}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``czo export`` sub-command to ``sub``."""
    p = sub.add_parser(
        "export",
        help="write the dense map A -> B (or every map) to files",
        description="Write the dense map A -> B: line p is the vertex of B that vertex p of A "
        "maps to. Without --out the text goes to stdout.",
    )
    p.add_argument("result", metavar="RESULT", help="result file written by czo sync")
    p.add_argument(
        "a", metavar="A", nargs="?", help="domain of the map A -> B (one line per vertex of A)"
    )
    p.add_argument("b", metavar="B", nargs="?", help="codomain of the map A -> B")
    p.add_argument("--all", action="store_true", help="every ordered pair, as DIR/{A}_{B}.map")
    p.add_argument("--format", choices=("txt", "npy"), help="txt (default) or npy")
    p.add_argument("--base", type=int, choices=(0, 1), default=0, help="index base written (0)")
    p.add_argument("--out", "-o", metavar="FILE|DIR", help="output file (folder with --all)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_export)
