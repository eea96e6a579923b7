"""The side-by-side benchmark on a generated dataset folder with initial maps."""

import json
import shutil

import numpy as np
import pytest

from czo.datasets.synthetic import make_collection, write_collection
from czo.errors import DatasetError
from czo.evaluation.benchmark import BenchmarkConfig, run_benchmark
from czo.evaluation.report import format_table, write_report
from czo.io.folders import write_map_folder

pytestmark = pytest.mark.slow  # end to end: benchmark runs on a dataset folder


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench_ds")
    coll = make_collection(5, 1500, seed=2)
    write_collection(coll, root, n_template_points=400)
    rng = np.random.default_rng(0)
    edges = [(i, j) for i in range(5) for j in range(5) if i != j and (j - i) % 5 in (1, 2)]
    # One edge badly wrong; the others noisy.
    maps = {
        e: coll.rotated_map(*e, 1.2) if e == (0, 1) else coll.noisy_map(*e, 0.05, rng)
        for e in edges
    }
    write_map_folder(root / "init", maps.items(), coll.names)
    text = (root / "dataset.toml").read_text()
    text += '\n[init_maps.noisy]\nfiles = "init/{source}_{target}.map"\nbase = 0\n'
    (root / "dataset.toml").write_text(text)
    return root


def test_methods_side_by_side(dataset, tmp_path):
    config = BenchmarkConfig(
        init="noisy",
        methods=["zoomout", "czo-iso"],
        k_init=10,
        k_final=40,
        step=10,
        n_samples=500,
        max_gt_points=200,
        n_cycles=5,
    )
    report = run_benchmark(dataset, config)
    (coll,) = report["collections"].values()
    assert coll["n_edges"] == 10 and coll["n_pairs"] == 10
    m = coll["methods"]
    assert m["czo-iso"]["error"] < 0.5 * m["initial"]["error"]
    assert m["czo-iso"]["error"] < m["zoomout"]["error"]
    assert m["czo-iso"]["cycle"] < m["zoomout"]["cycle"]
    assert m["initial"]["symmetric_error"] is None  # no mirrored ground truth here
    written = write_report(report, tmp_path / "out")
    data = json.loads((tmp_path / "out" / "results.json").read_text())
    assert set(data["overall"]) == {"initial", "zoomout", "czo-iso"}
    assert data["versions"]["czo"]
    table = (tmp_path / "out" / "results.md").read_text()
    assert "| czo-iso |" in table and "init `noisy`" in table
    assert any(p.suffix == ".png" and p.stat().st_size > 5000 for p in written)


def test_subset_draws_shapes_and_tests_every_pair_of_them(dataset):
    from czo.datasets.described import load_dataset

    config = BenchmarkConfig(
        init="noisy", methods=["zoomout"], k_init=10, k_final=40, step=10, n_samples=300,
        max_gt_points=100, n_cycles=2, subset=(3, 1),
    )  # fmt: skip
    report = run_benchmark(dataset, config)
    (coll,) = report["collections"].values()
    (names,) = load_dataset(dataset).collections.values()
    drawn = [names[t] for t in sorted(np.random.default_rng(1).choice(5, 3, replace=False))]
    assert coll["shapes"] == drawn and report["params"]["subset"] == [3, 1]
    pairs = [p["pair"] for p in coll["pairs"]["zoomout"]]
    assert pairs == [[a, b] for t, a in enumerate(drawn) for b in drawn[t + 1 :]]
    # The given maps among the three shapes, and no other.
    inside = {(a, b) for a in drawn for b in drawn if a != b}
    noisy = {(a, b) for a, b in load_dataset(dataset).init_edges("noisy")}
    assert coll["n_edges"] == len(noisy & inside) > 0
    assert all(p["error"] is not None for p in coll["pairs"]["zoomout"])
    assert "3 shapes per collection drawn with seed 1" in format_table(report)
    for bad in ((1, 0), (3, -1), (2.5, 0), (3,)):
        with pytest.raises(ValueError, match="subset must be"):
            run_benchmark(dataset, BenchmarkConfig(init="noisy", methods=["zoomout"], subset=bad))


def test_subset_of_a_small_collection_is_all_of_it():
    from czo.evaluation.benchmark import subset_shapes

    assert subset_shapes(["a", "b", "c"], 5, 0) == ["a", "b", "c"]
    assert len(set(subset_shapes(list("abcdef"), 4, 3))) == 4


def test_unknown_init_and_collection(dataset):
    with pytest.raises(ValueError, match="unknown --init"):
        run_benchmark(dataset, BenchmarkConfig(init="nope", methods=["zoomout"], k_final=40))
    with pytest.raises(ValueError, match="unknown collections"):
        run_benchmark(
            dataset, BenchmarkConfig(init="noisy", methods=["zoomout"], collections=["x"])
        )
    for bad in ("landmarks:5/0", "landmarks:5/1", "landmarks:5/x", "landmarks:0", "landmarks:5/"):
        with pytest.raises(ValueError, match="unknown --init"):
            run_benchmark(dataset, BenchmarkConfig(init=bad, methods=["zoomout"], k_final=40))


def test_landmarks_on_some_shapes(dataset):
    # landmarks:4/2: landmarks on shapes 0 and 4 (evenly spaced), automatic maps elsewhere;
    # the two landmark edges are fixed, the report says how the others were chosen.
    config = BenchmarkConfig(
        init="landmarks:4/2", methods=[], k_final=40, max_gt_points=200, n_cycles=5
    )
    (coll,) = run_benchmark(dataset, config)["collections"].values()
    assert coll["n_edges"] == 20
    assert coll["init_choice"]["hypotheses"]["landmarks"] == 2
    assert coll["methods"]["initial"]["error"] < 0.1


def test_ground_truth_as_initial_maps(dataset, tmp_path):
    # init="gt": every ordered pair gets the dense ground truth, so the initial maps are
    # exact at the ground-truth points (400 distinct template vertices per shape here) and a
    # refinement from them measures its own limit.
    config = BenchmarkConfig(
        init="gt", methods=["zoomout"], k_init=10, k_final=40, step=10, n_samples=500,
        max_gt_points=200, n_cycles=5,
    )  # fmt: skip
    (coll,) = run_benchmark(dataset, config)["collections"].values()
    assert coll["n_edges"] == 20
    m = coll["methods"]
    assert m["initial"]["error"] == 0.0
    assert 0.0 < m["zoomout"]["error"] < 0.05
    # Sparse (landmark) ground truth is no map on every vertex: refused, naming the fix.
    sparse = tmp_path / "sparse"
    shutil.copytree(dataset, sparse)
    toml = sparse / "dataset.toml"
    toml.write_text(toml.read_text().replace('kind = "template"', 'kind = "landmarks"'))
    with pytest.raises(DatasetError, match="needs dense ground truth.*landmarks:L"):
        run_benchmark(sparse, config)


def test_vertex_subset_estimates_bijectivity_and_cycles(dataset):
    config = dict(
        init="noisy",
        methods=["czo-iso"],
        k_init=10,
        k_final=30,
        step=10,
        n_samples=400,
        max_gt_points=100,
        n_cycles=5,
    )
    full = run_benchmark(dataset, BenchmarkConfig(**config))
    part = run_benchmark(dataset, BenchmarkConfig(**config, max_eval_vertices=500))
    (f,) = full["collections"].values()
    (p,) = part["collections"].values()
    f, p = f["methods"]["czo-iso"], p["methods"]["czo-iso"]
    assert part["params"]["max_eval_vertices"] == 500
    assert p["error"] == f["error"]  # ground-truth points do not depend on the subset
    # A third of the vertices: the same mean up to sampling noise.
    for key in ("bijectivity", "cycle"):
        assert f[key] > 0
        assert abs(p[key] - f[key]) < 0.25 * f[key]


def test_exact_landmark_errors_in_processes_equal_serial():
    from czo.evaluation.evaluate import _all_target_errors, _target_errors

    coll = make_collection(3, 600, seed=4)
    rng = np.random.default_rng(1)
    targets, batches = [], []
    for mesh in coll.meshes:
        n = mesh.n_vertices
        jobs = [("m", rng.integers(0, n, 8), rng.integers(0, n, 8), None) for _ in range(3)]
        targets.append(mesh)
        batches.append(jobs)
    # One process per core over the targets (the exact solver holds the GIL).
    lines = []
    pooled = _all_target_errors(targets, batches, True, lines.append)
    assert lines[-1] == "ground truth: 3/3 target shapes"
    serial = [_target_errors(t, b, True) for t, b in zip(targets, batches, strict=True)]
    for got, want in zip(pooled, serial, strict=True):
        for (e, es), (e0, es0) in zip(got, want, strict=True):
            assert es is None and es0 is None
            assert e.shape == (8,) and (e > 0).any()
            np.testing.assert_array_equal(e, e0)


class _Broken:
    """A method whose fit fails, as a run out of memory would."""

    def __init__(self, *, k_init=20, k_final=100, step=5, seed=0, executor=None):
        pass

    def get_params(self):
        return {}

    def fit(self, shapes, network):
        raise MemoryError("out of memory in the test")


def test_a_failing_method_keeps_what_the_others_measured(dataset, tmp_path, monkeypatch):
    from czo.cli import main
    from czo.methods import METHODS, MethodSpec

    monkeypatch.setitem(METHODS, "broken", MethodSpec(_Broken))
    out = tmp_path / "out"
    lines = []
    monkeypatch.setattr("builtins.print", lambda *a, **k: lines.append(" ".join(map(str, a))))
    code = main(
        ["bench", str(dataset), "--init", "noisy", "--methods", "broken,zoomout", "--k",
         "10:20:10", "--samples", "300", "--gt-points", "50", "--out", str(out)]
    )  # fmt: skip
    assert code == 1
    data = json.loads((out / "results.json").read_text())
    (coll,) = data["collections"].values()
    assert set(coll["methods"]) == {"initial", "zoomout"}
    assert coll["failed"] == {"broken": "MemoryError: out of memory in the test"}
    assert "broken failed" in (out / "results.md").read_text()
    # Progress as plain lines (no terminal here): the bases step and the evaluation.
    assert any(": bases: 5/5" in ln for ln in lines) and any("ground truth:" in ln for ln in lines)


def test_per_pair_values_and_maps_saved_as_result_files(dataset, tmp_path):
    from czo.cli import main
    from czo.io.results import read_result

    out = tmp_path / "out"
    code = main(
        ["bench", str(dataset), "--init", "noisy", "--methods", "czo-iso", "--k", "10:20:10",
         "--samples", "300", "--gt-points", "50", "--save-maps", "--out", str(out)]
    )  # fmt: skip
    assert code == 0
    data = json.loads((out / "results.json").read_text())
    ((name, coll),) = data["collections"].items()
    rows = coll["pairs"]["czo-iso"]
    assert len(rows) == coll["n_pairs"] == 10
    errors = [r["error"] for r in rows]
    assert all(e > 0 for e in errors) and all(r["bijectivity"] > 0 for r in rows)
    # 50 points on every pair: the pooled error is the mean of the per-pair means.
    assert np.mean(errors) == pytest.approx(coll["methods"]["czo-iso"]["error"], rel=1e-12)
    result, meta = read_result(out / "maps" / name / "czo-iso.npz")
    initial, _ = read_result(meta.info["initial"])
    a, b = rows[0]["pair"]
    i, j = meta.names.index(a), meta.names.index(b)
    assert result.p2p(i, j).shape == (meta.n_vertices[i],)
    assert initial.kind == "input_maps" and (i, j) in initial.maps
    curves = tmp_path / "curves.png"
    assert main(["show", str(out / "maps" / name / "czo-iso.npz"), "--curves", "--gt",
                 str(dataset), "--png", str(curves)]) == 0  # fmt: skip
    assert main(["export", str(out / "maps" / name / "czo-iso.npz"), a, b, "--out",
                 str(tmp_path / "ab.map")]) == 0  # fmt: skip


@pytest.mark.parametrize(
    "args, message",
    [
        (["--gt-points", "-1"], "--gt-points must be >= 0"),
        (["--eval-vertices", "-5"], "--eval-vertices must be >= 0"),
        (["--out", "FILE"], "is a file"),
        (["--k", "20:10:5"], "--k must be"),
        (["--subset", "1"], "--subset must be"),
        (["--subset", "4:x"], "--subset must be"),
    ],
)
def test_bad_options_fail_before_any_work(dataset, tmp_path, capsys, monkeypatch, args, message):
    from czo.cli import main

    def no_work(*a, **k):
        raise AssertionError("the benchmark started")

    monkeypatch.setattr("czo.cli.bench.run_benchmark", no_work)
    (tmp_path / "FILE").write_text("")
    argv = ["bench", str(dataset), "--init", "noisy", "--out", str(tmp_path / "o")]
    argv += [str(tmp_path / "FILE") if a == "FILE" else a for a in args]
    assert main(argv) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("czo: error: ") and message in err[0]


def test_shapes_without_maps_are_left_out_and_unjoined_pairs_refused(dataset, tmp_path):
    import shutil

    from czo.errors import DatasetError

    root = tmp_path / "ds"
    shutil.copytree(dataset, root)
    # Shape 4 loses every map: it joins no test pair and is left out.
    names = sorted(p.stem for p in (root / "meshes").iterdir())
    for f in (root / "init").iterdir():
        if names[4] in f.stem:
            f.unlink()
    lines = []
    config = BenchmarkConfig(init="noisy", methods=["czo-iso"], k_init=10, k_final=20,
                             step=10, n_samples=300, max_gt_points=50, n_cycles=5)  # fmt: skip
    report = run_benchmark(root, config, progress=lines.append)
    (coll,) = report["collections"].values()
    assert coll["n_shapes"] == 4
    assert any(f"left out: {names[4]}" in ln for ln in lines)
    # A test pair that no chain of maps joins cannot be evaluated: a clear error.
    (root / "pairs.txt").write_text(f"{names[0]} {names[4]}\n")
    text = (root / "dataset.toml").read_text() + '\n[pairs]\nfile = "pairs.txt"\n'
    (root / "dataset.toml").write_text(text)
    with pytest.raises(DatasetError, match=f"joins the test pair {names[0]} {names[4]}"):
        run_benchmark(root, config)


def test_more_landmarks_than_ground_truth_points_are_refused(dataset, monkeypatch):
    """Every point a landmark left nothing to evaluate on: 'cumulative_curve: no errors
    given', after the bases; now a clear error naming the collection, before them."""
    from czo.errors import DatasetError

    def no_work(*a, **k):
        raise AssertionError("the bases were computed")

    monkeypatch.setattr("czo.evaluation.benchmark.prepare_shapes", no_work)
    config = BenchmarkConfig(init="landmarks:400", methods=["czo-iso"], k_init=10, k_final=20,
                             step=10, n_samples=300, max_gt_points=50)  # fmt: skip
    with pytest.raises(DatasetError, match="takes 400 of the 400 ground-truth points"):
        run_benchmark(dataset, config)


def test_suite_module_runs():
    import subprocess
    import sys

    proc = subprocess.run(
        [sys.executable, "-m", "czo.evaluation.suite", "--help"], capture_output=True, text=True
    )
    assert proc.returncode == 0 and "--out" in proc.stdout, proc.stderr
