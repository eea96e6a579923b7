import numpy as np
import pytest
from scipy.spatial.distance import cdist

from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.shape import mesh_patches
from czo.geometry.spectral import compute_basis
from czo.maps.knn import (
    PRUNE_MIN_POINTS,
    Patches,
    mutual_nearest_neighbors,
    nearest_neighbors,
    nearest_neighbors_checked,
    nearest_neighbors_pruned,
    patches_from_positions,
    patches_from_seeds,
)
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


@pytest.fixture(scope="module")
def sphere_embeddings():
    """Two spectral embeddings of one surface, as ZoomOut searches them: the queries are
    the basis rows ``(n, 40)`` of a jittered sphere, the points those of another
    triangulation through a near-orthogonal functional map; and the points' patches."""
    rng = np.random.default_rng(3)
    mesh_x, mesh_y = sphere_mesh(3000, seed=1), sphere_mesh(2500, seed=2)
    bx = compute_basis(mesh_x, 40, cache=False)
    by = compute_basis(mesh_y, 40, cache=False)
    # A functional map S_y -> S_x: identity up to the eigenspaces' rotations, plus noise.
    fmap = np.linalg.qr(np.eye(40) + 0.05 * rng.standard_normal((40, 40)))[0]
    Y = by.evecs @ fmap.T
    seeds = farthest_point_sampling(mesh_y.vertices, 250, seed=0)
    return bx.evecs, Y, patches_from_seeds(mesh_y.vertices, seeds), mesh_x


@pytest.mark.parametrize("n_jobs", [1, 2])
def test_pruned_search_is_the_full_search_on_surface_embeddings(sphere_embeddings, n_jobs):
    X, Y, patches, mesh_x = sphere_embeddings
    ref = brute(X, Y)
    got = nearest_neighbors_pruned(X, Y, patches, dtype=np.float64, n_jobs=n_jobs)
    np.testing.assert_array_equal(got, ref)
    # Queries in the order of their own surface patches (shared candidates): the same map.
    order_x = patches_from_seeds(
        mesh_x.vertices, farthest_point_sampling(mesh_x.vertices, 300)
    ).order
    np.testing.assert_array_equal(
        nearest_neighbors_pruned(X, Y, patches, query_order=order_x, dtype=np.float64), ref
    )
    # float32 candidates: the float32 full search's map, up to near-ties.
    f32 = nearest_neighbors_pruned(X, Y, patches, query_order=order_x, n_jobs=n_jobs)
    assert (f32 == ref).mean() > 0.999
    assert (f32 == nearest_neighbors(X, Y, dtype=np.float32)).mean() > 0.999


def test_pruned_search_is_exact_for_any_partition():
    # No surface: Gaussian points, patches from random seeds (large, overlapping radii),
    # and from every point its own patch; duplicates and queries on the points.
    rng = np.random.default_rng(11)
    Y = rng.standard_normal((700, 12))
    Y[650:] = Y[:50]  # duplicate points (tie: either copy)
    X = np.vstack([rng.standard_normal((1001, 12)), Y[100:140]])
    ref_dist = cdist(X, Y).min(axis=1)
    for seeds in (rng.choice(700, 37, replace=False), np.arange(700), np.array([5])):
        patches = patches_from_seeds(Y, seeds)
        assert patches.n_patches == seeds.size and patches.n_points == 700
        got = nearest_neighbors_pruned(X, Y, patches, dtype=np.float64)
        np.testing.assert_allclose(np.linalg.norm(X - Y[got], axis=1), ref_dist, rtol=0, atol=1e-12)
        # The nearest point itself, or a copy of it: the rows are equal.
        np.testing.assert_array_equal(Y[got], Y[brute(X, Y)])
        np.testing.assert_array_equal(got[1001:], np.arange(100, 140))  # each query on its point


def test_pruned_search_keeps_a_far_patch_whose_edge_holds_the_nearest_point():
    # On a line: patch A = {0}, patch B = {0.3, 1, ..., 10} represented by 10.  From 0.2 the
    # nearest representative is 0 (0.2 away), but the nearest point is 0.3, in B, whose
    # representative is 9.8 away: only B's full radius (9.7) keeps it.
    line = np.r_[0.0, 0.3, np.arange(1.0, 11.0)]
    Y = np.column_stack([line, np.zeros((line.size, 2))])
    patches = Patches(np.arange(line.size), np.array([0, 1, line.size]), np.array([0, 11]))
    # (Queries share the candidates of their tile, so all of these are near 0.)
    X = np.column_stack([np.array([0.2, 0.1, 0.16]), np.zeros((3, 2))])
    for dtype in (np.float64, np.float32):
        got = nearest_neighbors_pruned(X, Y, patches, dtype=dtype)
        np.testing.assert_array_equal(got, [1, 0, 1])


@pytest.mark.parametrize("d", [1, 2, 3])
def test_pruned_search_is_exact_in_few_dimensions_far_from_the_origin(d):
    # Far from the origin the scores ||y||^2 - 2 x.y lose digits (in the full search too):
    # the pruned search's pick must be within that rounding of the true minimum, which
    # it would not be if a patch holding the nearest point were skipped.
    rng = np.random.default_rng(d)
    for offset in (0.0, 1e3, 1e6):
        Y = rng.standard_normal((3000, d)) + offset
        X = rng.standard_normal((700, d)) + offset
        patches = patches_from_positions(Y, 300)
        best2 = cdist(X, Y, "sqeuclidean").min(axis=1)
        scale = (np.abs(np.vstack([X, Y])).max() * np.sqrt(d)) ** 2
        for dtype, u in ((np.float64, 2.0**-52), (np.float32, 2.0**-24)):
            got = nearest_neighbors_pruned(X, Y, patches, dtype=dtype)
            found2 = np.einsum("ij,ij->i", X - Y[got], X - Y[got])
            assert (found2 - best2 <= 4 * (d + 4) * u * scale).all()


def test_patches_from_seeds_partitions_the_rows():
    rng = np.random.default_rng(2)
    pts = rng.standard_normal((500, 3))
    seeds = np.array([3, 77, 200, 499])
    p = patches_from_seeds(pts, seeds)
    np.testing.assert_array_equal(np.sort(p.order), np.arange(500))
    assert p.starts[0] == 0 and p.starts[-1] == 500 and (np.diff(p.starts) > 0).all()
    np.testing.assert_array_equal(p.order[p.reps], seeds)  # each seed represents its patch
    # Each row is in the patch of its nearest seed.
    nearest = cdist(pts, pts[seeds]).argmin(axis=1)
    for t in range(4):
        assert (nearest[p.order[p.starts[t] : p.starts[t + 1]]] == t).all()


def test_patches_from_positions_are_compact_and_about_as_many_as_asked():
    mesh = sphere_mesh(4000, seed=5)  # unit area
    for wanted in (40, 400):
        p = patches_from_positions(mesh.vertices, wanted)
        assert 0.85 * wanted <= p.n_patches <= 1.15 * wanted
        np.testing.assert_array_equal(np.sort(p.order), np.arange(4000))
        assert (np.diff(p.starts) > 0).all()
        # Each patch lies within a few cell sizes of its representative.
        cell = np.sqrt(1.0 / wanted)
        label = np.repeat(np.arange(p.n_patches), np.diff(p.starts))
        rep = mesh.vertices[p.order[p.reps]][label]
        assert np.linalg.norm(mesh.vertices[p.order] - rep, axis=1).max() < 2.0 * cell
    # A shape's patches: about 8 vertices each, none below PRUNE_MIN_POINTS vertices.
    big = mesh_patches(sphere_mesh(4000))
    assert 0.85 * 500 <= big.n_patches <= 1.15 * 500
    assert mesh_patches(sphere_mesh(PRUNE_MIN_POINTS - 1)) is None
    # Degenerate inputs: one row, identical rows, more patches than rows.
    assert patches_from_positions(np.zeros((1, 3)), 10).n_patches == 1
    assert patches_from_positions(np.ones((50, 3)), 10).n_patches == 1
    assert patches_from_positions(np.eye(3), 10).n_patches == 3
    with pytest.raises(ValueError, match="finite"):
        patches_from_positions(np.array([[0.0, np.nan, 0.0]]), 1)


def test_pruned_search_refuses_what_does_not_fit(sphere_embeddings):
    X, Y, patches, _ = sphere_embeddings
    with pytest.raises(ValueError, match="do not match"):
        nearest_neighbors_pruned(X[:, :5], Y, patches)
    with pytest.raises(ValueError, match="patches of 2500 points for 2499 rows"):
        nearest_neighbors_pruned(X, Y[:-1], patches)
    with pytest.raises(ValueError, match="query_order"):
        nearest_neighbors_pruned(X, Y, patches, query_order=np.arange(5))
    twice = np.arange(X.shape[0])
    twice[5] = 4
    with pytest.raises(ValueError, match="permutation"):
        nearest_neighbors_pruned(X, Y, patches, query_order=twice)
    for bad_x, bad_y in ((X.copy(), Y), (X, Y.copy())):
        (bad_x if bad_x is not X else bad_y)[7, 3] = np.nan
        with pytest.raises(ValueError, match="finite"):
            nearest_neighbors_pruned(bad_x, bad_y, patches)
    with pytest.raises(ValueError, match="permutation"):
        Patches(np.array([0, 0, 2]), np.array([0, 3]), np.array([0]))
    with pytest.raises(ValueError, match="starts"):
        Patches(np.arange(3), np.array([0, 0, 3]), np.array([0, 1]))
    with pytest.raises(ValueError, match="own patch"):
        Patches(np.arange(3), np.array([0, 1, 3]), np.array([0, 0]))
    pts = np.zeros((10, 3))
    for bad in ([], [1, 1], [3, 10], [-1]):
        with pytest.raises(ValueError, match="seeds"):
            patches_from_seeds(pts, np.array(bad, dtype=np.int64))


def test_czo_result_dense_maps_are_pruned_by_the_shapes_patches(monkeypatch):
    # With patches (set by fit for shapes of PRUNE_MIN_POINTS vertices or more) the dense
    # maps are searches pruned by the target's patches, still the exact minimisers in
    # float64; chosen vertices are searched in full.
    import czo.maps.knn as knn_mod
    import czo.sync.result as result_mod
    from czo.maps.knn import patches_from_positions
    from czo.sync.result import CZOResult

    rng = np.random.default_rng(10)
    emb = [rng.standard_normal((n, 12)) for n in (700, 650, 500)]
    patches = [patches_from_positions(e[:, :3], len(e) // 8) for e in emb[:2]] + [None]
    res = CZOResult(names=["a", "b", "c"], embeddings=emb, cclb=[np.eye(12)] * 3, patches=patches)
    calls = []
    real = result_mod.nearest_neighbors_pruned
    for module in (result_mod, knn_mod):  # single directions, and pairs both ways
        monkeypatch.setattr(
            module, "nearest_neighbors_pruned", lambda *a, **k: calls.append(1) or real(*a, **k)
        )
    edges = [(0, 1), (1, 0), (2, 0), (1, 2)]
    maps = res.edge_maps(edges, dtype=np.float64)
    # (0, 1) both ways pruned, (2, 0) by S_0's patches; S_2 has none to prune (1, 2).
    assert len(calls) == 3
    calls.clear()
    res.p2p_pair(0, 2)  # one shape without patches: one score matrix both ways
    assert not calls
    for i, j in edges:
        np.testing.assert_array_equal(maps[(i, j)], brute(emb[i], emb[j]))
    calls.clear()
    verts = np.array([3, 0, 699])
    np.testing.assert_array_equal(
        res.p2p(0, 1, vertices=verts, dtype=np.float64), brute(emb[0][verts], emb[1])
    )
    assert not calls
    with pytest.raises(ValueError, match="shape 'b' has patches of 700 vertices"):
        CZOResult(
            names=["a", "b"], embeddings=emb[:2], cclb=[np.eye(12)] * 2, patches=patches[:1] * 2
        )
    with pytest.raises(ValueError, match="2 patches for 3 shapes"):
        CZOResult(names=["a", "b", "c"], embeddings=emb, cclb=[np.eye(12)] * 3, patches=patches[:2])


def test_mutual_pruned_search_is_both_exact_maps_with_or_without_patches(monkeypatch):
    import czo.maps.knn as knn_mod
    from czo.maps.knn import mutual_nearest_neighbors_pruned, patches_from_positions

    rng = np.random.default_rng(11)
    X, Y = rng.standard_normal((600, 10)), rng.standard_normal((450, 10))
    px, py = (patches_from_positions(P[:, :3], len(P) // 8) for P in (X, Y))
    calls = []
    real = knn_mod.nearest_neighbors_pruned
    monkeypatch.setattr(
        knn_mod, "nearest_neighbors_pruned", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    for patches, pruned in (((px, py), 2), ((px, None), 0), ((None, py), 0)):
        calls.clear()
        x_to_y, y_to_x = mutual_nearest_neighbors_pruned(X, Y, *patches, dtype=np.float64)
        assert len(calls) == pruned
        np.testing.assert_array_equal(x_to_y, brute(X, Y))
        np.testing.assert_array_equal(y_to_x, brute(Y, X))
