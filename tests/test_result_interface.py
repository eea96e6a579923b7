"""Every result class behind one interface (czo.maps.result.MapResult): names, maps of any
pair or of chosen vertices, and the result file round trip."""

from __future__ import annotations

import numpy as np
import pytest

from czo.datasets.synthetic import make_collection
from czo.geometry.shape import prepare_shapes
from czo.io.results import ResultMeta, read_result, save_result
from czo.maps.network import MapNetwork
from czo.maps.result import EdgeMapsResult, InputMaps
from czo.methods import make_method

SCHEDULE = dict(k_init=10, k_final=20, step=10)
# A directed ring 0 -> 1 -> 2 -> 3 -> 0 plus 1 -> 0: (0, 2) is no edge, reached through 1.
EDGES = [(0, 1), (1, 2), (2, 3), (3, 0), (1, 0)]


@pytest.fixture(scope="module")
def fitted():
    coll = make_collection(4, 700, seed=6)
    shapes = prepare_shapes(coll.meshes, 20, n_samples=300, cache=False)
    rng = np.random.default_rng(0)
    net = MapNetwork.from_shapes(shapes, {e: coll.noisy_map(*e, 0.05, rng) for e in EDGES})
    results = {m: make_method(m, **SCHEDULE).fit(shapes, net) for m in ("czo-iso", "zoomout")}
    results["fn"] = make_method("fn", k=20).fit(shapes, net)
    results["icsm"] = make_method("icsm", k=20).fit(shapes, net)
    results["input"] = InputMaps.from_network(net)
    meta = ResultMeta.from_meshes(coll.meshes, [None] * 4, net.edges)
    return coll, net, results, meta


@pytest.mark.parametrize("method", ["czo-iso", "zoomout", "fn", "icsm", "input"])
def test_maps_of_chosen_vertices_are_rows_of_the_dense_map(fitted, method):
    coll, net, results, _ = fitted
    res = results[method]
    assert res.names == coll.names
    assert tuple(res.n_vertices) == tuple(net.n_vertices)
    verts = np.array([5, 0, 5, net.n_vertices[1] - 1])
    for i, j in [*EDGES, (0, 2)]:
        if method == "input" and (i, j) not in EDGES:
            continue
        dense = res.p2p(i, j)
        assert dense.shape == (net.n_vertices[i],) and dense.dtype == np.int64
        np.testing.assert_array_equal(res.p2p(i, j, vertices=verts), dense[verts])
        assert res.p2p(coll.names[i], coll.names[j]).tolist() == dense.tolist()


def test_input_maps_exist_on_the_edges_only(fitted):
    _, net, results, _ = fitted
    for e in EDGES:
        np.testing.assert_array_equal(results["input"].p2p(*e), net.maps[e])
    with pytest.raises(KeyError, match="no input map"):
        results["input"].p2p(0, 2)
    zo = results["zoomout"]
    np.testing.assert_array_equal(zo.p2p(0, 2), zo.p2p(1, 2)[zo.p2p(0, 1)])  # composed
    with pytest.raises(KeyError, match="no directed path"):
        EdgeMapsResult(zo.names, {(0, 1): zo.maps[(0, 1)]}, n_vertices=zo.n_vertices).p2p(1, 0)


@pytest.mark.parametrize("method", ["czo-iso", "zoomout", "fn", "icsm", "input"])
def test_every_result_round_trips_through_the_result_file(fitted, method, tmp_path):
    _, _, results, meta = fitted
    res = results[method]
    path = save_result(res, tmp_path / f"{method}.npz", meta)
    back, meta2 = read_result(path)
    assert meta2.kind == res.kind and back.kind == res.kind
    assert back.names == res.names and tuple(back.n_vertices) == tuple(res.n_vertices)
    for e in EDGES:
        agree = np.mean(back.p2p(*e) == res.p2p(*e))
        # Embeddings are stored as float32, maps as they are.
        assert agree >= (0.999 if res.kind == "embeddings" else 1.0)
