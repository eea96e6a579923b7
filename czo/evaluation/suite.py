"""``make bench``: the default benchmark suite (``python -m czo.evaluation.suite --out DIR``).

Two parts, both written to ``DIR`` as JSON plus a readable markdown table:

* ``foundation.{json,md}``: eigenbasis time (K = 100, 5k-vertex real mesh), exact
  nearest-neighbour time for 5k x 5k and 50k x 50k at d = 100 with its fraction of the
  measured DGEMM peak, and pairwise ZoomOut time per pair (20 -> 100 step 5, 1000 samples);
* one folder per dataset run by :func:`czo.evaluation.benchmark.run_benchmark` (methods side by side
  on the same initial maps): TOSCA_r (WKSini_direct), camel_gallop (given maps, no ground
  truth), SHREC'07 fourleg and human (5 landmarks), FAUST_r (automatic initial maps,
  ZoomOut); with ``--full`` (``make bench-full``) also CZO-iso on FAUST_r from automatic
  and from 5-landmark initial maps.

Real data come from ``$CZO_DATA`` (default ``../shared/data``); absent datasets are
skipped with a message.  Timings depend on the machine: the tables name its core count.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_info

from czo.evaluation.benchmark import BenchmarkConfig, run_benchmark
from czo.evaluation.report import format_table, write_report
from czo.geometry.shape import prepare_shapes
from czo.geometry.spectral import compute_basis
from czo.io.atomic import atomic_write_text
from czo.io.meshes import load_mesh
from czo.maps.knn import nearest_neighbors
from czo.parallel import n_cores
from czo.sync.zoomout import zoomout

ALL_METHODS = "zoomout,czo,czo-iso,czo-iso-literal,fn,icsm,fn+zoomout,icsm+zoomout"

# Dense-ground-truth datasets are evaluated on 500 seeded points per pair in the default
# suite (heat-method geodesics dominate its time); `czo bench` defaults to 1000.  SHREC'07
# shapes have up to 28k vertices: bijectivity and cycles use 3000 seeded vertices per shape
# (every map of an embedding result is otherwise a full nearest-neighbour search).
SUITE = [
    # (folder, dataset sub-path, init, methods, extra config)
    ("tosca_r", "tosca_r", "WKSini_direct", ALL_METHODS, {"max_gt_points": 500}),
    ("camel_gallop", "camel_gallop", "given", "zoomout,czo,czo-iso", {}),
    (
        "shrec07_fourleg",
        "shrec07/fourleg",
        "landmarks:5",
        "zoomout,czo,czo-iso",
        {"k_init": 30, "k_final": 80, "step": 2, "max_eval_vertices": 3000},
    ),
    (
        "shrec07_human",
        "shrec07/human",
        "landmarks:5",
        "zoomout,czo,czo-iso",
        {"k_init": 30, "k_final": 80, "step": 2, "max_eval_vertices": 3000},
    ),
    ("faust_r", "faust_r", "auto", "zoomout", {"max_gt_points": 500}),
]

# CZO-iso on FAUST_r (100 shapes, 600 edges): the latent eigenproblem has n k = 10,000 rows
# at k = 100 and took 7.6 min here, so it is in the --full suite (`make bench-full`).
FULL = [
    ("faust_r_auto", "faust_r", "auto", "zoomout,czo-iso", {}),
    ("faust_r_landmarks5", "faust_r", "landmarks:5", "zoomout,czo-iso", {}),
]


def _best_of(fn, repeat: int = 3) -> float:
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return float(best)


def foundation(data: Path) -> dict:
    """Micro-benchmarks of the spectral toolkit, nearest neighbours and ZoomOut."""
    out: dict = {
        "cores": n_cores(),
        "blas": [
            {k: i.get(k) for k in ("internal_api", "architecture", "num_threads")}
            for i in threadpool_info()
        ],
    }
    a = np.random.default_rng(0).standard_normal((4096, 4096))
    t = _best_of(lambda: a @ a)
    out["dgemm_gflops"] = 2 * 4096**3 / t / 1e9
    rng = np.random.default_rng(1)
    for n in (5000, 50000):
        X, Y = rng.standard_normal((n, 100)), rng.standard_normal((n, 100))
        t = _best_of(lambda X=X, Y=Y: nearest_neighbors(X, Y), repeat=3 if n == 5000 else 1)
        gf = 2 * n * n * 101 / t / 1e9
        out[f"nn_{n}x{n}_d100"] = {
            "seconds": t,
            "gflops": gf,
            "fraction_of_dgemm_peak": gf / out["dgemm_gflops"],
        }
    tosca = data / "tosca_r"
    if tosca.is_dir():
        mesh = load_mesh(tosca / "meshes" / "cat0.off", normalize=True)
        out["eigenbasis_k100"] = {
            "mesh": "tosca_r/cat0",
            "n_vertices": mesh.n_vertices,
            "seconds": _best_of(lambda: compute_basis(mesh, 100, cache=False)),
        }
        names = ["cat0", "cat1", "cat2", "cat3", "cat4"]
        shapes = prepare_shapes(
            [load_mesh(tosca / "meshes" / f"{n}.off", normalize=True) for n in names], 100
        )
        from czo.io.mapfiles import read_p2p

        times = []
        for t_, s in enumerate(shapes[1:], start=1):
            p = read_p2p(tosca / "init_maps" / "WKSini_direct" / f"cat0_{names[t_]}.map", base=1)
            times.append(
                _best_of(
                    lambda p=p, s=s: zoomout(
                        p,
                        shapes[0].basis,
                        s.basis,
                        samples_i=shapes[0].samples,
                        samples_j=s.samples,
                        n_jobs=1,
                    ),
                    repeat=2,
                )
            )
        out["zoomout_20_100_5_per_pair"] = {
            "pairs": len(times),
            "n_samples": 1000,
            "seconds_mean": float(np.mean(times)),
            "note": "one thread, samples precomputed",
        }
    return out


def foundation_table(res: dict) -> str:
    lines = [
        "# Foundation micro-benchmarks",
        "",
        f"{res['cores']} cores; measured DGEMM peak {res['dgemm_gflops']:.1f} GFLOP/s.",
        "",
        "| what | time (s) | note |",
        "|---|---|---|",
    ]
    if "eigenbasis_k100" in res:
        e = res["eigenbasis_k100"]
        lines.append(
            f"| eigenbasis K=100 ({e['mesh']}, {e['n_vertices']} v) | "
            f"{e['seconds']:.3f} | target ≤ 1 s |"
        )
    for n in (5000, 50000):
        r = res[f"nn_{n}x{n}_d100"]
        lines.append(
            f"| exact NN {n}×{n}, d=100 | {r['seconds']:.3f} | {r['gflops']:.1f} GFLOP/s"
            f" = {100 * r['fraction_of_dgemm_peak']:.0f}% of DGEMM peak |"
        )
    if "zoomout_20_100_5_per_pair" in res:
        z = res["zoomout_20_100_5_per_pair"]
        lines.append(
            f"| ZoomOut 20→100 step 5, 1000 samples, per pair | {z['seconds_mean']:.3f} "
            f"| mean of {z['pairs']} TOSCA_r pairs, target ≤ 0.5 s |"
        )
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="python -m czo.evaluation.suite", description=__doc__.split("\n")[0]
    )
    p.add_argument("--out", default="bench_out")
    p.add_argument("--data", default=os.environ.get("CZO_DATA", "../shared/data"))
    p.add_argument("--only", default=None, help="comma-separated suite entries (default all)")
    p.add_argument("--full", action="store_true", help="also run the FAUST_r entries")
    args = p.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    data = Path(args.data)
    only = None if args.only is None else set(args.only.split(","))
    t_start = time.perf_counter()
    if only is None or "foundation" in only:
        print("foundation micro-benchmarks ...", flush=True)
        res = foundation(data)
        atomic_write_text(out / "foundation.json", json.dumps(res, indent=2))
        table = foundation_table(res)
        atomic_write_text(out / "foundation.md", table)
        print(table, flush=True)
    entries = SUITE + FULL if (args.full or only is not None) else SUITE
    for folder, sub, init, methods, extra in entries:
        if only is not None and folder not in only:
            continue
        root = data / sub
        if not (root / "dataset.toml").is_file():
            print(f"{folder}: {root} not found, skipped", flush=True)
            continue
        t0 = time.perf_counter()
        config = BenchmarkConfig(init=init, methods=methods.split(","), **extra)
        report = run_benchmark(
            root,
            config,
            progress=lambda m: print(f"  [{time.perf_counter() - t_start:6.0f} s] {m}", flush=True),
        )
        write_report(report, out / folder)
        print(format_table(report), flush=True)
        print(f"{folder}: {time.perf_counter() - t0:.0f} s -> {out / folder}", flush=True)
    print(f"suite finished in {time.perf_counter() - t_start:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
