"""czo against pyFM 1.3.1 side by side (``make bench-peers``), with czo's stage profile.

On the same inputs, back to back, each tool in its own process:

* ``camel_gallop`` (10 shapes, the 30 given maps), TOSCA_r ``horse`` and ``centaur``
  (``WKSini_direct`` initial maps): czo's CZO-iso (:class:`czo.sync.consistent.ConsistentZoomOut`)
  against pyFM's ``FMN`` isometric (``bench/peers_pyfm.py network``), czo both with its
  defaults and with :data:`FAST_PARAMS` (the accuracy-for-speed trade of its defaults,
  side by side);
* ``camel_gallop`` pairwise ZoomOut on every given edge: czo's
  :class:`czo.baselines.ZoomOutNetwork` against pyFM's ``mesh_zoomout_refine_p2p``.

Same eigenbases (czo's, written once and read by both), same farthest-point samples, same
initial maps, same schedule (``k`` 20 -> 100 step 5, 1000 samples), dense output maps of the
given edges included in each tool's time.  pyFM runs once with ``OMP/MKL/OPENBLAS_NUM_THREADS``
1 and once with 2 (stopped once it takes ``SLOW_FACTOR`` times the faster); the faster is its
time.  Wall and CPU seconds are measured inside each worker around the refinement (process
start, imports and loading excluded).

Both tools' maps are measured by the same engine (:func:`czo.evaluation.evaluate.evaluate`):
pyFM's final dense embeddings ``Phi_i CCLB_i`` go into a :class:`czo.sync.result.CZOResult`,
whose maps are Eq. (5) like pyFM's ``compute_p2p`` (the share of vertices on which they equal
pyFM's own maps is reported).  Error on 1000 seeded ground-truth points per test pair,
bijectivity on every vertex of the evaluated pairs (test pairs; on camel the given edges),
3-cycle error around 30 seeded random 3-cycles; all ``x 10^-3``.

czo's per-stage seconds (:attr:`czo.sync.result.CZOResult.history`) on camel_gallop and horse
are printed beside each stage's floor (``bench/profile_czo.py``).

Writes ``OUT/peers.json`` and ``OUT/peers.md``; the inputs and raw outputs go to
``OUT/peers/``.  Usage::

    python bench/peers.py --out bench_out --pyfm-python bench_out/peers_venv/bin/python

Not run by the tests.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from profile_czo import (  # noqa: E402
    PEAK_FLOPS,
    STAGES,
    measure_bandwidth,
    measure_gemm,
    stage_floors,
    stage_of,
    stage_work,
)

K_INIT, K_FINAL, STEP, N_SAMPLES = 20, 100, 5, 1000
FAST_PARAMS = {"latent_truncation": "hybrid", "final_iterations": 0}
"""czo's "fast" row: the session-3 defaults (no second reading, no final iterations)."""
MAX_GT_POINTS, N_CYCLES, SEED = 1000, 30, 0
# A pyFM run slower than this many times its fastest thread setting so far is stopped.
SLOW_FACTOR = 3.0
THREAD_VARS = ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")
# (label, dataset folder, initial maps, collection or None, profiled)
DATASETS = (
    ("camel_gallop", "camel_gallop", "given", None, True),
    ("tosca_r horse", "tosca_r", "WKSini_direct", "horse", True),
    ("tosca_r centaur", "tosca_r", "WKSini_direct", "centaur", False),
)


def write_inputs(path: Path, data: Path, folder: str, init: str, coll: str | None) -> dict:
    """czo's bases, samples and the initial maps of one collection as one ``.npz``.

    Returns the collection's description: names, given edges and test pairs (indices).
    """
    from czo.datasets.described import load_dataset
    from czo.geometry.shape import prepare_shapes

    ds = load_dataset(data / folder)
    names = ds.collections[coll] if coll is not None else list(ds.collections.values())[0]
    inside = set(names)
    named_edges = [(a, b) for a, b in ds.init_edges(init) if a in inside and b in inside]
    used = {v for e in named_edges for v in e}
    names = [n for n in names if n in used]
    idx = {n: t for t, n in enumerate(names)}
    shapes = prepare_shapes(
        [ds.load_mesh(n) for n in names], K_FINAL, n_samples=N_SAMPLES, seed=SEED
    )
    edges = [(idx[a], idx[b]) for a, b in named_edges]
    maps = [np.asarray(ds.init_map(init, a, b), dtype=np.int64) for a, b in named_edges]
    arrays = {
        "n_shapes": np.array(len(names)),
        "names": np.array(names),
        "data": np.array(str(data / folder)),
        "edges": np.array(edges, dtype=np.int64),
        "map_offsets": np.concatenate([[0], np.cumsum([len(m) for m in maps])]),
        "maps": np.concatenate(maps),
        "k_init": np.array(K_INIT),
        "k_final": np.array(K_FINAL),
        "step": np.array(STEP),
    }
    for t, s in enumerate(shapes):
        arrays |= {
            f"evecs_{t}": s.basis.evecs[:, :K_FINAL],
            f"evals_{t}": s.basis.evals[:K_FINAL],
            f"mass_{t}": s.basis.mass,
            f"samples_{t}": s.samples,
        }
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **arrays)
    pairs = edges
    if ds.pairs is not None:
        pairs = [(idx[a], idx[b]) for a, b in ds.pairs if a in idx and b in idx]
    return {
        "names": names,
        "edges": edges,
        "pairs": pairs,
        "has_gt": ds.gt_kind is not None,
        "n_vertices": [s.n_vertices for s in shapes],
    }


def _load_czo_inputs(path: str):
    """Shapes (czo's bases from the inputs file), the network, edges, schedule."""
    from dataclasses import replace

    from czo.datasets.described import load_dataset
    from czo.geometry.mesh import unit_area
    from czo.geometry.shape import Shape
    from czo.geometry.spectral import Basis
    from czo.maps.network import MapNetwork

    z = np.load(path)
    ds = load_dataset(str(z["data"]))
    names = [str(v) for v in z["names"]]
    shapes = []
    for t, name in enumerate(names):
        basis = Basis(z[f"evals_{t}"], z[f"evecs_{t}"], z[f"mass_{t}"])
        mesh = replace(unit_area(ds.load_mesh(name)), name=name)
        shapes.append(Shape(mesh, basis, z[f"samples_{t}"]))
    edges = [tuple(int(v) for v in e) for e in z["edges"]]
    off = z["map_offsets"]
    maps = {e: z["maps"][off[t] : off[t + 1]] for t, e in enumerate(edges)}
    return shapes, MapNetwork.from_shapes(shapes, maps), edges


def czo_worker(mode: str, inputs: str, out: str) -> None:
    """czo's side: CZO-iso (``network``) or ZoomOut per edge (``zoomout``); writes ``out``."""
    from czo.baselines import ZoomOutNetwork
    from czo.sync.consistent import ConsistentZoomOut

    shapes, network, edges = _load_czo_inputs(inputs)
    sched = dict(k_init=K_INIT, k_final=K_FINAL, step=STEP)
    t0, c0 = time.perf_counter(), time.process_time()
    if mode == "zoomout":
        res = ZoomOutNetwork(**sched).fit(shapes, network)
        maps = [res.maps[e] for e in edges]
        np.savez(
            out,
            wall_s=time.perf_counter() - t0,
            cpu_s=time.process_time() - c0,
            maps=np.concatenate(maps),
        )
        return
    fast = FAST_PARAMS if mode == "network-fast" else {}
    res = ConsistentZoomOut(iso=True, seed=SEED, **sched, **fast).fit(shapes, network)
    fit_wall = time.perf_counter() - t0
    by_edge = res.edge_maps(edges)  # both directions of a pair at once (pruned by patches)
    maps = [by_edge[e] for e in edges]
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    stages = sorted({s for rec in res.history for s in rec.seconds})
    arrays = {
        "wall_s": wall,
        "cpu_s": cpu,
        "fit_wall_s": fit_wall,
        "dense_maps_s": wall - fit_wall,
        "maps": np.concatenate(maps),
        "history_k": np.array([rec.k for rec in res.history]),
        "selected_truncation": str(res.params.get("selected_truncation", "")),
        "stages": np.array(stages),
        "history_seconds": np.array(
            [[rec.seconds.get(s, 0.0) for s in stages] for rec in res.history]
        ),
    }
    for t, (emb, Y) in enumerate(zip(res.embeddings, res.cclb, strict=True)):
        arrays[f"emb_{t}"] = emb
        arrays[f"cclb_{t}"] = Y
    np.savez(out, **arrays)


def _run(cmd: list[str], threads: int | None = None, timeout: float | None = None) -> bool:
    """Run a worker; ``False`` when it was stopped after ``timeout`` seconds."""
    env = dict(os.environ)
    if threads is not None:
        env |= dict.fromkeys(THREAD_VARS, str(threads))
    try:
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=timeout)
    except subprocess.TimeoutExpired:
        return False
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{proc.stdout}\n{proc.stderr}")
    return True


def _run_tool(tool, mode, inputs, out, pyfm_python="", threads=None, timeout=None):
    """One worker run in its own process: its ``.npz`` (``None`` when stopped after
    ``timeout`` seconds) and the load average before it."""
    load = os.getloadavg()[0]
    if tool == "czo":
        cmd = [sys.executable, str(Path(__file__).resolve()), "_czo", mode, str(inputs), str(out)]
    else:
        cmd = [pyfm_python, str(HERE / "peers_pyfm.py"), mode, str(inputs), str(out)]
    if not _run(cmd, threads, timeout):
        return None, load
    return dict(np.load(out)), load


def _maps_by_edge(flat: np.ndarray, edges, n_vertices) -> dict:
    out, at = {}, 0
    for i, j in edges:
        out[(i, j)] = flat[at : at + n_vertices[i]]
        at += n_vertices[i]
    return out


def _embedding_result(raw: dict, names: list[str], label: str):
    from czo.sync.result import CZOResult

    n = len(names)
    emb = [np.asarray(raw[f"emb_{t}"], dtype=np.float64) for t in range(n)]
    cclb = [np.asarray(raw[f"cclb_{t}"], dtype=np.float64) for t in range(n)]
    return CZOResult(names=names, embeddings=emb, cclb=cclb, params={"tool": label})


def _measure(results: dict, desc: dict, data: Path, folder: str) -> dict:
    """Error, bijectivity and 3-cycle error (``x 10^-3``) of each result, one engine for all."""
    from czo.datasets.described import load_dataset
    from czo.evaluation.evaluate import GroundTruth, evaluate

    ds = load_dataset(data / folder)
    names = desc["names"]
    meshes = [ds.load_mesh(n) for n in names]
    gt = GroundTruth.from_dataset(ds, names) if desc["has_gt"] else None
    rng = np.random.default_rng(SEED)
    cycles = [
        tuple(int(v) for v in rng.choice(len(names), 3, replace=False)) for _ in range(N_CYCLES)
    ]
    evals = evaluate(
        results,
        meshes,
        desc["pairs"],
        gt,
        cycles=cycles,
        max_gt_points=MAX_GT_POINTS,
        seed=SEED,
    )

    def milli(v):
        return None if v is None else 1e3 * v

    return {
        label: {
            "error": milli(ev.mean_error),
            "bijectivity": milli(ev.mean_bijectivity),
            "cycle": milli(ev.mean_cycle),
            "n_cycles": len(ev.cycles),
        }
        for label, ev in evals.items()
    }


def _timed(raw: dict, load: float) -> dict:
    return {"wall_s": float(raw["wall_s"]), "cpu_s": float(raw["cpu_s"]), "load_before": load}


def compare(label, folder, init, coll, args, workdir: Path) -> dict:
    """Both tools on one collection (and ZoomOut per edge on camel); the entry of peers.json."""
    from czo.maps.result import EdgeMapsResult

    say(f"{label}: inputs")
    inputs = workdir / f"{label.replace(' ', '_')}_inputs.npz"
    desc = write_inputs(inputs, args.data, folder, init, coll)
    tag = label.replace(" ", "_")
    entry: dict = {
        "n_shapes": len(desc["names"]),
        "n_edges": len(desc["edges"]),
        "n_pairs": len(desc["pairs"]),
    }
    say(f"{label}: czo CZO-iso")
    czo_raw, load = _run_tool("czo", "network", inputs, workdir / f"{tag}_czo.npz")
    say(f"{label}: czo CZO-iso, fast settings")
    fast_raw, fast_load = _run_tool("czo", "network-fast", inputs, workdir / f"{tag}_czo_fast.npz")
    for tool, raw, before in (("czo", czo_raw, load), ("czo_fast", fast_raw, fast_load)):
        entry[tool] = _timed(raw, before) | {
            "fit_wall_s": float(raw["fit_wall_s"]),
            "dense_maps_s": float(raw["dense_maps_s"]),
            "selected_truncation": str(raw["selected_truncation"]) or None,
        }
    entry["pyfm"], pyfm_raw = _pyfm_runs(label, "network", inputs, workdir, tag, args)
    results = {
        "czo": _embedding_result(czo_raw, desc["names"], "czo"),
        "czo_fast": _embedding_result(fast_raw, desc["names"], "czo_fast"),
        "pyfm": _embedding_result(pyfm_raw, desc["names"], "pyfm"),
    }
    own = _maps_by_edge(pyfm_raw["maps"], desc["edges"], desc["n_vertices"])
    agree = [np.mean(results["pyfm"].p2p(i, j) == own[(i, j)]) for i, j in desc["edges"]]
    entry["pyfm"]["own_maps_agreement_min"] = float(min(agree))
    entry["pyfm"]["refine_wall_s"] = float(pyfm_raw["refine_wall_s"])
    say(f"{label}: evaluating")
    metrics = _measure(results, desc, args.data, folder)
    for tool in ("czo", "czo_fast", "pyfm"):
        entry[tool] |= metrics[tool]
    entry["ratio_wall"] = entry["pyfm"]["wall_s"] / entry["czo"]["wall_s"]
    entry["ratio_cpu"] = entry["pyfm"]["cpu_s"] / entry["czo"]["cpu_s"]
    entry["ratio_wall_fast"] = entry["pyfm"]["wall_s"] / entry["czo_fast"]["wall_s"]
    entry["ratio_cpu_fast"] = entry["pyfm"]["cpu_s"] / entry["czo_fast"]["cpu_s"]
    entry["_czo_raw"] = czo_raw
    entry["_desc"] = desc
    if label == "camel_gallop":
        say(f"{label}: ZoomOut per edge, czo")
        zo_czo, load = _run_tool("czo", "zoomout", inputs, workdir / f"{tag}_zo_czo.npz")
        zo = {"czo": _timed(zo_czo, load)}
        zo["pyfm"], zo_pyfm = _pyfm_runs(label, "zoomout", inputs, workdir, tag + "_zo", args)
        nv = tuple(desc["n_vertices"])
        zres = {
            tool: EdgeMapsResult(
                names=desc["names"],
                maps=_maps_by_edge(raw["maps"], desc["edges"], nv),
                n_vertices=nv,
            )
            for tool, raw in (("czo", zo_czo), ("pyfm", zo_pyfm))
        }
        zm = _measure(zres, desc, args.data, folder)
        n_e = len(desc["edges"])
        for tool in ("czo", "pyfm"):
            zo[tool] |= zm[tool] | {"wall_s_per_edge": zo[tool]["wall_s"] / n_e}
        zo["ratio_wall"] = zo["pyfm"]["wall_s"] / zo["czo"]["wall_s"]
        zo["ratio_cpu"] = zo["pyfm"]["cpu_s"] / zo["czo"]["cpu_s"]
        entry["zoomout"] = zo
    return entry


def _pyfm_runs(label, mode, inputs, workdir, tag, args):
    """pyFM at each thread count; the fastest run's timings (all recorded) and outputs.

    A run is stopped once it takes ``SLOW_FACTOR`` times the fastest so far (recorded as
    ``stopped_after_s``): oversubscribed BLAS threads made some runs 6-12x slower.
    """
    runs, raws = {}, {}
    best = None
    for threads in args.pyfm_threads:
        say(f"{label}: pyFM {mode}, {threads} thread(s)")
        out = workdir / f"{tag}_pyfm_{mode}_t{threads}.npz"
        limit = None if best is None else max(60.0, SLOW_FACTOR * runs[best]["wall_s"])
        raw, load = _run_tool("pyfm", mode, inputs, out, args.pyfm_python, threads, limit)
        if raw is None:
            runs[str(threads)] = {"wall_s": None, "stopped_after_s": limit, "load_before": load}
            continue
        runs[str(threads)] = _timed(raw, load)
        raws[str(threads)] = raw
        if best is None or runs[str(threads)]["wall_s"] < runs[best]["wall_s"]:
            best = str(threads)
    return {
        **runs[best],
        "best_threads": int(best),
        "by_threads": runs,
        "version": str(raws[best]["version"]),
    }, raws[best]


def profile(entry: dict, bandwidth: float, gemm_flops: float) -> dict:
    """czo's seconds per stage (summed over the dimensions) beside each stage's floor, at
    :data:`PEAK_FLOPS` (the project machine's quiet float64 GEMM on both cores) and at
    ``gemm_flops`` (this run's measured GEMM), so that a slower machine's stages are not
    read as far from their floor."""
    from czo.sync.voting import three_cycles

    raw, desc = entry["_czo_raw"], entry["_desc"]
    ks = [int(k) for k in raw["history_k"]]
    stages = [str(s) for s in raw["stages"]]
    seconds: dict[str, float] = {}
    for t, row in enumerate(raw["history_seconds"]):
        for stage, sec in zip(stages, row, strict=True):
            key = stage_of(stage, t, ks)
            seconds[key] = seconds.get(key, 0.0) + float(sec)
    seconds["dense maps"] = float(raw["dense_maps_s"])
    edges = sorted(set(desc["edges"]) | {(j, i) for i, j in desc["edges"]})
    n_cyc = len(three_cycles(edges, max_cycles_per_edge=50, seed=SEED))
    select = "select" in stages
    work = stage_work(desc["n_vertices"], N_SAMPLES, edges, desc["edges"], ks, n_cyc, select=select)
    floors = stage_floors(work, bandwidth=bandwidth)
    here = stage_floors(work, peak_flops=gemm_flops, bandwidth=bandwidth)
    rows = {}
    for stage in STAGES:
        flops, nbytes = work[stage]
        sec = float(seconds.get(stage, 0.0))
        rows[stage] = {
            "seconds": sec,
            "gflop": flops / 1e9,
            "gbyte": nbytes / 1e9,
            "floor_s": floors[stage],
            "x_floor": sec / floors[stage] if floors[stage] > 0 else None,
            "floor_measured_s": here[stage],
            "x_floor_measured": sec / here[stage] if here[stage] > 0 else None,
        }
    fit_total = float(raw["fit_wall_s"])
    rows["other (untimed in fit)"] = {
        "seconds": fit_total - sum(float(v) for k, v in seconds.items() if k != "dense maps"),
        "gflop": None,
        "gbyte": None,
        "floor_s": None,
        "x_floor": None,
        "floor_measured_s": None,
        "x_floor_measured": None,
    }
    return {
        "n_cycles_per_k": n_cyc,
        "n_iterations": len(ks),
        "stages": rows,
        "total_s": float(raw["wall_s"]),
    }


def _fmt(v, digits=1):
    return "–" if v is None else f"{v:.{digits}f}"


def write_markdown(report: dict, path: Path) -> None:
    m = report["machine"]
    lines = [
        "# czo against pyFM side by side (`make bench-peers`)",
        "",
        f"{m['cores']} cores; load average before the run {m['load_before']:.2f}; GEMM "
        f"{m['gemm_gflops']:.0f} GFLOP/s measured (floors use {PEAK_FLOPS / 1e9:.0f}); "
        f"memory {m['bandwidth_gbs']:.1f} GB/s (stream copy). pyFM {report['pyfm_version']}. "
        "k 20 -> 100 step 5, 1000 samples, dense output maps of the given edges included. "
        "Errors x 10^-3.",
        "",
        "| dataset | tool | wall (s) | CPU (s) | error | bijectivity | 3-cycle |",
        "|---|---|---|---|---|---|---|",
    ]
    for label, e in report["datasets"].items():
        for tool in ("czo", "czo_fast", "pyfm"):
            t = e[tool]
            name = {
                "czo": f"czo (defaults; chose {t.get('selected_truncation')})",
                "czo_fast": "czo fast (hybrid, no final iterations)",
            }.get(tool, f"pyFM FMN ({t.get('best_threads')} thr.)")
            lines.append(
                f"| {label} | {name} | {t['wall_s']:.2f} | {t['cpu_s']:.2f} | "
                f"{_fmt(t['error'])} | {_fmt(t['bijectivity'])} | {_fmt(t['cycle'])} |"
            )
        lines.append(
            f"| {label} | **pyFM / czo** | **{e['ratio_wall']:.2f}x** | "
            f"**{e['ratio_cpu']:.2f}x** | | | |"
        )
        lines.append(
            f"| {label} | **pyFM / czo fast** | **{e['ratio_wall_fast']:.2f}x** | "
            f"**{e['ratio_cpu_fast']:.2f}x** | | | |"
        )
    zo = report["datasets"]["camel_gallop"].get("zoomout")
    if zo is not None:
        lines += [
            "",
            "Pairwise ZoomOut on the 30 given camel_gallop edges:",
            "",
            "| tool | wall (s) | s / edge | CPU (s) | bijectivity | 3-cycle |",
            "|---|---|---|---|---|---|",
        ]
        for tool in ("czo", "pyfm"):
            t = zo[tool]
            name = "czo ZoomOutNetwork" if tool == "czo" else f"pyFM ({t['best_threads']} thr.)"
            lines.append(
                f"| {name} | {t['wall_s']:.2f} | {t['wall_s_per_edge']:.3f} | "
                f"{t['cpu_s']:.2f} | {_fmt(t['bijectivity'])} | {_fmt(t['cycle'])} |"
            )
        lines.append(
            f"| **pyFM / czo** | **{zo['ratio_wall']:.2f}x** | | **{zo['ratio_cpu']:.2f}x** | | |"
        )
    lines += ["", "pyFM by thread count (wall / CPU s):", ""]
    for label, e in report["datasets"].items():
        runs = [(f"{label}", e["pyfm"])]
        if "zoomout" in e:
            runs.append((f"{label} ZoomOut", e["zoomout"]["pyfm"]))
        for name, t in runs:
            by = ", ".join(
                f"{th} thr. {r['wall_s']:.2f} / {r['cpu_s']:.2f}"
                if r["wall_s"] is not None
                else f"{th} thr. stopped after {r['stopped_after_s']:.0f} s"
                for th, r in t["by_threads"].items()
            )
            lines.append(f"- {name}: {by}")
    for label, p in report["profile"].items():
        lines += [
            "",
            f"czo CZO-iso stages on {label} (summed over the {p['n_iterations']} iterations; "
            "floor = max(flops /"
            f" {PEAK_FLOPS / 1e9:.0f} GFLOP/s, bytes / {m['bandwidth_gbs']:.1f} GB/s), and"
            f" at this run's measured {m['gemm_gflops']:.0f} GFLOP/s; "
            f"{p['n_cycles_per_k']} 3-cycles per dimension):",
            "",
            "| stage | seconds | GFLOP | GB | floor (s) | x floor | floor here (s) "
            "| x floor here |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for stage, r in p["stages"].items():
            lines.append(
                f"| {stage} | {r['seconds']:.3f} | {_fmt(r['gflop'], 2)} | {_fmt(r['gbyte'], 2)} "
                f"| {_fmt(r['floor_s'], 3)} | {_fmt(r['x_floor'], 1)} "
                f"| {_fmt(r['floor_measured_s'], 3)} | {_fmt(r['x_floor_measured'], 1)} |"
            )
    path.write_text("\n".join(lines) + "\n")


def say(text: str) -> None:
    print(f"[peers {time.strftime('%H:%M:%S')}] {text}", flush=True)


def main(argv: list[str] | None = None) -> None:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "_czo":
        czo_worker(*argv[1:4])
        return
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, default=Path(os.environ.get("CZO_DATA", "../shared/data")))
    ap.add_argument("--out", type=Path, default=Path("bench_out"))
    ap.add_argument("--pyfm-python", default="bench_out/peers_venv/bin/python")
    ap.add_argument("--pyfm-threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--only", nargs="+", help="dataset labels to run (default: all)")
    args = ap.parse_args(argv)
    if not Path(args.pyfm_python).exists():
        raise SystemExit(f"no pyFM environment at {args.pyfm_python}: run `make bench-peers`")
    workdir = args.out / "peers"
    workdir.mkdir(parents=True, exist_ok=True)
    from czo.parallel import n_cores

    load = os.getloadavg()[0]
    bandwidth = measure_bandwidth()
    report = {
        "machine": {
            "cores": n_cores(),
            "load_before": load,
            "gemm_gflops": measure_gemm() / 1e9,
            "bandwidth_gbs": bandwidth / 1e9,
            "python": platform.python_version(),
        },
        "params": {
            "k_init": K_INIT,
            "k_final": K_FINAL,
            "step": STEP,
            "n_samples": N_SAMPLES,
            "max_gt_points": MAX_GT_POINTS,
            "n_cycles": N_CYCLES,
            "seed": SEED,
        },
        "datasets": {},
        "profile": {},
    }
    for label, folder, init, coll, profiled in DATASETS:
        if args.only and label not in args.only and label.split()[-1] not in args.only:
            continue
        entry = compare(label, folder, init, coll, args, workdir)
        if profiled:
            gemm = report["machine"]["gemm_gflops"] * 1e9
            report["profile"][label] = profile(entry, bandwidth, gemm)
        entry.pop("_czo_raw")
        entry.pop("_desc")
        report["datasets"][label] = entry
        report["pyfm_version"] = entry["pyfm"]["version"]
        (args.out / "peers.json").write_text(json.dumps(report, indent=1))
    write_markdown(report, args.out / "peers.md")
    say(f"wrote {args.out / 'peers.json'} and {args.out / 'peers.md'}")
    print((args.out / "peers.md").read_text())


if __name__ == "__main__":
    main()
