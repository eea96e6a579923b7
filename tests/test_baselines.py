"""Tests of the baselines (czo.baselines) and the method registry (czo.methods).

Setting: 5 synthetic near-isometric shapes of ~1500 vertices, complete directed network.
Errors are the mean Euclidean distance on the target between the image and the true image,
over all vertices and edges, divided by sqrt(area).
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np
import pytest

from czo.baselines import (
    ICSM,
    EdgeMapsResult,
    FNZoomOut,
    FunctionalMapNetwork,
    ICSMZoomOut,
    SpectralICP,
    ZoomOutNetwork,
)
from czo.datasets.synthetic import SyntheticCollection, make_collection
from czo.errors import NetworkError
from czo.geometry.shape import Shape, prepare_shapes
from czo.maps.network import MapNetwork
from czo.methods import METHODS, make_method
from czo.sync.choice import AutoConsistentZoomOut
from czo.sync.consistent import ConsistentZoomOut

N_SHAPES = 5
N_VERTICES = 1500
NOISE = 0.08  # about 3 edge lengths at 1500 vertices per unit area
# A shorter schedule than the paper's 20 -> 100 step 5 keeps the tests fast.
SCHEDULE = {"k_init": 20, "k_final": 60, "step": 10}


@dataclass
class Setting:
    coll: SyntheticCollection
    shapes: list[Shape]
    gt: dict[tuple[int, int], np.ndarray]
    noisy: MapNetwork
    rotated: MapNetwork  # the noisy network with `bad` edges replaced by rotated maps
    bad: list[tuple[int, int]]

    def error(self, maps: dict, edges=None) -> float:
        edges = sorted(maps) if edges is None else edges
        per_edge = []
        for i, j in edges:
            mesh = self.coll.meshes[j]
            x = mesh.vertices
            d = np.linalg.norm(x[maps[(i, j)]] - x[self.gt[(i, j)]], axis=1)
            per_edge.append(d.mean() / np.sqrt(mesh.area))
        return float(np.mean(per_edge))

    def result_error(self, result, edges=None) -> float:
        edges = sorted(self.gt) if edges is None else edges
        return self.error({e: result.p2p(*e) for e in edges}, edges)


@pytest.fixture(scope="module")
def setting() -> Setting:
    coll = make_collection(N_SHAPES, N_VERTICES, seed=0)
    shapes = prepare_shapes(coll.meshes, 100, n_samples=500)
    edges = [(i, j) for i in range(N_SHAPES) for j in range(N_SHAPES) if i != j]
    gt = {e: coll.ground_truth(*e) for e in edges}
    rng = np.random.default_rng(1)
    noisy = {e: coll.noisy_map(*e, NOISE, rng) for e in edges}
    # 20 % of the edges are globally wrong: a quarter turn about the long axis.
    bad = [edges[t] for t in np.sort(rng.choice(len(edges), len(edges) // 5, replace=False))]
    rotated = dict(noisy)
    for e in bad:
        rotated[e] = coll.rotated_map(*e, np.pi / 2)
    n_vertices = [m.n_vertices for m in coll.meshes]
    return Setting(
        coll,
        shapes,
        gt,
        MapNetwork(coll.names, n_vertices, noisy),
        MapNetwork(coll.names, n_vertices, rotated),
        bad,
    )


@pytest.fixture(scope="module")
def rotated_zoomout(setting) -> EdgeMapsResult:
    return ZoomOutNetwork(**SCHEDULE).fit(setting.shapes, setting.rotated)


@pytest.mark.parametrize("name", list(METHODS))
def test_every_method_lowers_the_error_of_noisy_maps(setting, name):
    init = setting.error(setting.noisy.maps)
    assert init > 0.04  # the noise is real
    result = make_method(name, **SCHEDULE).fit(setting.shapes, setting.noisy)
    assert setting.result_error(result) < 0.6 * init
    assert result.seconds and all(t >= 0 for t in result.seconds.values())
    for e in setting.noisy.edges:
        p2p = result.p2p(*e)
        assert p2p.shape == (setting.shapes[e[0]].n_vertices,)
        assert p2p.dtype == np.int64


def test_rotated_edges_defeat_pairwise_zoomout(setting, rotated_zoomout):
    good = [e for e in setting.rotated.edges if e not in setting.bad]
    on_bad = setting.result_error(rotated_zoomout, setting.bad)
    assert on_bad > 0.1
    assert on_bad > 3 * setting.result_error(rotated_zoomout, good)


@pytest.mark.parametrize("name", ["fn", "icsm", "fn+zoomout", "icsm+zoomout"])
def test_collection_methods_repair_rotated_edges(setting, rotated_zoomout, name):
    result = make_method(name, **SCHEDULE).fit(setting.shapes, setting.rotated)
    zoomout_bad = setting.result_error(rotated_zoomout, setting.bad)
    assert setting.result_error(result, setting.bad) < 0.3 * zoomout_bad
    assert setting.result_error(result) < 0.5 * setting.result_error(rotated_zoomout)


def test_fn_reweighting_singles_out_the_wrong_edges(setting):
    result = FunctionalMapNetwork().fit(setting.shapes, setting.rotated)
    good = [w for e, w in result.weights.items() if e not in setting.bad]
    assert max(result.weights[e] for e in setting.bad) < 0.5 * min(good)
    assert max(result.weights.values()) == pytest.approx(1.0)
    assert [Y.shape for Y in result.latent] == [(30, 30)] * N_SHAPES
    plain = FunctionalMapNetwork(n_irls=0).fit(setting.shapes, setting.rotated)
    assert set(plain.weights.values()) == {1.0}
    assert setting.result_error(result, setting.bad) < setting.result_error(plain, setting.bad)


def test_icsm_reroutes_the_wrong_edges_along_network_paths(setting):
    result = ICSM().fit(setting.shapes, setting.rotated)
    edges = set(setting.rotated.edges)
    for (i, j), nodes in result.paths.items():
        assert nodes[0] == i and nodes[-1] == j and len(nodes) >= 2
        assert all((s, t) in edges for s, t in zip(nodes[:-1], nodes[1:], strict=True))
    for e in setting.bad:
        assert len(result.paths[e]) > 2, e
    # With min_weight, an edge at weight >= min_weight keeps its own map.
    strict = ICSM(min_weight=0.2).fit(setting.shapes, setting.rotated)
    for e, nodes in strict.paths.items():
        if strict.weights[e] >= 0.2:
            assert nodes == list(e)


def test_icsm_without_cycles_keeps_every_edge(setting):
    pair = setting.shapes[:2]
    net = MapNetwork(
        setting.coll.names[:2],
        [s.n_vertices for s in pair],
        {(0, 1): setting.noisy.maps[(0, 1)], (1, 0): setting.noisy.maps[(1, 0)]},
    )
    result = ICSM().fit(pair, net)
    assert result.paths == {(0, 1): [0, 1], (1, 0): [1, 0]}


def test_hybrids_add_up_the_stages(setting):
    fn = FNZoomOut(k_final=40, step=10).fit(setting.shapes, setting.noisy)
    assert set(fn.seconds) == {"encode", "synchronize", "convert", "zoomout"}
    assert fn.params["k"] == 30 and fn.params["k_final"] == 40
    icsm = ICSMZoomOut(k_final=40, step=10).fit(setting.shapes, setting.noisy)
    assert set(icsm.seconds) == {"encode", "voting", "paths", "convert", "zoomout"}


def test_executor_gives_the_same_maps(setting):
    plain = SpectralICP(k=30).fit(setting.shapes, setting.noisy)
    with ThreadPoolExecutor(2) as pool:
        pooled = SpectralICP(k=30, executor=pool).fit(setting.shapes, setting.noisy)
    for e in setting.noisy.edges:
        np.testing.assert_array_equal(plain.maps[e], pooled.maps[e])


def test_inputs_are_checked(setting):
    with pytest.raises(ValueError, match="eigenpairs"):
        SpectralICP(k=120).fit(setting.shapes, setting.noisy)
    with pytest.raises(NetworkError, match="shapes"):
        ZoomOutNetwork().fit(setting.shapes[:4], setting.noisy)
    for bad in (
        lambda: SpectralICP(k=0),
        lambda: SpectralICP(n_iter=-1),
        lambda: FunctionalMapNetwork(latent_dim=31),
        lambda: FunctionalMapNetwork(n_irls=-1),
        lambda: ICSM(min_weight=0.0),
        lambda: ZoomOutNetwork(k_init=50, k_final=40),
    ):
        with pytest.raises(ValueError):
            bad()


def _toy() -> tuple[dict, list[int]]:
    rng = np.random.default_rng(0)
    n = [3, 4, 5, 2]
    maps = {(a, b): rng.integers(0, n[b], n[a]) for a, b in [(0, 1), (1, 2), (2, 3), (3, 2)]}
    return maps, n


def test_edge_maps_result_composes_along_shortest_paths():
    maps, n = _toy()
    res = EdgeMapsResult(["a", "b", "c", "d"], maps, n_vertices=tuple(n))
    np.testing.assert_array_equal(res.p2p(0, 1), maps[(0, 1)])
    np.testing.assert_array_equal(res.p2p("a", "d"), maps[(2, 3)][maps[(1, 2)][maps[(0, 1)]]])
    np.testing.assert_array_equal(res.p2p(1, 3), maps[(2, 3)][maps[(1, 2)]])
    np.testing.assert_array_equal(res.p2p(2, 2), np.arange(5))
    assert res.path(0, 3) == [0, 1, 2, 3]
    # A shortcut edge makes the path shorter.
    maps[(0, 2)] = np.array([4, 0, 2])
    res = EdgeMapsResult(["a", "b", "c", "d"], maps, n_vertices=tuple(n))
    assert res.path(0, 3) == [0, 2, 3]
    np.testing.assert_array_equal(res.p2p(0, 3), maps[(2, 3)][maps[(0, 2)]])
    with pytest.raises(KeyError, match="from d to a"):
        res.p2p("d", "a")
    with pytest.raises(KeyError, match="unknown shape"):
        res.p2p("a", "z")


def test_make_method_names_and_parameters():
    assert list(METHODS) == [
        "zoomout",
        "icp",
        "czo",
        "czo-iso",
        "auto",
        "czo-iso-literal",
        "fn",
        "icsm",
        "fn+zoomout",
        "icsm+zoomout",
    ]
    kinds = {
        "zoomout": ZoomOutNetwork,
        "icp": SpectralICP,
        "czo": ConsistentZoomOut,
        "czo-iso": ConsistentZoomOut,
        "auto": AutoConsistentZoomOut,
        "czo-iso-literal": ConsistentZoomOut,
        "fn": FunctionalMapNetwork,
        "icsm": ICSM,
        "fn+zoomout": FNZoomOut,
        "icsm+zoomout": ICSMZoomOut,
    }
    common = {"k_init": 10, "k_final": 60, "step": 2, "seed": 3, "executor": None}
    for name, cls in kinds.items():
        assert type(make_method(name, **common)) is cls
    assert make_method("czo").iso is False and make_method("czo-iso").iso is True
    # CZO-iso orthonormalises its latent bases by default; the literal variant does not.
    assert not make_method("czo").orthonormalize and make_method("czo-iso").orthonormalize
    literal = make_method("czo-iso-literal")
    assert literal.iso and not literal.orthonormalize
    # Eq. (5)'s nearest neighbours between the samples, as printed; soft maps by default.
    assert literal.sample_maps == "nearest" and make_method("czo-iso").sample_maps == "sinkhorn"
    assert make_method("czo", **common).get_params()["k_final"] == 60
    assert make_method("icp", **common).k == 60
    assert make_method("icp", k=40, k_final=60).k == 40
    assert make_method("icp", n_iter=4).n_iter == 4
    assert make_method("fn", **common).k == 30
    assert make_method("fn", k=20).k == 20
    assert make_method("icsm", **common).get_params()["seed"] == 3
    assert make_method("fn+zoomout", **common).get_params()["k_final"] == 60
    with ThreadPoolExecutor(1) as pool:
        assert make_method("zoomout", executor=pool).executor is pool
    with pytest.raises(ValueError, match="czo-iso"):
        make_method("CZO-ISO")
    with pytest.raises(ValueError, match="fixes iso"):
        make_method("czo", iso=True)
    with pytest.raises(TypeError, match="n_iter"):
        make_method("zoomout", n_iter=3)
