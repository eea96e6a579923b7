"""Cost of the automatic initialisation of a benchmark network: one hypothesis per edge
against the hypotheses chosen by the network, timed in the same run.

On the network ``czo bench DATASET --init auto`` builds (both directions of the test pairs;
FAUST_r: 100 shapes, 600 edges), with the bases from the cache, this times

* ``single``: the automatic maps before hypotheses -- per-shape features, then one
  orientation-aware functional map and Eq. (2) per edge;
* ``network``: :func:`czo.initial_maps.network.automatic_init` -- the same features, the
  hypotheses of every edge with their costs, and the network's choice;

alternately (``single``, ``network``, ``single``, ...; ``--repeat`` rounds), so that the
load of other jobs on shared cores hits both alike, and reports every run and the ratio of
the medians.

Usage::

    python bench/bench_init_network.py --data ../shared/data/faust_r --out OUT

Writes ``OUT/bench_init_network.json``.  Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

from czo.datasets.described import load_dataset
from czo.evaluation.benchmark import BenchmarkConfig, _edges_for_init
from czo.geometry.shape import prepare_shapes
from czo.initial_maps.automatic import _p2p_from_features
from czo.initial_maps.features import shape_features
from czo.initial_maps.network import automatic_init
from czo.parallel import run_tasks


def single(meshes, bases, edges, pool) -> dict:
    used = sorted({s for e in edges for s in e})
    made = run_tasks(lambda s: shape_features(meshes[s], bases[s]), used, pool)
    feats = dict(zip(used, made, strict=True))
    maps = run_tasks(lambda e: _p2p_from_features(feats[e[0]], feats[e[1]], 1), edges, pool)
    return dict(zip(edges, maps, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default_data = Path(os.environ.get("CZO_DATA", Path(__file__).parents[2] / "shared/data"))
    parser.add_argument("--data", type=Path, default=default_data / "faust_r")
    parser.add_argument("--collection", default=None)
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--jobs", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    ds = load_dataset(args.data)
    coll = args.collection or next(iter(ds.collections))
    names = ds.collections[coll]
    shapes = prepare_shapes([ds.load_mesh(n) for n in names], 100)
    meshes, bases = [s.mesh for s in shapes], [s.basis for s in shapes]
    idx = {n: t for t, n in enumerate(names)}
    edges = [(idx[a], idx[b]) for a, b in _edges_for_init(ds, BenchmarkConfig("auto", []), names)]
    runs: dict[str, list[float]] = {"single": [], "network": []}
    with ThreadPoolExecutor(args.jobs) as pool:
        for r in range(args.repeat):
            for name in ("single", "network"):
                t0 = time.perf_counter()
                if name == "single":
                    single(meshes, bases, edges, pool)
                else:
                    automatic_init(meshes, bases, edges, executor=pool)
                runs[name].append(time.perf_counter() - t0)
                print(f"round {r}: {name} {runs[name][-1]:.1f} s", flush=True)
    result = {
        "dataset": str(args.data),
        "collection": coll,
        "n_shapes": len(names),
        "n_edges": len(edges),
        "jobs": args.jobs,
        "seconds": runs,
        "ratio_of_medians": float(np.median(runs["network"]) / np.median(runs["single"])),
    }
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_init_network.json").write_text(json.dumps(result, indent=2))
    print(json.dumps({k: v for k, v in result.items() if k != "dataset"}))


if __name__ == "__main__":
    main()
