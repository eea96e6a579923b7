"""The evaluation engine against hand-computed values on generated shapes."""

from __future__ import annotations

import numpy as np
import pytest

from czo.datasets.synthetic import make_collection
from czo.evaluation.evaluate import GroundTruth, evaluate, ground_truth_map, vertex_subset
from czo.evaluation.metrics import bijectivity_error, cycle_error, geodesic_error
from czo.geometry.geodesic import GeodesicSolver
from czo.maps.result import EdgeMapsResult, InputMaps


@pytest.fixture(scope="module")
def coll():
    return make_collection(4, 800, seed=8)


def truth(coll) -> GroundTruth:
    """Every vertex of S_i corresponds to its true image on S_j."""
    return GroundTruth(lambda i, j: (np.arange(coll.meshes[i].n_vertices), coll.ground_truth(i, j)))


def results(coll):
    rng = np.random.default_rng(0)
    edges = [(i, j) for i in range(4) for j in range(4) if i != j]
    noisy = {e: coll.noisy_map(*e, 0.05, rng) for e in edges}
    nv = tuple(m.n_vertices for m in coll.meshes)
    exact = {e: coll.ground_truth(*e) for e in edges}
    return {
        "noisy": EdgeMapsResult(coll.names, noisy, n_vertices=nv),
        "exact": EdgeMapsResult(coll.names, exact, n_vertices=nv),
        "one edge": InputMaps(coll.names, {(0, 1): noisy[(0, 1)]}, n_vertices=nv),
    }


def test_errors_bijectivity_and_cycles_are_the_metrics(coll):
    res = results(coll)
    pairs = [(0, 1), (2, 1), (1, 3)]
    cycles = [(0, 1, 2), (3, 2, 1), (0, 1, 2)]  # a cycle asked twice counts twice
    evals = evaluate(res, coll.meshes, pairs, truth(coll), cycles=cycles)
    ev = evals["noisy"]
    m = res["noisy"]
    gt = truth(coll)
    # Grouped by target shape: both pairs into S_1 first.
    assert [p for p, _ in ev.errors] == [(0, 1), (2, 1), (1, 3)]
    for (i, j), e in ev.errors:
        # Distances solved from the ground-truth side (a caching solver), as the engine does.
        solver = GeodesicSolver(coll.meshes[j], cache_bytes=2**26)
        want = geodesic_error(coll.meshes[j], m.p2p(i, j), *gt.correspondence(i, j), solver)
        np.testing.assert_array_equal(e, want)
    for (i, j), b in ev.bijectivity:
        assert b == pytest.approx(
            bijectivity_error(coll.meshes[i], m.p2p(i, j), m.p2p(j, i)).mean()
        )
    for (a, b, c), v in ev.cycles:
        maps = [m.p2p(a, b), m.p2p(b, c), m.p2p(c, a)]
        assert v == pytest.approx(cycle_error(coll.meshes[a], maps).mean())
    assert len(ev.cycles) == 3 and ev.symmetric_errors == []
    pooled = np.concatenate([e for _, e in ev.errors]).mean()
    assert ev.mean_error == pytest.approx(pooled)
    assert ev.mean_bijectivity == pytest.approx(np.mean([b for _, b in ev.bijectivity]))
    assert ev.mean_symmetric_error is None
    # The true maps: no error (up to the heat method); the input with one edge: one pair.
    ex = evals["exact"]
    assert ex.mean_error < 1e-3 * ev.mean_error
    assert ex.mean_bijectivity < 0.5 * ev.mean_bijectivity
    one = evals["one edge"]
    assert [p for p, _ in one.errors] == [(0, 1)]
    assert one.bijectivity == [] and one.cycles == [] and one.mean_cycle is None


def test_a_vertex_subset_gives_the_exact_errors_of_those_vertices(coll):
    res = {"noisy": results(coll)["noisy"]}
    m = res["noisy"]
    full = evaluate(res, coll.meshes, [(0, 2)], cycles=[(0, 1, 2)])["noisy"]
    part = evaluate(res, coll.meshes, [(0, 2)], cycles=[(0, 1, 2)], max_vertices=100, seed=3)
    rows = vertex_subset(coll.meshes[0].n_vertices, 100, 3, 0)
    assert rows.size == 100 and np.all(np.diff(rows) > 0)
    per_vertex = bijectivity_error(coll.meshes[0], m.p2p(0, 2), m.p2p(2, 0))
    assert part["noisy"].bijectivity[0][1] == pytest.approx(per_vertex[rows].mean())
    assert full.bijectivity[0][1] == pytest.approx(per_vertex.mean())
    loop = cycle_error(coll.meshes[0], [m.p2p(0, 1), m.p2p(1, 2), m.p2p(2, 0)])
    assert part["noisy"].cycles[0][1] == pytest.approx(loop[rows].mean())


def test_mirrored_truth_is_chosen_per_pair_by_the_lower_mean(coll):
    n1 = coll.meshes[1].n_vertices
    ids0 = np.arange(coll.meshes[0].n_vertices)
    true01 = coll.ground_truth(0, 1)
    # "Mirrored" truth: here another map, so that either truth can be the closer one.
    other = np.random.default_rng(2).integers(0, n1, ids0.size)
    gt = GroundTruth(lambda i, j: (ids0, true01), mirrored=lambda i, j: other)
    nv = tuple(m.n_vertices for m in coll.meshes)
    res = {
        "true": EdgeMapsResult(coll.names, {(0, 1): true01}, n_vertices=nv),
        "other": EdgeMapsResult(coll.names, {(0, 1): other}, n_vertices=nv),
    }
    evals = evaluate(res, coll.meshes, [(0, 1)], gt, bijectivity=False, max_gt_points=200)
    for label in res:
        ((_, direct),) = evals[label].errors
        ((_, sym),) = evals[label].symmetric_errors
        assert direct.shape == (200,)
        assert sym.mean() == pytest.approx(min(direct.mean(), sym.mean()))
        assert sym.mean() < 1e-3 * evals["other"].errors[0][1].mean()  # one of the truths
    assert evals["other"].errors[0][1].mean() > 0.05


def test_ground_truth_map_extends_the_points_to_every_vertex(coll):
    mesh = coll.meshes[0]
    true01 = coll.ground_truth(0, 1)
    every = np.arange(mesh.n_vertices)
    np.testing.assert_array_equal(ground_truth_map(mesh, every, true01), true01)
    some = every[::7]
    dense = ground_truth_map(mesh, some, true01[some])
    np.testing.assert_array_equal(dense[some], true01[some])
    nearest = some[np.argmin(np.linalg.norm(mesh.vertices[5] - mesh.vertices[some], axis=1))]
    assert dense[5] == true01[nearest]


def test_network_consistency_is_the_bijectivity_and_cycles_of_the_network(coll):
    from czo.evaluation.summary import network_consistency
    from czo.sync.voting import three_cycles

    res = results(coll)
    m = res["noisy"]
    edges = [(0, 1), (1, 0), (1, 2), (2, 0), (2, 3)]
    out = network_consistency({"noisy": m}, coll.meshes, edges, max_vertices=None)["noisy"]
    bij = bijectivity_error(coll.meshes[0], m.p2p(0, 1), m.p2p(1, 0)).mean()
    ((a, b, c),) = three_cycles(sorted(edges))
    cyc = cycle_error(coll.meshes[a], [m.p2p(a, b), m.p2p(b, c), m.p2p(c, a)]).mean()
    assert out == {"bijectivity": pytest.approx(bij), "n_pairs": 1, "cycle": pytest.approx(cyc),
                   "n_cycles": 1}  # fmt: skip
    few = network_consistency({"noisy": m}, coll.meshes, edges, max_vertices=50)["noisy"]
    assert few["bijectivity"] != out["bijectivity"] and few["bijectivity"] > 0
