import numpy as np
import pytest
from scipy.spatial.distance import cdist

from czo.geometry.spectral import compute_basis
from czo.maps.knn import mutual_nearest_neighbors, nearest_neighbors, nearest_neighbors_checked
from tests.conftest import sphere_mesh


def brute(X, Y):
    return cdist(X, Y).argmin(axis=1)


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_matches_brute_force_across_tiles(n_jobs):
    rng = np.random.default_rng(0)
    # Sizes straddle the row and column tile sizes.
    X = rng.standard_normal((2500, 40))
    Y = rng.standard_normal((4200, 40))
    np.testing.assert_array_equal(nearest_neighbors(X, Y, n_jobs=n_jobs), brute(X, Y))


def test_mutual_matches_brute_force_both_ways():
    rng = np.random.default_rng(5)
    X = rng.standard_normal((1000, 30))
    Y = rng.standard_normal((1200, 30))
    x_to_y, y_to_x = mutual_nearest_neighbors(X, Y)
    np.testing.assert_array_equal(x_to_y, brute(X, Y))
    np.testing.assert_array_equal(y_to_x, brute(Y, X))
    with pytest.raises(ValueError, match="differ"):
        mutual_nearest_neighbors(X, Y[:, :5])


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_mutual_threads_give_the_maps_of_one_pass(dtype):
    rng = np.random.default_rng(7)
    # 3000 query rows: 14 float64 tiles (2 MiB / (8 x 1200) = 218 rows), split in 2 or 3 ranges.
    X = rng.standard_normal((3000, 20))
    Y = rng.standard_normal((1200, 20))
    X[2900] = X[10]  # a tie across ranges: the lower row wins, as in one pass
    Y[5] = X[10] + 1e-3
    one = mutual_nearest_neighbors(X, Y, dtype=dtype)
    for n_jobs in (2, 3, None):
        for got, ref in zip(
            mutual_nearest_neighbors(X, Y, dtype=dtype, n_jobs=n_jobs), one, strict=True
        ):
            np.testing.assert_array_equal(got, ref)
    if dtype == np.float64:
        np.testing.assert_array_equal(one[0], brute(X, Y))
        np.testing.assert_array_equal(one[1], brute(Y, X))
        assert one[1][5] == 10


def test_distances_and_float32():
    rng = np.random.default_rng(1)
    X, Y = rng.standard_normal((300, 64)), rng.standard_normal((500, 64))
    idx, dist = nearest_neighbors(X, Y, return_distances=True)
    np.testing.assert_allclose(dist, cdist(X, Y).min(axis=1), rtol=1e-10)
    assert (nearest_neighbors(X, Y, dtype=np.float32) == idx).mean() > 0.99


def test_spectral_embeddings_of_two_meshes():
    # Cross-shape spectral embeddings: the setting the refinement uses.
    a = compute_basis(sphere_mesh(3000, seed=2), 60, cache=False)
    b = compute_basis(sphere_mesh(3300, seed=3), 60, cache=False)
    X, Y = a.evecs[:, :60], b.evecs[:, :60]
    np.testing.assert_array_equal(nearest_neighbors(X, Y), brute(X, Y))


def test_real_meshes_against_brute_force(data_dir):
    from czo.io.meshes import load_mesh

    m1 = load_mesh(data_dir / "faust_r" / "meshes" / "tr_reg_000.off", normalize=True)
    m2 = load_mesh(data_dir / "faust_r" / "meshes" / "tr_reg_001.off", normalize=True)
    X = compute_basis(m1, 50, cache=False).evecs
    Y = compute_basis(m2, 50, cache=False).evecs
    got = nearest_neighbors(X, Y)
    ref = brute(X, Y)
    # Exact up to float64 rounding: any disagreement must be a tie at 1e-9 relative.
    d = cdist(X, Y)
    diff = got != ref
    rows = np.flatnonzero(diff)
    np.testing.assert_allclose(d[rows, got[rows]], d[rows, ref[rows]], rtol=1e-9)
    assert diff.mean() < 1e-3


def test_bad_shapes():
    with pytest.raises(ValueError, match="do not match"):
        nearest_neighbors(np.zeros((3, 2)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="no points"):
        nearest_neighbors(np.zeros((3, 2)), np.zeros((0, 2)))


def test_mutual_in_float32_picks_a_neighbour_as_near_as_float64():
    rng = np.random.default_rng(6)
    # Sizes straddle the float32 row tile (2 MiB / (4 bytes x 700) = 748 rows).
    X = rng.standard_normal((1600, 50))
    Y = rng.standard_normal((700, 50))
    x_to_y, y_to_x = mutual_nearest_neighbors(X, Y, dtype=np.float32)
    d = cdist(X, Y)
    for got, dist in ((x_to_y, d), (y_to_x, d.T)):
        exact = dist.argmin(axis=1)
        assert (got == exact).mean() > 0.99
        # Where the float32 search differs, its choice is a near-tie of the exact one.
        rows = np.arange(len(got))
        np.testing.assert_allclose(dist[rows, got], dist[rows, exact], rtol=1e-5)


def test_czo_result_edge_maps_are_both_directions_of_each_pair():
    from czo.sync.result import CZOResult

    rng = np.random.default_rng(8)
    emb = [rng.standard_normal((n, 12)) for n in (400, 530, 610)]
    res = CZOResult(names=["a", "b", "c"], embeddings=emb, cclb=[np.eye(12)] * 3)
    edges = [(1, 0), (0, 1), (2, 0), (1, 1)]  # a pair both ways, one direction, a loop
    maps = res.edge_maps(edges, dtype=np.float64)
    assert list(maps) == edges
    for i, j in edges:
        np.testing.assert_array_equal(maps[(i, j)], brute(emb[i], emb[j]))
    p01, p10 = res.p2p_pair("a", "b", dtype=np.float64)
    np.testing.assert_array_equal(p01, maps[(0, 1)])
    np.testing.assert_array_equal(p10, maps[(1, 0)])


def test_checked_search_is_the_float64_search_with_near_ties():
    rng = np.random.default_rng(9)
    # 2000 x 1500: several row tiles (2 MiB / (4 bytes x 1500) = 349 rows), two threads.
    X = rng.standard_normal((2000, 60))
    Y = rng.standard_normal((1500, 60))
    # Near-ties below float32 resolution: a copy of a point moved by 1e-9, whose float32
    # scores equal the original's, and exact duplicates (the lower index wins).
    Y[700] = X[3] + 1e-3
    Y[701] = Y[700] + 1e-9 * rng.standard_normal(60)
    Y[1400] = Y[20]
    X[5] = Y[1400] + 1e-4
    d = cdist(X, Y)
    exact = d.argmin(axis=1)
    assert exact[5] == 20
    for n_jobs in (1, 2):
        np.testing.assert_array_equal(nearest_neighbors_checked(X, Y, n_jobs=n_jobs), exact)
    with pytest.raises(ValueError, match="do not match"):
        nearest_neighbors_checked(X, Y[:, :5])
