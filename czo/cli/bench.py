"""``czo bench``: refinement methods side by side on a dataset with ground truth."""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path

from czo.evaluation.benchmark import BenchmarkConfig, format_table, run_benchmark, write_report
from czo.methods import METHODS, make_method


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
        help="an [init_maps.NAME] set of the dataset, 'auto' or 'landmarks:L'",
    )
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


def bench_from_args(args, say: Callable[[str], None]) -> Path:
    """Run ``czo bench`` from parsed arguments; return the output folder."""
    try:
        k_init, k_final, step = (int(x) for x in args.k.split(":"))
    except ValueError:
        raise ValueError(f"--k must be k_init:k_final:step, got {args.k!r}") from None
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
    )
    for m in config.methods:  # fail on a typo before any work
        make_method(m)
    report = run_benchmark(args.dataset, config, progress=say)
    write_report(report, args.out)
    say(format_table(report))
    return Path(args.out)
