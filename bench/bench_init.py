"""Accuracy and runtime of the initial maps of :mod:`czo.initial_maps` on a template dataset.

For every test pair ``(A, B)`` of a dataset with template ground truth (default FAUST_r, its
300 standard pairs; meshes normalised to unit area, bases of 100 eigenpairs, cached), this
computes ``T_AB`` by

* ``auto``: :func:`czo.initial_maps.automatic.init_automatic` (WKS + orientation-preserving fmap);
* ``landmarks``: :func:`czo.initial_maps.landmarks.init_from_landmarks` with 5 landmarks: the
  template lines chosen by Euclidean farthest point sampling of the ground-truth points of
  ``--landmark-shape`` (``tr_reg_000``), started at its template line 0; shape ``s`` uses
  vertices ``gt_ids(s)[lines]``;

and refines each by pairwise ZoomOut (20 -> 100, step 5, 1000 samples).  Errors are the
mean geodesic distance on ``B`` between ``T_AB(gt_A[k])`` and ``gt_B[k]``, divided by
``sqrt(area(B))`` (:func:`czo.evaluation.metrics.geodesic_error`), and the
symmetry-aware variant that takes, per pair, the lower of the means against the direct
and the mirrored
(``.sym.vts``) ground truth (:func:`czo.evaluation.metrics.symmetric_geodesic_error`).
Runtimes are
wall-clock seconds per pair from the meshes' bases (descriptors of both shapes included),
with BLAS on ``--blas-threads`` threads (default 1); ``features_s`` is the per-shape part
that a network computes only once per shape.

Usage::

    python bench/bench_init.py --out bench/results/init --n-pairs 20
    python bench/bench_init.py --data ../shared/data/faust_r --out OUT   # all pairs

Writes ``OUT/bench_init.json`` (configuration, per-pair records, summary) and
``OUT/bench_init.md`` (summary table).  Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from czo.datasets.described import load_dataset
from czo.evaluation.metrics import symmetric_geodesic_error
from czo.geometry.geodesic import GeodesicSolver
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.spectral import compute_basis
from czo.initial_maps.automatic import init_automatic
from czo.initial_maps.features import shape_features
from czo.initial_maps.landmarks import init_from_landmarks
from czo.sync.zoomout import zoomout

K_BASIS = 100
N_LANDMARKS = 5
METHODS = ("auto", "landmarks")
# Distance-field cache per target: every ground-truth vertex of a 5k-vertex shape fits.
CACHE_BYTES = 400 * 2**20


def landmark_lines(ds, shape: str, n: int) -> np.ndarray:
    """Template lines of ``n`` farthest-point samples of ``shape``'s ground-truth points."""
    mesh = ds.load_mesh(shape)
    return farthest_point_sampling(mesh.vertices[ds.gt_ids(shape)], n, start=0)


def run(args: argparse.Namespace) -> dict:
    ds = load_dataset(args.data)
    pairs = ds.pairs[: args.n_pairs] if args.n_pairs else ds.pairs
    lines = landmark_lines(ds, args.landmark_shape, N_LANDMARKS)
    shapes: dict[str, tuple] = {}

    def shape(name: str):
        if name not in shapes:
            mesh = ds.load_mesh(name)
            basis = compute_basis(mesh, K_BASIS)
            t0 = time.perf_counter()
            shape_features(mesh, basis)
            shapes[name] = (mesh, basis, time.perf_counter() - t0)
        return shapes[name]

    # Pairs grouped by target so each target's geodesic fields are solved once.
    by_target: dict[str, list[tuple[int, str]]] = defaultdict(list)
    for t, (a, b) in enumerate(pairs):
        by_target[b].append((t, a))
    records: list[dict] = [{} for _ in pairs]
    done = 0
    for b, sources in by_target.items():
        mesh_b, basis_b, _ = shape(b)
        solver = GeodesicSolver(mesh_b, cache_bytes=CACHE_BYTES)
        gt_b, gt_b_sym = ds.gt_ids(b), ds.gt_ids(b, symmetric=True)
        for t, a in sources:
            mesh_a, basis_a, _ = shape(a)
            gt_a = ds.gt_ids(a)
            rec: dict = {"source": a, "target": b}
            for method in METHODS:
                t0 = time.perf_counter()
                if method == "auto":
                    p2p = init_automatic(mesh_a, mesh_b, basis_a, basis_b)
                else:
                    p2p = init_from_landmarks(
                        mesh_a, mesh_b, basis_a, basis_b, gt_a[lines], gt_b[lines]
                    )
                t_init = time.perf_counter() - t0
                refined = zoomout(
                    p2p,
                    basis_a,
                    basis_b,
                    k_init=20,
                    k_final=K_BASIS,
                    step=5,
                    vertices_i=mesh_a.vertices,
                    vertices_j=mesh_b.vertices,
                )
                for stage, m in (("init", p2p), ("zoomout", refined.p2p_ij)):
                    err = symmetric_geodesic_error(mesh_b, m, gt_a, gt_b, gt_b_sym, solver)
                    rec[f"{method}_{stage}_err"] = float(err.direct.mean())
                    rec[f"{method}_{stage}_sym_err"] = float(err.errors.mean())
                rec[f"{method}_init_s"] = t_init
                rec[f"{method}_zoomout_s"] = refined.seconds
            records[t] = rec
            done += 1
            print(
                f"[{done}/{len(pairs)}] {a} -> {b}: "
                + ", ".join(
                    f"{m} {rec[f'{m}_init_err']:.4f}/{rec[f'{m}_zoomout_err']:.4f}" for m in METHODS
                ),
                flush=True,
            )
    keys = [k for k in records[0] if k not in ("source", "target")]
    summary = {
        k: {
            "mean": float(np.mean([r[k] for r in records])),
            "median": float(np.median([r[k] for r in records])),
        }
        for k in keys
    }
    summary["features_s_per_shape"] = {
        "mean": float(np.mean([s[2] for s in shapes.values()])),
        "median": float(np.median([s[2] for s in shapes.values()])),
    }
    return {
        "dataset": str(args.data),
        "n_pairs": len(pairs),
        "k_basis": K_BASIS,
        "landmark_shape": args.landmark_shape,
        "landmark_template_lines": [int(x) for x in lines],
        "zoomout": {"k_init": 20, "k_final": K_BASIS, "step": 5, "n_samples": 1000},
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count()},
        "summary": summary,
        "pairs": records,
    }


def markdown(result: dict) -> str:
    s = result["summary"]
    rows = [
        f"# Initial maps on {Path(result['dataset']).name} ({result['n_pairs']} pairs)",
        "",
        "Mean geodesic error / sqrt(area) over pairs (median in brackets); `sym`: the lower of",
        "direct and mirrored ground truth per pair.  Landmarks: template lines "
        f"{result['landmark_template_lines']} (FPS on {result['landmark_shape']}).",
        "",
        "| method | init | init (sym) | + ZoomOut | + ZoomOut (sym) | init s/pair | ZoomOut s |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in METHODS:

        def cell(key: str, fmt: str = ".4f") -> str:
            return f"{s[key]['mean']:{fmt}} ({s[key]['median']:{fmt}})"

        rows.append(
            f"| {m} | {cell(f'{m}_init_err')} | {cell(f'{m}_init_sym_err')} | "
            f"{cell(f'{m}_zoomout_err')} | {cell(f'{m}_zoomout_sym_err')} | "
            f"{cell(f'{m}_init_s', '.2f')} | {cell(f'{m}_zoomout_s', '.2f')} |"
        )
    f = s["features_s_per_shape"]
    rows += [
        "",
        f"Per-shape features (WKS + operators): {f['mean']:.2f} s mean; "
        f"BLAS threads: {result.get('blas_threads', 'default')}.",
        "",
    ]
    return "\n".join(rows)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default_data = Path(os.environ.get("CZO_DATA", Path(__file__).parents[2] / "shared/data"))
    parser.add_argument("--data", type=Path, default=default_data / "faust_r")
    parser.add_argument("--out", type=Path, required=True)
    parser.add_argument("--n-pairs", type=int, default=0, help="first N test pairs (0: all)")
    parser.add_argument("--landmark-shape", default="tr_reg_000")
    parser.add_argument(
        "--blas-threads",
        type=int,
        default=1,
        help="BLAS threads (1: timings least disturbed by other jobs on shared cores)",
    )
    args = parser.parse_args()
    with threadpool_limits(args.blas_threads):
        result = run(args)
    result["blas_threads"] = args.blas_threads
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "bench_init.json").write_text(json.dumps(result, indent=1), encoding="utf-8")
    (args.out / "bench_init.md").write_text(markdown(result), encoding="utf-8")
    print(markdown(result))


if __name__ == "__main__":
    main()
