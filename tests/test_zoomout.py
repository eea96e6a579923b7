import numpy as np
import pytest

from czo.datasets.synthetic import make_pair
from czo.geometry.spectral import compute_basis
from czo.maps.knn import patches_from_positions
from czo.sync.zoomout import dimension_schedule, zoomout
from tests.conftest import mean_error


@pytest.fixture(scope="module")
def pair():
    coll = make_pair(3000, seed=3)
    bases = [compute_basis(m, 60, cache=False) for m in coll.meshes]
    return coll, bases


def test_recovers_the_map_between_two_triangulations_of_one_surface(pair):
    coll, (b0, b1) = pair
    edge = np.sqrt(2.0 / coll.meshes[1].n_vertices)  # typical edge length at unit area
    init = coll.noisy_map(0, 1, 0.08, np.random.default_rng(0))
    res = zoomout(
        init,
        b0,
        b1,
        k_init=10,
        k_final=60,
        step=5,
        n_samples=800,
        vertices_i=coll.meshes[0].vertices,
        vertices_j=coll.meshes[1].vertices,
    )
    e0, e1 = mean_error(coll, 0, 1, init), mean_error(coll, 0, 1, res.p2p_ij)
    assert e1 < 0.25 * e0
    # Exact recovery up to the triangulations: within about one edge length.
    assert e1 < 1.0 * edge
    assert res.fmap_ji.shape == (60, 60)


def test_patches_prune_the_dense_search_to_the_same_map(pair, monkeypatch):
    import czo.maps.convert as convert

    coll, (b0, b1) = pair
    init = coll.noisy_map(0, 1, 0.08, np.random.default_rng(0))
    kw = dict(k_init=10, k_final=60, step=5, n_samples=800, seed=2)
    plain = zoomout(init, b0, b1, **kw)
    # Patches of about 8 vertices (mesh_patches gives none below PRUNE_MIN_POINTS).
    p0, p1 = (patches_from_positions(m.vertices, m.n_vertices // 8) for m in coll.meshes)
    calls = []
    real = convert.nearest_neighbors_pruned
    monkeypatch.setattr(
        convert, "nearest_neighbors_pruned", lambda *a, **k: calls.append(a[2]) or real(*a, **k)
    )
    pruned = zoomout(init, b0, b1, patches_i=p0, patches_j=p1, **kw)
    assert calls == [p1]  # the dense map's search, among the vertices of S_1
    # Both dense searches in float32: the same map up to near-ties.
    assert (pruned.p2p_ij == plain.p2p_ij).mean() > 0.999


def test_full_mesh_mode_and_validation(pair):
    coll, (b0, b1) = pair
    init = coll.noisy_map(0, 1, 0.05, np.random.default_rng(1))
    res = zoomout(init, b0, b1, k_init=10, k_final=40, step=10, n_samples=None)
    assert mean_error(coll, 0, 1, res.p2p_ij) < 0.5 * mean_error(coll, 0, 1, init)
    with pytest.raises(ValueError, match="exceeds the bases"):
        zoomout(init, b0, b1, k_final=80)
    with pytest.raises(ValueError, match="zoomout initial map"):
        zoomout(init[:-1], b0, b1, k_final=40)


def test_schedule():
    assert dimension_schedule(20, 100, 5)[:3] == [20, 25, 30]
    assert dimension_schedule(30, 80, 2)[-1] == 80
    assert dimension_schedule(20, 33, 5) == [20, 25, 30, 33]
    with pytest.raises(ValueError):
        dimension_schedule(50, 20, 5)
