"""Side-by-side benchmark of refinement methods on a dataset described by ``dataset.toml``.

:func:`run_benchmark` runs every method on the same initial maps, collection by
collection, and evaluates on the dataset's test pairs (or on every input edge when the
dataset names none):

* ``error``: mean normalised geodesic error to the ground truth (Sec. 6), on a seeded
  subset of at most ``max_gt_points`` ground-truth points per pair (the same points for
  every method; all points when ``None``); heat-method geodesics for dense (template)
  ground truth, exact polyhedral ones for landmarks;
* ``symmetric_error``: the same, forgiving a whole-map left/right flip (when the dataset
  gives mirrored ground truth);
* ``bijectivity``: mean of ``||x_p - x_{T_ji(T_ij(p))}|| / sqrt(area)`` over the pairs;
* ``cycle``: the same for compound maps around seeded random 3-cycles of shapes;
* per-stage runtimes of the refinement (bases and initial maps timed separately).

:func:`write_report` writes ``results.json``, ``results.md`` (a table like the paper's
Table 1) and cumulative error curves (``curves_<collection>.png``, ``curves_all.png``).
"""

from __future__ import annotations

import json
import multiprocessing as mp
import platform
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from czo.datasets.described import Dataset, load_dataset
from czo.evaluation.metrics import cumulative_curve, geodesic_error, return_error
from czo.geometry.geodesic import GeodesicSolver
from czo.geometry.shape import prepare_shapes
from czo.io.atomic import atomic_write_text
from czo.maps.network import MapNetwork
from czo.parallel import n_cores

__all__ = ["BenchmarkConfig", "run_benchmark", "write_report", "format_table"]


@dataclass
class BenchmarkConfig:
    """What to run.

    Attributes
    ----------
    init : a ``[init_maps.NAME]`` set of the dataset, ``"auto"`` (WKS functional maps) or
        ``"landmarks:L"`` (from ``L`` ground-truth landmarks, evaluated on the others).
    methods : names known to :func:`czo.methods.make_method`.
    collections : restrict to these collections (``None``: all).
    k_init, k_final, step, n_samples : refinement schedule (paper defaults).
    max_gt_points : ground-truth points evaluated per pair (``None``: all).
    max_eval_vertices : vertices per shape (seeded subset) on which bijectivity and cycles
        are evaluated (``None``: all); each is the exact per-vertex error, so a subset gives
        an unbiased estimate of the mean at a fraction of the nearest-neighbour searches.
    n_cycles : 3-cycles sampled per collection for the cycle-consistency metric.
    """

    init: str
    methods: list[str]
    collections: list[str] | None = None
    k_init: int = 20
    k_final: int = 100
    step: int = 5
    n_samples: int = 1000
    max_gt_points: int | None = 1000
    max_eval_vertices: int | None = None
    n_cycles: int = 30
    seed: int = 0
    params: dict = field(default_factory=dict)


def _edges_for_init(ds: Dataset, config: BenchmarkConfig, names: list[str]):
    """Directed input edges (by name) of one collection."""
    if config.init in ds.init_map_sets:
        inside = set(names)
        return [(a, b) for a, b in ds.init_edges(config.init) if a in inside and b in inside]
    pairs = _eval_pairs(ds, names, None)
    if pairs is None:
        return [(a, b) for a in names for b in names if a != b]
    return sorted({e for a, b in pairs for e in ((a, b), (b, a))})


def _eval_pairs(ds: Dataset, names: list[str], edges):
    if ds.pairs is not None:
        inside = set(names)
        return [(a, b) for a, b in ds.pairs if a in inside and b in inside]
    return edges


def _initial_maps(ds, config, names, shapes, edges) -> tuple[dict, np.ndarray | None]:
    """Initial maps keyed by index pairs, and the landmark lines used (if any)."""
    idx = {n: t for t, n in enumerate(names)}
    if config.init in ds.init_map_sets:
        return {(idx[a], idx[b]): ds.init_map(config.init, a, b) for a, b in edges}, None
    from czo.initial_maps.network import init_network

    meshes = [s.mesh for s in shapes]
    bases = [s.basis for s in shapes]
    ie = [(idx[a], idx[b]) for a, b in edges]
    if config.init == "auto":
        return init_network(meshes, bases, ie, method="auto"), None
    if config.init.startswith("landmarks:"):
        n_lm = int(config.init.split(":", 1)[1])
        ids = [ds.gt_ids(n) for n in names]
        n_points = min(len(x) for x in ids)
        # Landmark lines spread over the set: farthest-point order on the first shape.
        from czo.geometry.sampling import farthest_point_sampling

        lines = farthest_point_sampling(
            shapes[0].mesh.vertices[ids[0][:n_points]], n_lm, seed=config.seed
        )
        lms = [x[lines] for x in ids]
        return init_network(meshes, bases, ie, method="landmarks", landmarks=lms), lines
    raise AssertionError("unreachable: init validated by _check_init")


def _check_init(ds: Dataset, init: str) -> None:
    ok = init in ds.init_map_sets or init == "auto"
    if init.startswith("landmarks:"):
        ok = init.split(":", 1)[1].isdigit() and ds.gt_kind is not None
    if not ok:
        raise ValueError(
            f"unknown --init {init!r}: use one of {ds.init_map_sets}, 'auto' or 'landmarks:L'"
            " (landmarks need ground truth)"
        )


def _gt_subset(n_points: int, max_points: int | None, exclude, seed: int) -> np.ndarray:
    keep = np.setdiff1d(np.arange(n_points), [] if exclude is None else exclude)
    if max_points is None or keep.size <= max_points:
        return keep
    return np.sort(np.random.default_rng(seed).choice(keep, max_points, replace=False))


def _eval_rows(n_vertices: int, cap: int | None, seed: int, shape: int) -> np.ndarray:
    """Vertices of one shape whose bijectivity and cycles are evaluated (sorted)."""
    if cap is None or n_vertices <= cap:
        return np.arange(n_vertices)
    rng = np.random.default_rng([seed, shape])
    return np.sort(rng.choice(n_vertices, cap, replace=False))


def _target_errors(target, jobs, exact: bool) -> list[tuple[np.ndarray, np.ndarray | None]]:
    """Geodesic errors of every ``(method, images, gt, sym)`` job landing on ``target``.

    One solver per target; its cache holds the fields of the GT points (heat method) or the
    exact paths (landmarks), shared by every pair and method landing on this shape.
    """
    solver = GeodesicSolver(target, cache_bytes=8 * target.n_vertices * 2200)
    out = []
    for _, img, gt, sym in jobs:
        at = np.arange(img.shape[0])
        e = geodesic_error(target, img, at, gt, solver, exact=exact)
        es = None if sym is None else geodesic_error(target, img, at, sym, solver, exact=exact)
        out.append((e, es))
    return out


def _target_errors_all(targets, batches, exact: bool) -> list:
    """:func:`_target_errors` for each target; exact paths run in one process per core.

    potpourri3d's edge-flip solver holds the GIL (measured: two threads no faster than
    one), so landmark evaluation uses forked processes; heat-method fields are BLAS-bound
    and share a per-target cache, so they stay in this process.
    """
    workers = min(n_cores(), len(targets))
    if exact and workers > 1 and "fork" in mp.get_all_start_methods():
        with ProcessPoolExecutor(workers, mp_context=mp.get_context("fork")) as pool:
            return list(pool.map(_target_errors, targets, batches, [exact] * len(targets)))
    return [_target_errors(t, b, exact) for t, b in zip(targets, batches, strict=True)]


def _evaluate(ds, names, shapes, pairs, results, config, lm_lines) -> dict:
    """Per method: the metric arrays of one collection."""
    out = {m: {"errors": [], "sym_errors": [], "bij": [], "cycle": []} for m in results}
    has_gt = ds.gt_kind is not None
    has_sym = has_gt and ds.has_symmetric_gt
    # Landmark ground truth has a few points per pair: exact polyhedral geodesics are cheap.
    exact = ds.gt_kind == "landmarks"
    idx = {n: t for t, n in enumerate(names)}
    by_target: dict[str, list[tuple[str, str]]] = {}
    for a, b in pairs:
        by_target.setdefault(b, []).append((a, b))

    dense: dict[tuple[str, int, int], np.ndarray] = {}

    def image(m: str, i: int, j: int, verts: np.ndarray) -> np.ndarray:
        """Images on ``S_j`` of the vertices ``verts`` of ``S_i`` under method ``m``.

        Edge-map results hold dense arrays.  An embedding result computes each dense map
        once (errors, bijectivity and cycles reuse it) when every vertex is evaluated, and
        otherwise searches only the rows asked for (on a 28k-vertex shape a dense map is
        a full nearest-neighbour search).  A missing map raises :class:`KeyError`.
        """
        res = results[m]
        if getattr(res, "embeddings", None) is None:
            return res.p2p(i, j)[verts]
        if config.max_eval_vertices is not None:
            return res.p2p(i, j, vertices=verts)
        if (m, i, j) not in dense:
            dense[(m, i, j)] = res.p2p(i, j)
        return dense[(m, i, j)][verts]

    def along(m: str, path: list[int], verts: np.ndarray) -> np.ndarray:
        """Images of ``verts`` of ``S_path[0]`` along the maps of ``path`` (composition)."""
        for i, j in zip(path[:-1], path[1:], strict=True):
            uniq, inv = np.unique(verts, return_inverse=True)
            verts = image(m, i, j, uniq)[inv]
        return verts

    if has_gt:
        targets, batches = [], []
        for b, group in by_target.items():
            jobs = []
            for a, _ in group:
                ids_a, ids_b = ds.gt_correspondence(a, b)
                sub = _gt_subset(len(ids_a), config.max_gt_points, lm_lines, config.seed)
                sym = ds.gt_correspondence(a, b, symmetric=True)[1][sub] if has_sym else None
                for m in results:
                    jobs.append((m, image(m, idx[a], idx[b], ids_a[sub]), ids_b[sub], sym))
            targets.append(shapes[idx[b]].mesh)
            batches.append(jobs)
        for jobs, errs in zip(batches, _target_errors_all(targets, batches, exact), strict=True):
            for (m, *_), (e, es) in zip(jobs, errs, strict=True):
                out[m]["errors"].append(e)
                if es is not None:
                    out[m]["sym_errors"].append(es if es.mean() < e.mean() else e)
    rng = np.random.default_rng(config.seed)
    n = len(names)
    cycles = [
        tuple(rng.choice(n, 3, replace=False)) for _ in range(config.n_cycles if n > 2 else 0)
    ]
    rows = [
        _eval_rows(s.n_vertices, config.max_eval_vertices, config.seed, t)
        for t, s in enumerate(shapes)
    ]
    for m in results:
        # A method (or the input) without the reverse map or the cycle's maps is skipped.
        for a, b in pairs:
            i, j = idx[a], idx[b]
            try:
                back = along(m, [i, j, i], rows[i])
            except KeyError:
                continue
            out[m]["bij"].append(return_error(shapes[i].mesh, rows[i], back).mean())
        for a, b, c in cycles:
            try:
                loop = along(m, [a, b, c, a], rows[a])
            except KeyError:
                continue
            out[m]["cycle"].append(return_error(shapes[a].mesh, rows[a], loop).mean())
    return out


def run_benchmark(
    dataset_dir: str | Path,
    config: BenchmarkConfig,
    *,
    progress: Callable[[str], None] | None = None,
) -> dict:
    """Run ``config.methods`` side by side; return the results as a JSON-able dict."""
    from czo import __version__
    from czo.methods import make_method

    say = progress or (lambda msg: None)
    ds = load_dataset(dataset_dir)
    _check_init(ds, config.init)
    colls = config.collections or list(ds.collections)
    unknown = [c for c in colls if c not in ds.collections]
    if unknown:
        raise ValueError(f"{ds.name}: unknown collections {unknown} (have {list(ds.collections)})")
    report = {
        "dataset": ds.name,
        "dataset_dir": str(dataset_dir),
        "init": config.init,
        "methods": config.methods,
        "params": {
            "k_init": config.k_init,
            "k_final": config.k_final,
            "step": config.step,
            "n_samples": config.n_samples,
            "max_gt_points": config.max_gt_points,
            "max_eval_vertices": config.max_eval_vertices,
            "n_cycles": config.n_cycles,
            "seed": config.seed,
            **config.params,
        },
        "versions": _versions(__version__),
        "collections": {},
    }
    method_params = dict(
        k_init=config.k_init,
        k_final=config.k_final,
        step=config.step,
        seed=config.seed,
        **config.params,
    )
    for coll in colls:
        names = ds.collections[coll]
        t0 = time.perf_counter()
        meshes = [ds.load_mesh(n) for n in names]
        shapes = prepare_shapes(
            meshes, config.k_final, n_samples=config.n_samples, seed=config.seed
        )
        t_bases = time.perf_counter() - t0
        edges = _edges_for_init(ds, config, names)
        if not edges:
            say(f"{coll}: no initial maps, skipped")
            continue
        t0 = time.perf_counter()
        init, lm_lines = _initial_maps(ds, config, names, shapes, edges)
        t_init = time.perf_counter() - t0
        network = MapNetwork.from_shapes(shapes, init, require_connected=False)
        pairs = _eval_pairs(ds, names, edges)
        results = {"initial": _InitialMaps(init)}
        seconds = {"initial": {"total": 0.0}}
        for m in config.methods:
            say(f"{coll}: {m} on {len(names)} shapes, {len(edges)} edges")
            t0 = time.perf_counter()
            res = make_method(m, **method_params).fit(shapes, network)
            total = time.perf_counter() - t0
            results[m] = res
            seconds[m] = {**{k: float(v) for k, v in res.seconds.items()}, "total": total}
        say(f"{coll}: evaluating {len(pairs)} pairs")
        t0 = time.perf_counter()
        metrics = _evaluate(ds, names, shapes, pairs, results, config, lm_lines)
        report["collections"][coll] = {
            "n_shapes": len(names),
            "n_edges": len(edges),
            "n_pairs": len(pairs),
            "seconds_bases": t_bases,
            "seconds_init": t_init,
            "seconds_eval": time.perf_counter() - t0,
            "methods": {m: _summary(metrics[m], seconds[m], len(edges)) for m in results},
            "_errors": {m: metrics[m]["errors"] for m in results},
        }
    return report


@dataclass
class _InitialMaps:
    """The input maps behind the method interface, so they are evaluated the same way."""

    maps: dict

    def p2p(self, i: int, j: int) -> np.ndarray:
        return self.maps[(i, j)]


def _mean(xs) -> float | None:
    xs = [np.asarray(x, dtype=float).ravel() for x in xs]
    if not xs:
        return None
    return float(np.concatenate(xs).mean())


def _summary(metric: dict, seconds: dict, n_edges: int) -> dict:
    return {
        "error": _mean(metric["errors"]),
        "symmetric_error": _mean(metric["sym_errors"]),
        "bijectivity": _mean([metric["bij"]]) if metric["bij"] else None,
        "cycle": _mean([metric["cycle"]]) if metric["cycle"] else None,
        "seconds": seconds,
        "seconds_per_edge": seconds.get("total", 0.0) / max(n_edges, 1),
    }


def _versions(czo_version: str) -> dict:
    import numpy
    import scipy

    return {
        "czo": czo_version,
        "numpy": numpy.__version__,
        "scipy": scipy.__version__,
        "python": platform.python_version(),
        "machine": platform.machine(),
        "cores": n_cores(),
    }


def _overall(report: dict) -> dict:
    """Per method: metrics pooled over collections (errors weighted by points)."""
    pooled: dict[str, dict] = {}
    for c in report["collections"].values():
        for m, s in c["methods"].items():
            p = pooled.setdefault(
                m,
                {
                    "error": [],
                    "symmetric_error": [],
                    "bijectivity": [],
                    "cycle": [],
                    "total": 0.0,
                    "edges": 0,
                },
            )
            for key in ("error", "symmetric_error", "bijectivity", "cycle"):
                if s[key] is not None:
                    p[key].append((s[key], c["n_pairs"]))
            p["total"] += s["seconds"].get("total", 0.0)
            p["edges"] += c["n_edges"]
    out = {}
    for m, p in pooled.items():
        row = {}
        for key in ("error", "symmetric_error", "bijectivity", "cycle"):
            vals = p[key]
            row[key] = (
                float(sum(v * w for v, w in vals) / sum(w for _, w in vals)) if vals else None
            )
        row["seconds"] = p["total"]
        row["seconds_per_edge"] = p["total"] / max(p["edges"], 1)
        out[m] = row
    return out


def format_table(report: dict) -> str:
    """Markdown table: one row per method, pooled over collections, then per collection."""

    def cell(v, scale=1e3):
        return "–" if v is None else f"{v * scale:.1f}"

    params = report["params"]
    subset = params.get("max_eval_vertices")
    on = f" on {subset} seeded vertices per shape" if subset else ""
    lines = [
        f"# {report['dataset']}: init `{report['init']}`",
        "",
        f"k {params['k_init']} → {params['k_final']} step {params['step']}, "
        f"{params['n_samples']} samples; errors × 10⁻³ (geodesic / √area; bijectivity and "
        f"cycles Euclidean / √area{on}); {report['versions']['cores']} cores.",
        "",
        "| method | error | sym. error | bijectivity | 3-cycle | runtime (s) | s / edge |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, r in _overall(report).items():
        lines.append(
            f"| {m} | {cell(r['error'])} | {cell(r['symmetric_error'])} | "
            f"{cell(r['bijectivity'])} | {cell(r['cycle'])} | "
            + ("–" if m == "initial" else f"{r['seconds']:.1f}")
            + " | "
            + ("–" if m == "initial" else f"{r['seconds_per_edge']:.3f}")
            + " |"
        )
    lines += ["", "Per collection: error / bijectivity / 3-cycle (× 10⁻³):", ""]
    colls = report["collections"]
    methods = list(next(iter(colls.values()))["methods"]) if colls else []
    lines.append("| collection | shapes | edges | pairs | " + " | ".join(methods) + " |")
    lines.append("|---" * (4 + len(methods)) + "|")
    for c, data in colls.items():
        vals = [
            " / ".join(cell(data["methods"][m][key]) for key in ("error", "bijectivity", "cycle"))
            for m in methods
        ]
        lines.append(
            f"| {c} | {data['n_shapes']} | {data['n_edges']} | {data['n_pairs']} | "
            + " | ".join(vals)
            + " |"
        )
    return "\n".join(lines) + "\n"


def write_report(report: dict, out_dir: str | Path) -> list[Path]:
    """Write ``results.json``, ``results.md`` and curve PNGs into ``out_dir``."""
    from czo.viz.plot import plot_error_curves

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    pooled: dict[str, list[np.ndarray]] = {}
    for c, data in report["collections"].items():
        errs = data["_errors"]
        curves, means = {}, {}
        for m, e in errs.items():
            if e:
                arr = np.concatenate([np.ravel(x) for x in e])
                pooled.setdefault(m, []).append(arr)
                curves[m] = cumulative_curve(arr)
                means[m] = float(arr.mean())
        if curves:
            written.append(
                plot_error_curves(
                    curves,
                    out / f"curves_{c}.png",
                    title=f"{report['dataset']} / {c}",
                    mean_errors=means,
                )
            )
    if len(report["collections"]) > 1 and pooled:
        curves = {m: cumulative_curve(np.concatenate(v)) for m, v in pooled.items()}
        means = {m: float(np.concatenate(v).mean()) for m, v in pooled.items()}
        written.append(
            plot_error_curves(
                curves, out / "curves_all.png", title=report["dataset"], mean_errors=means
            )
        )
    clean = {
        **report,
        "overall": _overall(report),
        "collections": {
            c: {k: v for k, v in d.items() if not k.startswith("_")}
            for c, d in report["collections"].items()
        },
    }
    atomic_write_text(out / "results.json", json.dumps(clean, indent=2))
    atomic_write_text(out / "results.md", format_table(report))
    return [out / "results.json", out / "results.md", *written]
