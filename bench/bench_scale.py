"""``make bench-scale``: CZO-iso end to end on generated collections of growing size.

For every size ``n`` (default 10, 100, 1000 shapes of about 2000 vertices,
:func:`czo.datasets.synthetic.make_collection`, exact ground truth), in a fresh process so
that the peak memory is its own:

* eigenbases (``K = 100``, 1000 farthest-point samples, no cache): stage ``bases``;
* topology: the 6 nearest shapes by shape DNA (:func:`czo.maps.topology.knn_graph`), both
  directions; initial maps from the generator: 20 % of the directed edges badly wrong
  (:meth:`~czo.datasets.synthetic.SyntheticCollection.rotated_map`, 1.2 rad about the long
  axis), the others noisy (:meth:`~czo.datasets.synthetic.SyntheticCollection.noisy_map`,
  0.05);
* CZO-iso (20 -> 100 step 5): stages ``encode``, ``voting``, ``latent`` and ``nn`` (the
  result's ``encode``, ``voting``, ``cclb`` and ``p2p`` seconds); ``total`` is bases plus
  the whole refinement;
* errors of the initial maps and of CZO-iso against the generator's ground truth: mean
  geodesic distance (heat method) on the target between the image and the true image,
  over 300 seeded directed edges and 200 seeded vertices each (shapes have unit area, so
  this is the error / sqrt(area)).

Then the latent step alone (:func:`czo.sync.latent.latent_eigenvectors`, ``k = 100``, cold
start: no previous dimension to start from, unlike inside CZO-iso) on generated functional-map
networks of 1000 and 10,000 shapes (``n k = 10^5, 10^6``): 6 nearest neighbours of random
points in ``R^4``; ``C_ab = S_b (I + N_ab) S_a`` with random sign matrices ``S`` and
noise ``N`` growing with frequency, 20 % of the edges a wrong permutation with weight 0.05.

Writes ``OUT/scale.json`` (shape below, kept stable so that runs compare over time),
``OUT/scale.md`` (tables) and ``OUT/scale.png`` (time per shape against ``n``)::

    {"runs": [{"n_shapes", "n_vertices", "n_edges", "seconds": {"bases", "encode", "voting",
               "latent", "nn", "total"}, "peak_rss_gb", "error_initial", "error",
               "latent_per_k": {k: seconds}, "latent_per_iteration": [[k, seconds]],
               "latent_iterations": [iterations], "peak_rss_all_gb"}],
     "latent_only": [{"n_shapes", "k", "seconds", "peak_rss_gb", "cpu_seconds",
                      "iterations", "dtype", "peak_rss_all_gb"}]}

``peak_rss_gb`` is the run's own process (``ru_maxrss``); ``peak_rss_all_gb`` the peak of
that process's and its worker processes' resident memory summed (the eigenbases run in one
worker process per core), sampled every 0.1 s: what the run needs of the machine.
(``latent_per_k``, ``cpu_seconds``, ``iterations`` and ``dtype`` were added after the first
runs, ``peak_rss_all_gb`` in session 11, ``latent_per_iteration`` in session 19 and
``latent_iterations`` in session 20; the other keys keep their meaning.  Since session 4
``latent_per_k`` sums the iterations at each ``k``, ``k_final``'s three final iterations
included; ``latent_per_iteration`` keeps them apart.  ``latent_iterations`` are the LOBPCG
iterations of each iteration's solve (0: solved densely), in the order of
``latent_per_iteration``: the part of its seconds that does not depend on the machine's
speed.)

Usage: ``python bench/bench_scale.py --out bench_out [--sizes 10,100,1000]
[--latent-sizes 1000,10000] [--latent-dtype float32]``.  Timings depend on the machine (the
table names its cores).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import threading
import time
from collections.abc import Iterator, Mapping
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

N_VERTICES = 2000
NEIGHBOURS = 6
BAD_FRACTION = 0.2
K = 100
N_EVAL_EDGES = 300
N_EVAL_POINTS = 200
SAMPLE_S = 0.1  # period of the memory sampling of a run's processes


def _peak_rss_gb() -> float:
    """Peak resident memory of this process (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 / 1e9


def _latent_per_iteration(history) -> list[list[float]]:
    """``[k, seconds]`` of the latent step of every iteration, in order (one solve each when
    one reading runs: the per-solve reading of issue 14's 10 s)."""
    return [[h.k, h.seconds["cclb"]] for h in history]


def _latent_iterations(history) -> list[int | None]:
    """LOBPCG iterations of every iteration's latent solve, in order (0: solved densely)."""
    return [h.latent_iterations for h in history]


def _latent_per_k(history) -> dict[int, float]:
    """Latent-step seconds by dimension, the iterations at one ``k`` summed (``k_final``:
    the schedule's last and the final iterations)."""
    out: dict[int, float] = {}
    for h in history:
        out[h.k] = out.get(h.k, 0.0) + h.seconds["cclb"]
    return out


def run_size(n_shapes: int, seed: int = 0) -> dict:
    """One end-to-end run (module docstring); returns its ``runs`` record."""
    from czo.datasets.synthetic import make_collection
    from czo.evaluation.metrics import geodesic_error
    from czo.geometry.geodesic import GeodesicSolver
    from czo.geometry.shape import prepare_shapes
    from czo.maps.network import MapNetwork
    from czo.maps.topology import knn_graph
    from czo.parallel import n_cores
    from czo.sync.consistent import ConsistentZoomOut

    coll = make_collection(n_shapes, N_VERTICES, seed=seed)
    t0 = time.perf_counter()
    shapes = prepare_shapes(coll.meshes, K, cache=False)
    bases_s = time.perf_counter() - t0
    edges = knn_graph([s.basis for s in shapes], NEIGHBOURS)
    rng = np.random.default_rng(seed)
    bad = set(map(tuple, np.array(edges)[rng.random(len(edges)) < BAD_FRACTION].tolist()))

    def initial(e: tuple[int, int]) -> np.ndarray:
        if e in bad:
            return coll.rotated_map(*e, 1.2)
        return coll.noisy_map(*e, 0.05, np.random.default_rng([seed, *e]))

    with ThreadPoolExecutor(n_cores()) as pool:
        maps = dict(zip(edges, pool.map(initial, edges), strict=True))
    network = MapNetwork.from_shapes(shapes, maps)
    t0 = time.perf_counter()
    result = ConsistentZoomOut(iso=True).fit(shapes, network)
    refine_s = time.perf_counter() - t0
    sec = result.seconds

    pick = rng.choice(len(edges), min(N_EVAL_EDGES, len(edges)), replace=False)
    err_init, err = [], []
    for t in sorted(pick, key=lambda t: edges[t][1]):
        i, j = edges[t]
        pts = np.sort(rng.choice(shapes[i].n_vertices, N_EVAL_POINTS, replace=False))
        gt = coll.ground_truth(i, j)[pts]
        solver = GeodesicSolver(coll.meshes[j])
        p2p = np.zeros(shapes[i].n_vertices, dtype=np.int64)
        p2p[pts] = maps[(i, j)][pts]
        err_init.append(geodesic_error(coll.meshes[j], p2p, pts, gt, solver).mean())
        p2p[pts] = result.p2p(i, j, vertices=pts)
        err.append(geodesic_error(coll.meshes[j], p2p, pts, gt, solver).mean())
    return {
        "n_shapes": n_shapes,
        "n_vertices": N_VERTICES,
        "n_edges": len(edges),
        "seconds": {
            "bases": bases_s,
            "encode": sec["encode"],
            "voting": sec["voting"],
            "latent": sec["cclb"],
            "nn": sec.get("p2p", 0.0),
            "total": bases_s + refine_s,
        },
        "latent_per_k": _latent_per_k(result.history),
        "latent_per_iteration": _latent_per_iteration(result.history),
        "latent_iterations": _latent_iterations(result.history),
        "peak_rss_gb": _peak_rss_gb(),
        "error_initial": float(np.mean(err_init)),
        "error": float(np.mean(err)),
    }


class GeneratedFmaps(Mapping):
    """Functional maps of a generated network, ``{(a, b): C_ab (k, k)}`` float32 (half the
    memory of float64), both directions of every pair: ``C_ba = C_ab^T`` is a view of the
    one stored array."""

    def __init__(self, n_shapes: int, k: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        points = rng.random((n_shapes, 4))
        _, nb = cKDTree(points).query(points, NEIGHBOURS + 1)
        pairs = sorted(
            {(min(a, int(b)), max(a, int(b))) for a in range(n_shapes) for b in nb[a, 1:]}
        )
        signs = rng.choice([-1.0, 1.0], (n_shapes, k))
        level = 0.02 * (1 + 2 * (np.arange(k)[:, None] + np.arange(k)[None]) / k)
        self.maps: dict[tuple[int, int], np.ndarray] = {}
        self.weights: dict[tuple[int, int], float] = {}
        for a, b in pairs:
            r = np.random.default_rng([seed, a, b])
            wrong = r.random() < BAD_FRACTION
            if wrong:
                C = np.eye(k)[r.permutation(k)]
            else:
                C = np.eye(k) + level * r.standard_normal((k, k))
            C = signs[b][:, None] * C * signs[a][None, :]
            self.maps[(a, b)] = C.astype(np.float32)
            w = 0.05 if wrong else 1.0
            self.weights[(a, b)] = self.weights[(b, a)] = w

    def __getitem__(self, key: tuple[int, int]) -> np.ndarray:
        a, b = key
        return self.maps[key] if a < b else self.maps[(b, a)].T

    def __iter__(self) -> Iterator[tuple[int, int]]:
        return iter(self.weights)

    def __len__(self) -> int:
        return len(self.weights)


def run_latent(n_shapes: int, dtype: str, seed: int = 0) -> dict:
    """The latent step alone at ``k = 100``, from a cold start (no previous dimension), with
    the iterative solver's data (blocks of ``W``, preconditioner, workspaces) in ``dtype``."""
    from czo.sync.latent import latent_eigenvectors

    fmaps = GeneratedFmaps(n_shapes, K, seed)
    t0, c0 = time.perf_counter(), time.process_time()
    sol = latent_eigenvectors(
        fmaps, fmaps.weights, n_shapes, K, dense_max=0, dtype=np.dtype(dtype).type
    )
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    print(f"latent only, {n_shapes} shapes: {sol.iterations} LOBPCG iterations", file=sys.stderr)
    return {
        "n_shapes": n_shapes,
        "k": K,
        "seconds": seconds,
        "peak_rss_gb": _peak_rss_gb(),
        "cpu_seconds": cpu,
        "iterations": sol.iterations,
        "dtype": dtype,
    }


def _tree_rss_bytes(root: int) -> int:
    """Resident memory of process ``root`` and all its descendants (e.g. the worker processes
    of the eigenbases), summed (shared pages counted in each: an upper bound); Linux."""
    page = os.sysconf("SC_PAGE_SIZE")
    parent, rss = {}, {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()  # after the command name
        except OSError:  # the process ended meanwhile
            continue
        parent[int(entry.name)], rss[int(entry.name)] = int(fields[1]), int(fields[21]) * page
    tree, todo = set(), [root]
    while todo:
        pid = todo.pop()
        tree.add(pid)
        todo += [c for c, p in parent.items() if p == pid and c not in tree]
    return sum(rss.get(pid, 0) for pid in tree)


def _child(kind: str, n: int, dtype: str) -> dict:
    """Run one size in a fresh interpreter (its own peak memory); its record is stdout, with
    ``peak_rss_all_gb`` added: the peak of the interpreter's and its worker processes'
    summed resident memory, sampled every :data:`SAMPLE_S` seconds."""
    proc = subprocess.Popen(
        [sys.executable, __file__, "--child", kind, str(n), "--latent-dtype", dtype],
        stdout=subprocess.PIPE,
        text=True,
    )
    peak = [0]
    done = threading.Event()

    def sample() -> None:
        while not done.wait(SAMPLE_S):
            peak[0] = max(peak[0], _tree_rss_bytes(proc.pid))

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    out = proc.communicate()[0]
    done.set()
    sampler.join()
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} run with {n} shapes failed (exit {proc.returncode})")
    record = json.loads(out.strip().splitlines()[-1])
    record["peak_rss_all_gb"] = peak[0] / 1e9
    return record


def _at_k_final(ks: tuple, values) -> list:
    """The ``values`` of the iterations at the last dimension ``ks[-1]``, in order."""
    return [v for k, v in zip(ks, values, strict=True) if k == ks[-1]]


def _lobpcg_cell(ks: tuple, run: dict) -> str:
    """A table cell: the run's LOBPCG iterations in all and at ``k_final``, or a dash for
    records from before ``latent_iterations`` or without a count for every iteration."""
    its = run.get("latent_iterations")
    if not its or any(i is None for i in its):
        return "–"
    return f"{sum(its)}; {', '.join(str(i) for i in _at_k_final(ks, its))}"


def _gb(value: float | None) -> str:
    """A table cell: ``value`` GB, or a dash for records from before the key existed."""
    return "–" if value is None else f"{value:.2f}"


def format_tables(report: dict, cores: int) -> str:
    """Markdown tables of a ``scale.json`` report."""
    lines = [
        f"CZO-iso end to end on generated collections ({cores} cores; seconds)",
        "",
        "| shapes | vertices | edges | bases | encode | voting | latent | nn | total | "
        "s / shape | peak GB | peak GB, all processes | error initial | error |",
        "|" + "---|" * 14,
    ]
    for r in report["runs"]:
        s = r["seconds"]
        lines.append(
            f"| {r['n_shapes']} | {r['n_vertices']} | {r['n_edges']} | {s['bases']:.1f} | "
            f"{s['encode']:.1f} | {s['voting']:.1f} | {s['latent']:.1f} | {s['nn']:.1f} | "
            f"{s['total']:.1f} | {s['total'] / r['n_shapes']:.2f} | {r['peak_rss_gb']:.2f} | "
            f"{_gb(r.get('peak_rss_all_gb'))} | {1e3 * r['error_initial']:.1f}e-3 | "
            f"{1e3 * r['error']:.1f}e-3 |"
        )
    timed = [r for r in report["runs"] if r.get("latent_per_iteration")]
    if timed:
        title = "Latent step per iteration (seconds; at k_final: the schedule's last "
        lines += ["", title + "iteration and the final ones, in order)", ""]
        lines += [
            "| shapes | iterations | mean | largest (at k) | at k_final | "
            "LOBPCG iterations: all; at k_final |",
            "|---|---|---|---|---|---|",
        ]
    for r in timed:
        ks, secs = zip(*r["latent_per_iteration"], strict=True)
        worst = int(np.argmax(secs))
        last = ", ".join(f"{t:.1f}" for t in _at_k_final(ks, secs))
        lines.append(
            f"| {r['n_shapes']} | {len(secs)} | {np.mean(secs):.1f} | "
            f"{secs[worst]:.1f} ({ks[worst]}) | {last} | {_lobpcg_cell(ks, r)} |"
        )
    lines += ["", "Latent step alone (k = 100, cold start)", ""]
    lines += [
        "| shapes | n k | solver data | iterations | seconds | CPU seconds | peak GB | "
        "peak GB, all processes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in report["latent_only"]:
        lines.append(
            f"| {r['n_shapes']} | {r['n_shapes'] * r['k']} | {r['dtype']} | "
            f"{r['iterations']} | {r['seconds']:.1f} | {r['cpu_seconds']:.1f} | "
            f"{r['peak_rss_gb']:.2f} | {_gb(r.get('peak_rss_all_gb'))} |"
        )
    return "\n".join(lines) + "\n"


def plot(report: dict, cores: int, path: Path) -> None:
    """Time per shape (total and per stage) against the number of shapes."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = report["runs"]
    n = np.array([r["n_shapes"] for r in runs])
    fig, ax = plt.subplots(figsize=(6, 4))
    for stage in ("total", "bases", "encode", "voting", "latent", "nn"):
        ax.plot(n, [r["seconds"][stage] / r["n_shapes"] for r in runs], "o-", label=stage)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("shapes")
    ax.set_ylabel("seconds per shape")
    ax.set_title(f"CZO-iso, {N_VERTICES} vertices per shape, {cores} cores")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--out", default="bench_out", help="output folder (bench_out)")
    p.add_argument("--sizes", default="10,100,1000", help="collection sizes (10,100,1000)")
    p.add_argument("--latent-sizes", default="1000,10000", help="latent-only sizes")
    p.add_argument(
        "--latent-dtype",
        default="float32",
        choices=("float32", "float64"),
        help="precision of the latent solver's data in the latent-only runs (float32)",
    )
    p.add_argument("--child", nargs=2, metavar=("KIND", "N"), help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.child:
        kind, n = args.child[0], int(args.child[1])
        print(json.dumps(run_size(n) if kind == "run" else run_latent(n, args.latent_dtype)))
        return 0
    from czo.io.atomic import atomic_write_text
    from czo.parallel import n_cores

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    report: dict = {"runs": [], "latent_only": []}
    for n in (int(x) for x in args.sizes.split(",") if x):
        report["runs"].append(_child("run", n, args.latent_dtype))
        print(f"{n} shapes: {report['runs'][-1]}", flush=True)
    for n in (int(x) for x in args.latent_sizes.split(",") if x):
        report["latent_only"].append(_child("latent", n, args.latent_dtype))
        print(f"latent only, {n} shapes: {report['latent_only'][-1]}", flush=True)
    atomic_write_text(out / "scale.json", json.dumps(report, indent=1) + "\n")
    atomic_write_text(out / "scale.md", format_tables(report, n_cores()))
    if report["runs"]:  # a latent-only run has nothing to plot
        plot(report, n_cores(), out / "scale.png")
    print(format_tables(report, n_cores()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
