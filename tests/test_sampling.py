import numpy as np
from scipy.spatial.distance import cdist

from czo.geometry.sampling import farthest_point_sampling


def test_fps_is_deterministic_distinct_and_spread():
    pts = np.random.default_rng(0).random((3000, 3))
    a = farthest_point_sampling(pts, 200, seed=5)
    b = farthest_point_sampling(pts, 200, seed=5)
    np.testing.assert_array_equal(a, b)
    assert len(set(a.tolist())) == 200
    # Greedy FPS is a 2-approximation of the k-center optimum: every point lies within the
    # covering radius, and samples are pairwise at least that far apart.
    cover = cdist(pts, pts[a]).min(axis=1).max()
    d = cdist(pts[a], pts[a]) + np.eye(200) * 1e9
    assert d.min() >= cover - 1e-12
    rand = cdist(pts, pts[np.random.default_rng(1).choice(3000, 200)]).min(axis=1).max()
    assert cover < rand


def test_fps_all_points_and_start():
    pts = np.random.default_rng(0).random((10, 3))
    np.testing.assert_array_equal(farthest_point_sampling(pts, 50), np.arange(10))
    assert farthest_point_sampling(pts, 3, start=7)[0] == 7
