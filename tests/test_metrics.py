"""Tests for czo.evaluation.metrics against hand-computed values on small meshes."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from czo.evaluation.metrics import (
    bijectivity_error,
    compose_cycle,
    cumulative_curve,
    cycle_error,
    geodesic_error,
    return_error,
    symmetric_geodesic_error,
)
from czo.geometry.geodesic import GeodesicSolver
from czo.geometry.mesh import Mesh
from tests.conftest import icosphere


def rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    """Rotation matrix about unit ``axis`` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(angle) * k + (1 - np.cos(angle)) * k @ k


def nearest_vertex_map(mesh: Mesh, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    dist, p2p = cKDTree(mesh.vertices).query(points)
    return p2p, dist


def great_circle(u: np.ndarray, v: np.ndarray, radius: float) -> np.ndarray:
    cos = np.einsum("ij,ij->i", u, v) / radius**2
    return radius * np.arccos(np.clip(cos, -1.0, 1.0))


@pytest.fixture(scope="module")
def big_sphere():
    mesh = icosphere(radius=2.0, name="big sphere")
    return mesh, GeodesicSolver(mesh)


def test_geodesic_error_of_an_exact_symmetry(big_sphere):
    # A 72-degree turn about an icosahedron vertex maps the icosphere onto itself exactly.
    mesh, solver = big_sphere
    x = mesh.vertices
    rot = rotation(x[0] / np.linalg.norm(x[0]), 2 * np.pi / 5)
    p2p, snap = nearest_vertex_map(mesh, x @ rot.T)
    assert snap.max() < 1e-9
    ids = np.arange(0, mesh.n_vertices, 6)
    err = geodesic_error(mesh, p2p, ids, ids, solver=solver)
    # p is sent to R x_p, the ground truth is the identity: error = d(R x_p, x_p) / sqrt(A).
    expected = great_circle(x[p2p[ids]], x[ids], 2.0) / np.sqrt(mesh.area)
    far = expected > 0.15
    assert far.sum() > 200
    np.testing.assert_allclose(err[far], expected[far], rtol=0.03)
    assert np.all(err[expected == 0] < 1e-9)  # the vertices on the axis stay fixed


def test_geodesic_error_of_a_small_rotation(big_sphere):
    # Rotate by theta about z, then take the nearest vertex: near the equator the error is
    # about theta * R / sqrt(4 pi R^2), up to the snapping to vertices.
    mesh, solver = big_sphere
    theta, radius = 0.4, 2.0
    x = mesh.vertices
    p2p, _ = nearest_vertex_map(mesh, x @ rotation(np.array([0.0, 0.0, 1.0]), theta).T)
    equator = np.flatnonzero(np.abs(x[:, 2]) < 0.05 * radius)
    err = geodesic_error(mesh, p2p, equator, equator, solver=solver)
    exact = great_circle(x[p2p[equator]], x[equator], radius) / np.sqrt(mesh.area)
    np.testing.assert_allclose(err, exact, rtol=0.04)
    assert err.mean() == pytest.approx(theta * radius / np.sqrt(4 * np.pi * radius**2), rel=0.08)


def test_perfect_map_has_zero_error_and_solver_is_optional():
    mesh = icosphere(name="s")
    ids = np.arange(0, mesh.n_vertices, 50)
    err = geodesic_error(mesh, np.arange(mesh.n_vertices), ids, ids)
    np.testing.assert_allclose(err, 0.0, atol=1e-9)


def test_caching_solver_reuses_ground_truth_fields():
    mesh = icosphere(name="s")
    solver = GeodesicSolver(mesh, cache_bytes=2**24)
    plain = GeodesicSolver(mesh)
    ids = np.arange(0, mesh.n_vertices, 40)
    rng = np.random.default_rng(4)
    for _ in range(2):
        p2p = rng.integers(0, mesh.n_vertices, mesh.n_vertices)
        err = geodesic_error(mesh, p2p, ids, ids, solver)
        # Solved from the ground-truth side: the same fields serve every map into `mesh`.
        assert set(solver._cache) == set(ids.tolist())
        expected = plain.distances_from(ids)[np.arange(ids.size), p2p[ids]]
        np.testing.assert_allclose(err, expected / np.sqrt(mesh.area))


def test_symmetric_error_picks_the_mirrored_ground_truth(big_sphere):
    # The icosphere is symmetric under x -> -x; a map that flips it is wrong for the direct
    # ground truth and perfect for the mirrored one.
    mesh, solver = big_sphere
    x = mesh.vertices
    mirror, snap = nearest_vertex_map(mesh, x * [-1.0, 1.0, 1.0])
    assert snap.max() < 1e-9
    ids = np.arange(0, mesh.n_vertices, 20)
    res = symmetric_geodesic_error(mesh, mirror, ids, ids, mirror[ids], solver=solver)
    assert res.used_mirrored
    np.testing.assert_allclose(res.mirrored, 0.0, atol=1e-9)
    np.testing.assert_array_equal(res.errors, res.mirrored)
    np.testing.assert_allclose(res.direct, geodesic_error(mesh, mirror, ids, ids, solver))
    assert res.direct.mean() > 0.2
    # The choice is made once for the pair, not per point.
    identity = np.arange(mesh.n_vertices)
    res = symmetric_geodesic_error(mesh, identity, ids, ids, mirror[ids], solver=solver)
    assert not res.used_mirrored
    np.testing.assert_allclose(res.errors, 0.0, atol=1e-9)
    errors, direct, mirrored, used = res  # a plain tuple as well
    assert errors is direct and not used


def test_geodesic_error_validation(big_sphere):
    mesh, solver = big_sphere
    n = mesh.n_vertices
    ok = np.arange(n)
    ids = np.arange(5)
    with pytest.raises(ValueError, match=r"map source -> big sphere: values out of range"):
        geodesic_error(mesh, np.full(10, n), ids, ids, solver)
    with pytest.raises(ValueError, match=r"ground-truth ids on source of big sphere.*\[0, 9\]"):
        geodesic_error(mesh, ok[:10], np.array([10]), np.array([0]), solver)
    with pytest.raises(
        ValueError, match="ground-truth ids on big sphere: has 4 entries, expected 5"
    ):
        geodesic_error(mesh, ok, ids, ids[:4], solver)
    with pytest.raises(ValueError, match="expected integer indices"):
        geodesic_error(mesh, ok.astype(float), ids, ids, solver)
    with pytest.raises(ValueError, match="mirrored ground-truth ids on big sphere: has 4"):
        symmetric_geodesic_error(mesh, ok, ids, ids, ids[:4], solver)
    other = icosphere(name="other")
    small = Mesh(other.vertices[:100], other.faces[:10], name="other")
    with pytest.raises(ValueError, match="built for 'big sphere'.*not for target 'other'"):
        geodesic_error(small, ok[:100], ids, ids, solver)
    # Same name and size but other units (e.g. not area-normalised): refused too.
    scaled = Mesh(2 * mesh.vertices, mesh.faces, name=mesh.name)
    with pytest.raises(ValueError, match="geometry differs"):
        geodesic_error(scaled, ok, ids, ids, solver)


# ---- bijectivity and cycles -------------------------------------------------------------


@pytest.fixture
def triangle():
    # A 3-4-5 right triangle of area 6.
    return Mesh(np.array([[0.0, 0, 0], [3, 0, 0], [0, 4, 0]]), np.array([[0, 1, 2]]), name="tri")


def test_bijectivity_of_a_permutation_and_its_inverse_is_zero():
    mesh = icosphere(name="s")
    perm = np.random.default_rng(0).permutation(mesh.n_vertices)
    np.testing.assert_array_equal(bijectivity_error(mesh, perm, np.argsort(perm)), 0.0)


def test_bijectivity_of_a_shifted_map(triangle):
    # T_ij = [1, 2, 0] onto a 3-vertex shape, T_ji = identity: p comes back as p + 1 mod 3.
    err = bijectivity_error(triangle, np.array([1, 2, 0]), np.array([0, 1, 2]))
    np.testing.assert_allclose(err, np.array([3.0, 5.0, 4.0]) / np.sqrt(6.0))


def test_bijectivity_goes_through_a_larger_shape(triangle):
    # S_j has 5 vertices: T_ij picks 3 of them, T_ji sends vertices 4 and 1 back to 0 and 2.
    p2p_ij = np.array([4, 1, 3])
    p2p_ji = np.array([0, 2, 1, 0, 0])
    # p=0 -> 4 -> 0 (0), p=1 -> 1 -> 2 (|x1-x2| = 5), p=2 -> 3 -> 0 (|x2-x0| = 4).
    np.testing.assert_allclose(
        bijectivity_error(triangle, p2p_ij, p2p_ji), np.array([0.0, 5.0, 4.0]) / np.sqrt(6.0)
    )


def test_compose_direction():
    p2p_12 = np.array([2, 0, 1])  # S_1 (3 vertices) -> S_2 (3)
    p2p_23 = np.array([10, 11, 12])  # S_2 -> S_3
    np.testing.assert_array_equal(compose_cycle([p2p_12, p2p_23]), [12, 10, 11])
    np.testing.assert_array_equal(compose_cycle([p2p_12]), p2p_12)
    with pytest.raises(ValueError, match="at least one map"):
        compose_cycle([])
    with pytest.raises(ValueError, match="map 0 of the path produces vertex ids up to 2.*only 2"):
        compose_cycle([p2p_12, np.array([0, 1])])


def test_consistent_cycles_have_zero_error():
    mesh = icosphere(name="s")
    n = mesh.n_vertices
    rng = np.random.default_rng(3)
    p2p_12, p2p_23, p2p_34 = (rng.permutation(n) for _ in range(3))
    p2p_41 = np.argsort(compose_cycle([p2p_12, p2p_23, p2p_34]))
    np.testing.assert_array_equal(cycle_error(mesh, [p2p_12, p2p_23, p2p_34, p2p_41]), 0.0)
    p2p_31 = np.argsort(p2p_23[p2p_12])
    np.testing.assert_array_equal(cycle_error(mesh, [p2p_12, p2p_23, p2p_31]), 0.0)


def test_cycle_error_of_an_inconsistent_cycle(triangle):
    # Three shapes with 3, 4 and 2 vertices; the loop sends 0 -> 1, 1 -> 1, 2 -> 0.
    p2p_12 = np.array([3, 0, 2])
    p2p_23 = np.array([1, 0, 0, 1])
    p2p_31 = np.array([0, 1])
    # p=0 -> 3 -> 1 -> 1 ; p=1 -> 0 -> 1 -> 1 ; p=2 -> 2 -> 0 -> 0.
    np.testing.assert_array_equal(compose_cycle([p2p_12, p2p_23, p2p_31]), [1, 1, 0])
    np.testing.assert_allclose(
        cycle_error(triangle, [p2p_12, p2p_23, p2p_31]), np.array([3.0, 0.0, 4.0]) / np.sqrt(6)
    )
    # A 2-cycle is the bijectivity error.
    two = [np.array([1, 2, 0]), np.array([0, 1, 2])]
    np.testing.assert_array_equal(cycle_error(triangle, two), bijectivity_error(triangle, *two))


def test_cycle_validation(triangle):
    with pytest.raises(ValueError, match="tri: a cycle needs at least 2 maps, got 1"):
        cycle_error(triangle, [np.array([0, 1, 2])])
    with pytest.raises(ValueError, match="cycle from tri: has 2 entries, expected 3"):
        cycle_error(triangle, [np.array([0, 1]), np.array([0, 1])])
    with pytest.raises(ValueError, match=r"last map of the cycle back to tri: values out of range"):
        cycle_error(triangle, [np.array([0, 1, 2]), np.array([0, 1, 5])])
    with pytest.raises(ValueError, match="tri.*has 2 entries, expected 3"):
        bijectivity_error(triangle, np.array([0, 1]), np.array([0, 1]))
    with pytest.raises(ValueError, match="produces vertex ids up to 4"):
        bijectivity_error(triangle, np.array([0, 1, 4]), np.array([0, 1, 2]))


# ---- cumulative curve -------------------------------------------------------------------


def test_cumulative_curve_on_a_tiny_array():
    errors = np.array([0.0, 0.1, 0.1, 0.3])
    thr, frac = cumulative_curve(errors, np.array([0.0, 0.05, 0.1, 0.25, 0.3]))
    np.testing.assert_array_equal(thr, [0.0, 0.05, 0.1, 0.25, 0.3])
    np.testing.assert_allclose(frac, [0.25, 0.25, 0.75, 0.75, 1.0])
    thr, frac = cumulative_curve(errors)
    assert thr.shape == frac.shape == (100,)
    assert thr[0] == 0.0 and thr[-1] == 0.25
    assert frac[0] == 0.25 and frac[-1] == 0.75
    assert np.all(np.diff(frac) >= 0)


def test_cumulative_curve_validation():
    with pytest.raises(ValueError, match="no errors"):
        cumulative_curve(np.array([]))
    with pytest.raises(ValueError, match="NaN"):
        cumulative_curve(np.array([0.1, np.nan]))
    with pytest.raises(ValueError, match="1-D"):
        cumulative_curve(np.array([0.1]), np.zeros((2, 2)))


# ---- real data --------------------------------------------------------------------------


def test_real_tosca_initial_map_error(data_dir):
    if not (data_dir / "tosca_r" / "dataset.toml").is_file():
        pytest.skip(f"no tosca_r in {data_dir}")
    from czo.datasets.described import load_dataset

    ds = load_dataset(data_dir / "tosca_r")
    target = ds.load_mesh("cat1")
    p2p = ds.init_map("WKSini_direct", "cat0", "cat1")
    ids_a, ids_b = ds.gt_correspondence("cat0", "cat1")
    _, ids_b_sym = ds.gt_correspondence("cat0", "cat1", symmetric=True)
    sub = slice(None, None, 10)  # 500 of the 5000 points keeps this under a second
    res = symmetric_geodesic_error(target, p2p, ids_a[sub], ids_b[sub], ids_b_sym[sub])
    # Noisy WKS maps (README: mean error about 0.1 over the set); orientation-preserving.
    assert 0.01 < res.direct.mean() < 0.2
    assert not res.used_mirrored and res.mirrored.mean() > res.direct.mean()


def test_return_error_on_chosen_vertices(triangle):
    # Vertices 2 and 0 came back to 0 and 0: distances 4 and 0 on the 3-4-5 triangle.
    np.testing.assert_allclose(
        return_error(triangle, np.array([2, 0]), np.array([0, 0])), np.array([4.0, 0.0]) / 6**0.5
    )
    # On every vertex it is the cycle error of the composed loop.
    two = [np.array([1, 2, 0]), np.array([0, 1, 2])]
    np.testing.assert_array_equal(
        return_error(triangle, np.arange(3), compose_cycle(two)), cycle_error(triangle, two)
    )
    with pytest.raises(ValueError, match="round trip back to tri: has 1 entries, expected 2"):
        return_error(triangle, np.array([0, 1]), np.array([0]))
    with pytest.raises(ValueError, match="vertices of tri: values out of range"):
        return_error(triangle, np.array([0, 3]), np.array([0, 0]))
