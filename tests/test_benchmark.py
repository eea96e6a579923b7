"""The side-by-side benchmark on a generated dataset folder with initial maps."""

import json

import numpy as np
import pytest

from czo.datasets.synthetic import make_collection, write_collection
from czo.evaluation.benchmark import BenchmarkConfig, run_benchmark, write_report
from czo.io.mapfiles import write_p2p

pytestmark = pytest.mark.slow  # end to end: benchmark runs on a dataset folder


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("bench_ds")
    coll = make_collection(5, 1500, seed=2)
    write_collection(coll, root, n_template_points=400)
    rng = np.random.default_rng(0)
    (root / "init").mkdir()
    for i in range(5):
        for j in range(5):
            if i != j and (j - i) % 5 in (1, 2):
                # One edge badly wrong; the others noisy.
                m = (
                    coll.rotated_map(i, j, 1.2)
                    if (i, j) == (0, 1)
                    else coll.noisy_map(i, j, 0.05, rng)
                )
                write_p2p(root / "init" / f"{coll.names[i]}_{coll.names[j]}.map", m, base=0)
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


def test_unknown_init_and_collection(dataset):
    with pytest.raises(ValueError, match="unknown --init"):
        run_benchmark(dataset, BenchmarkConfig(init="nope", methods=["zoomout"], k_final=40))
    with pytest.raises(ValueError, match="unknown collections"):
        run_benchmark(
            dataset, BenchmarkConfig(init="noisy", methods=["zoomout"], collections=["x"])
        )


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
    from czo.evaluation.benchmark import _target_errors, _target_errors_all

    coll = make_collection(3, 600, seed=4)
    rng = np.random.default_rng(1)
    targets, batches = [], []
    for mesh in coll.meshes:
        n = mesh.n_vertices
        jobs = [("m", rng.integers(0, n, 8), rng.integers(0, n, 8), None) for _ in range(3)]
        targets.append(mesh)
        batches.append(jobs)
    # One process per core over the targets (the exact solver holds the GIL).
    pooled = _target_errors_all(targets, batches, exact=True)
    serial = [_target_errors(t, b, True) for t, b in zip(targets, batches, strict=True)]
    for got, want in zip(pooled, serial, strict=True):
        for (e, es), (e0, es0) in zip(got, want, strict=True):
            assert es is None and es0 is None
            assert e.shape == (8,) and (e > 0).any()
            np.testing.assert_array_equal(e, e0)
