"""Tests for czo.geometry.geodesic: heat-method distances against the analytic sphere, batching,
pairing, caching and validation."""

from __future__ import annotations

import numpy as np
import pytest

from czo.errors import MapError
from czo.geometry import geodesic
from czo.geometry.geodesic import GeodesicSolver
from czo.geometry.mesh import Mesh
from tests.conftest import icosphere


def great_circle(mesh: Mesh, a: np.ndarray, b: np.ndarray, radius: float = 1.0) -> np.ndarray:
    """Exact distances between points of a sphere of ``radius``: ``(len(a), len(b))``."""
    u = mesh.vertices / np.linalg.norm(mesh.vertices, axis=1, keepdims=True)
    return radius * np.arccos(np.clip(u[a] @ u[b].T, -1.0, 1.0))


@pytest.fixture(scope="module")
def unit_sphere():
    mesh = icosphere()
    return mesh, GeodesicSolver(mesh)


def test_sphere_distances_match_great_circles(unit_sphere):
    mesh, solver = unit_sphere
    sources = np.arange(0, mesh.n_vertices, 97)
    dist = solver.distances_from(sources)
    assert dist.shape == (sources.size, mesh.n_vertices) and dist.dtype == np.float64
    truth = great_circle(mesh, sources, np.arange(mesh.n_vertices))
    np.testing.assert_allclose(dist[np.arange(sources.size), sources], 0.0, atol=1e-9)
    rel = np.abs(dist - truth) / np.maximum(truth, 1e-12)
    assert rel[truth > 0.5].max() < 0.03
    assert rel[(truth > 0.3) & (truth <= 0.5)].max() < 0.04
    assert np.median(rel[truth > 0.3]) < 0.015


def test_distances_scale_with_the_mesh():
    small, big = icosphere(3), icosphere(3, radius=2.5)
    d_small = GeodesicSolver(small).distances_from(np.array([5]))
    d_big = GeodesicSolver(big).distances_from(np.array([5]))
    np.testing.assert_allclose(d_big, 2.5 * d_small, rtol=1e-6, atol=1e-9)


def test_pairwise_matches_full_fields(unit_sphere):
    mesh, solver = unit_sphere
    rng = np.random.default_rng(1)
    a = rng.integers(0, mesh.n_vertices, 300)
    b = rng.integers(0, 40, 300)  # few unique: b becomes the source side
    got = solver.pairwise(a, b)
    full = solver.distances_from(np.arange(40))
    np.testing.assert_allclose(got, full[b, a], rtol=1e-12)
    # Argument order does not matter: the same (fewer-unique) side is used as sources.
    np.testing.assert_allclose(solver.pairwise(b, a), got, rtol=1e-12)
    a_few = a % 7
    direct = solver.distances_from(np.arange(7))[a_few, b]
    np.testing.assert_allclose(solver.pairwise(a_few, b), direct, rtol=1e-12)
    # Sources on the other side: heat distances are symmetric up to discretisation error.
    np.testing.assert_allclose(direct, full[b, a_few], rtol=0.02, atol=0.01)


def test_pairwise_in_several_blocks(unit_sphere, monkeypatch):
    mesh, solver = unit_sphere
    rng = np.random.default_rng(2)
    a = rng.integers(0, mesh.n_vertices, 200)
    b = rng.integers(0, mesh.n_vertices, 200)
    expected = solver.pairwise(a, b)
    monkeypatch.setattr(geodesic, "_BLOCK_BYTES", 8 * mesh.n_vertices * 3)  # 3 fields a block
    np.testing.assert_array_equal(solver.pairwise(a, b), expected)
    assert solver.pairwise(a[:0], b[:0]).shape == (0,)


class CountingSolver:
    """Stands in for the potpourri3d solver, counting the fields it computes."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, 0

    def compute_distance(self, v: int) -> np.ndarray:
        self.calls += 1
        return self.inner.compute_distance(v)


def test_cache_reuses_fields_and_stays_bounded():
    mesh = icosphere(3)
    plain = GeodesicSolver(mesh)
    cached = GeodesicSolver(mesh, cache_bytes=10 * 8 * mesh.n_vertices)  # 10 fields
    counter = cached._solver = CountingSolver(cached._solver)
    src = np.arange(8)
    np.testing.assert_array_equal(cached.distances_from(src), plain.distances_from(src))
    assert counter.calls == 8
    cached.distances_from(src)
    assert counter.calls == 8  # all from the cache
    # b has fewer unique vertices, but a's are all cached: a is the cheaper source side.
    a = np.repeat(src, 2)
    b = np.array([20, 21] * 8)
    np.testing.assert_array_equal(cached.pairwise(a, b), plain.distances_from(src)[a, b])
    assert counter.calls == 8
    cached.distances_from(np.arange(100, 120))
    assert counter.calls == 28 and len(cached._cache) == 10
    assert cached.caching and not plain.caching


def test_forced_source_side(unit_sphere):
    mesh, solver = unit_sphere
    a = np.array([0, 1, 2, 3])
    b = np.array([9, 9, 9, 9])
    auto = solver.pairwise(a, b)  # one field, from b
    np.testing.assert_array_equal(solver.pairwise(a, b, sources="b"), auto)
    from_a = solver.pairwise(a, b, sources="a")
    np.testing.assert_allclose(from_a, solver.distances_from(a)[np.arange(4), b])
    np.testing.assert_allclose(from_a, auto, rtol=0.05, atol=0.02)
    with pytest.raises(ValueError, match="sources must be 'auto', 'a' or 'b'"):
        solver.pairwise(a, b, sources="target")


def test_validation(unit_sphere):
    mesh, solver = unit_sphere
    with pytest.raises(MapError, match=r"sphere: sources: values out of range \[0, 2561\]"):
        solver.distances_from(np.array([0, mesh.n_vertices]))
    with pytest.raises(MapError, match="sphere: sources: expected integer indices"):
        solver.distances_from(np.array([0.5]))
    with pytest.raises(MapError, match="sphere: sources: expected a 1-D index array"):
        solver.distances_from(np.zeros((2, 2), dtype=int))
    with pytest.raises(ValueError, match="differ in length"):
        solver.pairwise(np.array([0, 1]), np.array([0]))
    with pytest.raises(MapError, match="b_ids: values out of range"):
        solver.pairwise(np.array([0]), np.array([-1]))
    assert solver.distances_from(np.array([], dtype=int)).shape == (0, mesh.n_vertices)
    assert "sphere" in repr(solver)


def test_exact_pairwise_matches_great_circles_better_than_heat(unit_sphere):
    mesh, solver = unit_sphere
    rng = np.random.default_rng(0)
    a, b = rng.integers(0, mesh.n_vertices, 40), rng.integers(0, mesh.n_vertices, 40)
    b[0] = a[0]  # a zero-length pair
    truth = great_circle(mesh, a, b)[np.arange(40), np.arange(40)]
    exact = solver.exact_pairwise(a, b)
    assert exact[0] == 0.0
    far = truth > 0.3
    # Chords of a polyhedral sphere inscribed in the unit sphere: slightly shorter, < 1%.
    rel = np.abs(exact[far] - truth[far]) / truth[far]
    assert rel.max() < 0.01
    heat = solver.pairwise(a, b)
    assert rel.mean() < (np.abs(heat[far] - truth[far]) / truth[far]).mean()
