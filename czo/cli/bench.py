"""``czo bench``: refinement methods side by side on a dataset with ground truth."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from czo.cli.common import (
    CLIError,
    add_hypotheses_option,
    check_out_folder,
    parse_hypotheses,
    parse_schedule,
)
from czo.evaluation.benchmark import BenchmarkConfig, run_benchmark
from czo.evaluation.report import format_table, write_report
from czo.methods import METHODS


def cmd_bench(args: argparse.Namespace) -> int:
    bench_from_args(args, say=lambda text: print(text, flush=True))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the ``czo bench`` sub-command to ``sub``."""
    p = sub.add_parser(
        "bench",
        help="compare refinement methods on a dataset with ground truth",
        description="Run methods side by side on a dataset folder (dataset.toml) and write\n"
        "results.json, results.md and error curves (czo.evaluation.benchmark).",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    add_bench_arguments(p)
    p.set_defaults(func=cmd_bench)


def parse_methods(text: str) -> list[str]:
    return [m.strip() for m in text.split(",") if m.strip()]


def add_bench_arguments(p) -> None:
    """Options of ``czo bench``."""
    p.add_argument("dataset", help="folder with a dataset.toml (docs/datasets.md)")
    p.add_argument(
        "--init",
        required=True,
        help="an [init_maps.NAME] set of the dataset, 'auto', 'landmarks:L' or 'landmarks:L/S' "
        "(L landmarks on S evenly spaced shapes per collection, automatic maps elsewhere), or "
        "'gt' (the dense ground truth itself: what each refinement reaches from the truth)",
    )
    add_hypotheses_option(p)
    p.add_argument(
        "--methods",
        default="zoomout,czo,czo-iso",
        help="comma-separated: " + ",".join(METHODS),
    )
    p.add_argument(
        "--collection",
        action="append",
        default=None,
        help="restrict to this collection (repeatable)",
    )
    p.add_argument(
        "--subset",
        default=None,
        metavar="N[:SEED]",
        help="per collection, N shapes drawn with SEED (default 0), every pair of them a test "
        "pair and, with automatic or landmark maps, every ordered pair an edge",
    )
    p.add_argument("--k", default="20:100:5", help="k_init:k_final:step (default 20:100:5)")
    p.add_argument("--samples", type=int, default=1000)
    p.add_argument(
        "--gt-points",
        type=int,
        default=1000,
        help="ground-truth points evaluated per pair (0: all)",
    )
    p.add_argument(
        "--eval-vertices",
        type=int,
        default=0,
        help="vertices per shape (seeded subset) for bijectivity and cycles (default 0: all)",
    )
    p.add_argument("--out", required=True, help="folder for results.json, results.md, curves")
    p.add_argument(
        "--save-maps",
        action="store_true",
        help="also write each method's maps as result files OUT/maps/COLLECTION/METHOD.npz "
        "(for czo show and czo export; CZO results hold every shape's embedding)",
    )


def _parse_subset(text: str) -> tuple[int, int]:
    """``"20"`` -> ``(20, 0)``, ``"20:1"`` -> ``(20, 1)``: shapes per collection and seed."""
    n, _, seed = text.partition(":")
    if not n.isdigit() or int(n) < 2 or (seed and not seed.isdigit()):
        raise CLIError(f"--subset must be N or N:SEED with N >= 2 and SEED >= 0, got {text!r}")
    return int(n), int(seed or 0)


def bench_from_args(args, say: Callable[[str], None]) -> Path:
    """Run ``czo bench`` from parsed arguments; return the output folder.

    Every option is checked before any work; ``results.json`` and ``results.md`` are
    rewritten after each collection, so a later failure keeps what was measured.
    """
    k_init, k_final, step = parse_schedule(args.k)
    for name, value, least in (
        ("--gt-points", args.gt_points, 0),
        ("--eval-vertices", args.eval_vertices, 0),
        ("--samples", args.samples, 1),
    ):
        if value < least:
            raise CLIError(f"{name} must be >= {least}, got {value}")
    hypotheses = parse_hypotheses(args.hypotheses)
    subset = None if args.subset is None else _parse_subset(args.subset)
    out = Path(args.out)
    check_out_folder(out)
    config = BenchmarkConfig(
        init=args.init,
        methods=parse_methods(args.methods),
        collections=args.collection,
        k_init=k_init,
        k_final=k_final,
        step=step,
        n_samples=args.samples,
        max_gt_points=args.gt_points or None,
        max_eval_vertices=args.eval_vertices or None,
        hypotheses=hypotheses,
        subset=subset,
    )
    report = run_benchmark(
        args.dataset,
        config,
        progress=say,
        checkpoint=lambda rep: write_report(rep, out),
        maps_dir=out / "maps" if args.save_maps else None,
    )
    write_report(report, out)
    say(format_table(report))
    failed = [
        f"{m} on {c} ({msg})"
        for c, data in report["collections"].items()
        for m, msg in data["failed"].items()
    ]
    if failed:
        raise CLIError(f"{len(failed)} method run(s) failed: " + "; ".join(failed))
    return out
