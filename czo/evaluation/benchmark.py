"""Side-by-side benchmark of refinement methods on a dataset described by ``dataset.toml``.

:func:`run_benchmark` runs every method on the same initial maps, collection by
collection, and measures them all with :func:`czo.evaluation.evaluate.evaluate` on the
dataset's test pairs (or on every input edge when the dataset names none):

* ``error``: mean normalised geodesic error to the ground truth (Sec. 6), on a seeded
  subset of at most ``max_gt_points`` ground-truth points per pair (the same points for
  every method; all points when ``None``); heat-method geodesics for dense (template)
  ground truth, exact polyhedral ones for landmarks;
* ``symmetric_error``: the same, forgiving a whole-map left/right flip (when the dataset
  gives mirrored ground truth);
* ``bijectivity``: mean of ``||x_p - x_{T_ji(T_ij(p))}|| / sqrt(area)`` over the pairs;
* ``cycle``: the same for compound maps around seeded random 3-cycles of shapes;
* per-stage runtimes of the refinement (bases and initial maps timed separately);
* ``pairs``: the error, symmetric error and bijectivity of every test pair;
* ``quality``: the ground-truth-free quality signal (:mod:`czo.evaluation.quality`) of
  every method's maps on the test pairs against their true errors (Spearman rank
  correlation, flag rates, per-pair lists), with ground truth;
* with ``init="gt"`` the initial maps are the ground truth itself, so every method's error
  is what its refinement reaches from the truth: the limit no initialisation can beat
  (the ``initial`` row is the ground truth's own error at its points, nonzero where several
  template points share a vertex);
* ``init_choice``: with ``init="auto"`` (or ``"landmarks:L/S"``), how many edges took each
  hypothesis and how many the network overruled (:mod:`czo.initial_maps.hypotheses`).

Only the shapes joined to the test pairs by initial maps are refined: a shape without any
map is left out (it would be an isolated node of the network), and test pairs that no chain
of initial maps joins raise :class:`~czo.errors.DatasetError`.  A method that fails is
recorded under ``failed`` and the others are still measured.

:func:`czo.evaluation.report.write_report` writes the report as ``results.json``,
``results.md`` and cumulative error curves.
"""

from __future__ import annotations

import platform
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from czo.datasets.described import Dataset, load_dataset
from czo.errors import DatasetError
from czo.evaluation.evaluate import Evaluation, GroundTruth, evaluate, ground_truth_map
from czo.evaluation.quality import benchmark_quality
from czo.geometry.shape import Shape, prepare_shapes
from czo.initial_maps.features import DEFAULT_K
from czo.initial_maps.hypotheses import DEFAULT_HYPOTHESES
from czo.maps.network import MapNetwork
from czo.maps.result import InputMaps, MapResult
from czo.maps.topology import component_labels
from czo.parallel import n_cores
from czo.sync.zoomout import dimension_schedule
from czo.timing import Stopwatch

__all__ = ["BenchmarkConfig", "run_benchmark"]

# Seconds between two progress lines of one long step.
_LOG_EVERY = 15.0


@dataclass
class BenchmarkConfig:
    """What to run.

    Attributes
    ----------
    init : a ``[init_maps.NAME]`` set of the dataset, ``"auto"`` (WKS functional maps),
        ``"landmarks:L"`` (from ``L`` ground-truth landmarks, evaluated on the others) or
        ``"landmarks:L/S"`` (those landmarks on ``S`` shapes of each collection, evenly spaced
        in name order, automatic maps for the others:
        :func:`czo.initial_maps.network.automatic_init`) or ``"gt"`` (the dense ground
        truth of a ``template`` dataset on every vertex,
        :func:`czo.evaluation.evaluate.ground_truth_map`).
    methods : names known to :func:`czo.methods.make_method`.
    collections : restrict to these collections (``None``: all).
    k_init, k_final, step, n_samples : refinement schedule (paper defaults).
    max_gt_points : ground-truth points evaluated per pair (``None``: all).
    max_eval_vertices : vertices per shape (seeded subset) on which bijectivity and cycles
        are evaluated (``None``: all); each is the exact per-vertex error, so a subset gives
        an unbiased estimate of the mean at a fraction of the nearest-neighbour searches.
    n_cycles : 3-cycles sampled per collection for the cycle-consistency metric.
    hypotheses : with ``init="auto"``, the candidates per edge the network chooses from
        (:mod:`czo.initial_maps.hypotheses`).
    subset : ``(n, seed)``: per collection, ``n`` shapes drawn with ``seed``
        (:func:`subset_shapes`), every pair of them a test pair, every ordered pair an edge
        of automatic or landmark initial maps (given maps: those among them); ``None``: the
        whole collection and the dataset's test pairs.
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
    hypotheses: tuple[str, ...] = DEFAULT_HYPOTHESES
    subset: tuple[int, int] | None = None


def _valid_subset(subset: object) -> bool:
    return (
        isinstance(subset, tuple | list)
        and len(subset) == 2
        and all(isinstance(v, int | np.integer) and not isinstance(v, bool) for v in subset)
        and subset[0] >= 2
        and subset[1] >= 0
    )


def subset_shapes(names: list[str], n: int, seed: int) -> list[str]:
    """``n`` of ``names`` drawn without replacement by ``numpy.random.default_rng(seed)``,
    in the order of ``names`` (all of them when there are no more than ``n``)."""
    if n >= len(names):
        return list(names)
    picked = np.random.default_rng(seed).choice(len(names), n, replace=False)
    return [names[t] for t in sorted(picked.tolist())]


def _edges_for_init(ds: Dataset, config: BenchmarkConfig, names: list[str]):
    """Directed input edges (by name) of one collection."""
    if config.init in ds.init_map_sets:
        inside = set(names)
        return [(a, b) for a, b in ds.init_edges(config.init) if a in inside and b in inside]
    pairs = _eval_pairs(ds, names, None, config)
    if pairs is None:
        return [(a, b) for a in names for b in names if a != b]
    return sorted({e for a, b in pairs for e in ((a, b), (b, a))})


def _eval_pairs(ds: Dataset, names: list[str], edges, config: BenchmarkConfig):
    if config.subset is not None:
        return [(a, b) for t, a in enumerate(names) for b in names[t + 1 :]]
    if ds.pairs is not None:
        inside = set(names)
        return [(a, b) for a, b in ds.pairs if a in inside and b in inside]
    return edges


def _joined_shapes(coll: str, names: list[str], edges, pairs) -> list[str]:
    """The shapes of ``names`` in the one part of the network that holds every test pair.

    Raises
    ------
    DatasetError
        When no chain of initial maps joins the two shapes of a test pair, or the pairs
        lie in several parts of the network.
    """
    idx = {n: t for t, n in enumerate(names)}
    label = component_labels(len(names), [(idx[a], idx[b]) for a, b in edges])
    for a, b in pairs:
        if label[idx[a]] != label[idx[b]]:
            raise DatasetError(
                f"{coll}: no chain of initial maps joins the test pair {a} {b}: it cannot be "
                "evaluated (give maps that connect it, or leave the pair out)"
            )
    parts = sorted({int(label[idx[a]]) for a, _ in pairs})
    if len(parts) > 1:
        raise DatasetError(
            f"{coll}: the test pairs lie in {len(parts)} parts of the network that no initial "
            "map joins; benchmark each part as its own collection"
        )
    return [n for n in names if label[idx[n]] == parts[0]]


def _initial_maps(ds, config, names, shapes, edges) -> tuple[dict, np.ndarray | None, dict, list]:
    """Initial maps keyed by index pairs, the landmark lines used (if any), with ``auto``
    how the network chose among the hypotheses (``{"hypotheses", "overruled"}``), and the
    edges whose maps are trusted (``landmarks:L/S``: between two landmarked shapes)."""
    idx = {n: t for t, n in enumerate(names)}
    if config.init in ds.init_map_sets:
        return {(idx[a], idx[b]): ds.init_map(config.init, a, b) for a, b in edges}, None, {}, []
    if config.init == "gt":
        maps = {
            (idx[a], idx[b]): ground_truth_map(shapes[idx[a]].mesh, ds.gt_ids(a), ds.gt_ids(b))
            for a, b in edges
        }
        return maps, None, {}, []
    from czo.initial_maps.network import automatic_init, init_network

    meshes = [s.mesh for s in shapes]
    bases = [s.basis for s in shapes]
    ie = [(idx[a], idx[b]) for a, b in edges]
    lms = lines = None  # auto: no landmarks
    if config.init.startswith("landmarks:"):
        n_lm, n_marked = _landmark_spec(config.init, len(names))
        ids = [ds.gt_ids(n) for n in names]
        n_points = min(len(x) for x in ids)
        # Landmark lines spread over the set: farthest-point order on the first shape.
        from czo.geometry.sampling import farthest_point_sampling

        lines = farthest_point_sampling(
            shapes[0].mesh.vertices[ids[0][:n_points]], n_lm, seed=config.seed
        )
        lms = [x[lines] for x in ids]
        if n_marked == len(names):
            maps = init_network(meshes, bases, ie, method="landmarks", landmarks=lms)
            return maps, lines, {}, []
        keep = set(np.linspace(0, len(names) - 1, n_marked).round().astype(int).tolist())
        lms = [lm if t in keep else None for t, lm in enumerate(lms)]
    elif config.init != "auto":
        raise AssertionError("unreachable: init validated by _check_init")
    # auto, or landmarks on some shapes: automatic maps with the landmark edges fixed.
    auto = automatic_init(meshes, bases, ie, hypotheses=config.hypotheses, landmarks=lms)
    info = {"hypotheses": auto.chosen_counts(), "overruled": len(auto.overruled)}
    return auto.maps, lines, info, auto.fixed


def _landmark_spec(init: str, n_shapes: int) -> tuple[int, int]:
    """``(L, S)`` of ``"landmarks:L"`` (``S = n_shapes``) or ``"landmarks:L/S"``."""
    n_lm, slash, n_marked = init.split(":", 1)[1].partition("/")
    if not n_lm.isdigit() or (slash and not n_marked.isdigit()):
        raise ValueError(f"bad landmark spec {init!r}")
    return int(n_lm), min(int(n_marked), n_shapes) if slash else n_shapes


def _check_init(ds: Dataset, init: str) -> None:
    if init == "gt" and init not in ds.init_map_sets:
        if ds.gt_kind != "template":
            raise DatasetError(
                f'{ds.name}: --init gt needs dense ground truth (kind = "template"); this '
                f"dataset's is {ds.gt_kind or 'missing'}: use 'landmarks:L' instead"
            )
        return
    ok = init in ds.init_map_sets or init == "auto"
    if init.startswith("landmarks:"):
        try:
            n_lm, n_marked = _landmark_spec(init, 2**31)
        except ValueError:
            n_lm = n_marked = 0
        # S >= 2: with one landmarked shape no edge would get a landmark map.
        ok = n_lm > 0 and n_marked >= 2 and ds.gt_kind is not None
    if not ok:
        raise DatasetError(
            f"unknown --init {init!r}: use one of {ds.init_map_sets}, 'auto', 'gt', 'landmarks:L' "
            "or 'landmarks:L/S' (L landmarks on S >= 2 evenly spaced shapes per collection; "
            "landmarks need ground truth)"
        )


def _logged(say: Callable[[str], None], desc: str, total: int) -> Callable[[Iterable], Iterator]:
    """A ``progress(iterable)`` wrapper: one line ``desc: t/total`` every few seconds."""

    def wrap(items: Iterable) -> Iterator:
        t0 = last = time.perf_counter()
        for t, item in enumerate(items, start=1):
            yield item
            now = time.perf_counter()
            if t == total or now - last >= _LOG_EVERY:
                say(f"{desc}: {t}/{total} ({now - t0:.0f} s)")
                last = now

    return wrap


def run_benchmark(
    dataset_dir: str | Path,
    config: BenchmarkConfig,
    *,
    progress: Callable[[str], None] | None = None,
    checkpoint: Callable[[dict], None] | None = None,
    maps_dir: str | Path | None = None,
) -> dict:
    """Run ``config.methods`` side by side; return the results as a JSON-able dict.

    Parameters
    ----------
    dataset_dir : folder with a ``dataset.toml``.
    config : what to run.
    progress : called with one line of text at each step (and every few seconds of a long
        one).
    checkpoint : called with the report so far after each collection (e.g. to write it).
    maps_dir : write every method's maps (and the initial maps) as result files
        ``maps_dir/{collection}/{method}.npz`` (:mod:`czo.io.results`), so that
        ``czo show`` and ``czo export`` work on them.

    Returns
    -------
    The report: settings, versions and per collection the metrics of every method
    (``methods``), per-pair values (``pairs``) and the methods that raised (``failed``:
    ``{method: message}``).

    Raises
    ------
    DatasetError
        Unknown init set or collection, or test pairs the initial maps do not join.
    ValueError
        An unknown method or parameter (before any work).
    """
    from czo import __version__
    from czo.methods import make_method

    say = progress or (lambda msg: None)
    ds = load_dataset(dataset_dir)
    _check_init(ds, config.init)
    colls = config.collections or list(ds.collections)
    unknown = [c for c in colls if c not in ds.collections]
    if unknown:
        raise DatasetError(
            f"{ds.name}: unknown collections {unknown} (have {list(ds.collections)})"
        )
    method_params = dict(
        k_init=config.k_init,
        k_final=config.k_final,
        step=config.step,
        seed=config.seed,
        **config.params,
    )
    for m in config.methods:  # an unknown name or parameter fails before any work
        make_method(m, **method_params)
    if config.subset is not None and not _valid_subset(config.subset):
        raise ValueError(f"subset must be (n, seed) with n >= 2, seed >= 0; got {config.subset!r}")
    report = {
        "dataset": ds.name,
        "dataset_dir": str(dataset_dir),
        "init": config.init,
        "hypotheses": list(config.hypotheses)
        if config.init == "auto" or "/" in config.init
        else None,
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
            "subset": list(config.subset) if config.subset is not None else None,
            **config.params,
        },
        "versions": _versions(__version__),
        "collections": {},
    }
    for coll in colls:
        entry = _run_collection(ds, coll, config, method_params, say, maps_dir)
        if entry is not None:
            report["collections"][coll] = entry
            if checkpoint is not None:
                checkpoint(report)
    return report


def _run_collection(ds, coll, config, method_params, say, maps_dir) -> dict | None:
    """Refine and evaluate one collection; ``None`` when it has no initial maps."""
    from czo.methods import METHODS, make_method

    names = ds.collections[coll]
    if config.subset is not None:
        names = subset_shapes(names, *config.subset)
        say(f"{coll}: {len(names)} shapes drawn with seed {config.subset[1]}: {', '.join(names)}")
    edges = _edges_for_init(ds, config, names)
    if not edges:
        say(f"{coll}: no initial maps, skipped")
        return None
    pairs = _eval_pairs(ds, names, edges, config)
    joined = _joined_shapes(coll, names, edges, pairs)
    if len(joined) < len(names):
        left = sorted(set(names) - set(joined))
        say(f"{coll}: {len(left)} shapes joined to no test pair left out: {', '.join(left)}")
        names = joined
        edges = [(a, b) for a, b in edges if a in set(names)]
    if config.init.startswith("landmarks:"):
        n_lm = _landmark_spec(config.init, len(names))[0]
        n_points = min(len(ds.gt_ids(n)) for n in names)
        if n_lm >= n_points:
            raise DatasetError(
                f"{coll}: --init {config.init} takes {n_lm} of the {n_points} ground-truth "
                "points as landmarks and leaves none to evaluate the maps on; use fewer"
            )
    watch = Stopwatch()
    meshes = [ds.load_mesh(n) for n in names]
    # The descriptor problem of automatic and landmark maps needs its own DEFAULT_K pairs.
    given = config.init in ds.init_map_sets or config.init == "gt"
    k_basis = config.k_final if given else max(config.k_final, DEFAULT_K)
    shapes = prepare_shapes(
        meshes,
        k_basis,
        n_samples=config.n_samples,
        seed=config.seed,
        progress=_logged(say, f"{coll}: bases", len(meshes)),
    )
    watch.lap("bases")
    init, lm_lines, init_info, trusted = _initial_maps(ds, config, names, shapes, edges)
    watch.lap("init")
    network = MapNetwork.from_shapes(shapes, init, trusted=trusted)
    results: dict[str, MapResult] = {"initial": InputMaps.from_network(network)}
    seconds = {"initial": {"total": 0.0}}
    failed = {}
    choices: dict[str, dict] = {}
    for m in config.methods:
        say(f"{coll}: {m} on {len(names)} shapes, {len(edges)} edges")
        params = dict(method_params)
        if "progress" in METHODS[m].accepted():
            n_dims = len(dimension_schedule(config.k_init, config.k_final, config.step))
            params["progress"] = _logged(say, f"{coll}: {m}: dimensions", n_dims)
        watch.restart()
        try:
            res = make_method(m, **params).fit(shapes, network)
        except Exception as exc:  # recorded: the other methods are still measured
            failed[m] = f"{type(exc).__name__}: {exc}"
            say(f"{coll}: {m} failed: {failed[m]}")
            continue
        total = watch.lap(m)
        results[m] = res
        choice = res.params.get("method_choice")
        if choice is not None:
            choices[m] = choice
            say(
                f"{coll}: {m} chose {choice['method']} (spectral dispersion "
                f"{choice['dispersion']:.3f}, threshold {choice['threshold']:g})"
            )
        seconds[m] = {**{k: float(v) for k, v in res.seconds.items()}, "total": total}
    idx = {n: t for t, n in enumerate(names)}
    pair_ids = [(idx[a], idx[b]) for a, b in pairs]
    rng = np.random.default_rng(config.seed)
    n = len(names)
    cycles = [
        tuple(int(v) for v in rng.choice(n, 3, replace=False))
        for _ in range(config.n_cycles if n > 2 else 0)
    ]
    gt = GroundTruth.from_dataset(ds, names, exclude=lm_lines) if ds.gt_kind else None
    say(f"{coll}: evaluating {len(pairs)} pairs")
    watch.restart()
    evals = evaluate(
        results,
        [s.mesh for s in shapes],
        pair_ids,
        gt,
        cycles=cycles,
        max_gt_points=config.max_gt_points,
        max_vertices=config.max_eval_vertices,
        seed=config.seed,
        progress=lambda text: say(f"{coll}: {text}"),
    )
    watch.lap("eval")
    quality = {}
    if gt is not None:
        say(f"{coll}: quality signal of {len(pairs)} pairs")
        quality = benchmark_quality(
            [s.mesh for s in shapes],
            [s.basis for s in shapes],
            results,
            {m: evals[m].errors for m in results},
        )
    watch.lap("quality")
    if maps_dir is not None:
        _save_maps(Path(maps_dir) / coll, ds, config, shapes, network, results)
    return {
        "n_shapes": len(names),
        "shapes": names,
        "n_edges": len(edges),
        "n_pairs": len(pairs),
        "seconds_bases": watch.seconds["bases"],
        "seconds_init": watch.seconds["init"],
        "seconds_eval": watch.seconds["eval"],
        "seconds_quality": watch.seconds["quality"],
        "init_choice": init_info,
        "methods": {m: _summary(evals[m], seconds[m], len(edges)) for m in results},
        "pairs": {m: _per_pair(evals[m], pair_ids, names) for m in results},
        "quality": quality,
        "failed": failed,
        "method_choices": choices,
        "_errors": {m: [e for _, e in evals[m].errors] for m in results},
    }


def _save_maps(folder: Path, ds, config, shapes: list[Shape], network, results) -> None:
    """Each result as ``folder/{method}.npz``, naming ``initial.npz`` as its initial maps."""
    from czo.io.results import ResultMeta, save_result

    folder.mkdir(parents=True, exist_ok=True)
    meshes = [s.mesh for s in shapes]
    paths = [ds.mesh_path(m.name) for m in meshes]
    info = {
        "command": "czo bench",
        "dataset": str(Path(ds.root).resolve()),
        "init": config.init,
        "initial": str((folder / "initial.npz").resolve()),
        "k_init": config.k_init,
        "k_final": config.k_final,
        "step": config.step,
        "samples": config.n_samples,
        "laplacian": "cotan",
    }
    for m, res in results.items():
        meta = ResultMeta.from_meshes(meshes, paths, network.edges, method=m, info=info)
        save_result(res, folder / f"{m}.npz", meta)


def _per_pair(ev: Evaluation, pairs: list[tuple[int, int]], names: list[str]) -> list[dict]:
    """One entry per test pair: its mean error, symmetric error and bijectivity."""
    err = {p: float(e.mean()) for p, e in ev.errors}
    sym = {p: float(e.mean()) for p, e in ev.symmetric_errors}
    bij = dict(ev.bijectivity)
    return [
        {
            "pair": [names[i], names[j]],
            "error": err.get((i, j)),
            "symmetric_error": sym.get((i, j)),
            "bijectivity": bij.get((i, j)),
        }
        for i, j in pairs
    ]


def _summary(ev: Evaluation, seconds: dict, n_edges: int) -> dict:
    return {
        "error": ev.mean_error,
        "symmetric_error": ev.mean_symmetric_error,
        "bijectivity": ev.mean_bijectivity,
        "cycle": ev.mean_cycle,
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
