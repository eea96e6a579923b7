"""Tests of the synthetic collection against independently computed geometry."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from czo.datasets.surface import rest_surface
from czo.datasets.synthetic import (
    SyntheticCollection,
    make_collection,
    make_pair,
    write_collection,
)
from czo.geometry.spectral import compute_basis
from czo.io.meshes import load_mesh

N_VERTICES = 3000


@pytest.fixture(scope="module")
def coll() -> SyntheticCollection:
    return make_collection(4, N_VERTICES, seed=0)


def _edges(faces: np.ndarray) -> np.ndarray:
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0)


def _edge_lengths(vertices: np.ndarray, edges: np.ndarray) -> np.ndarray:
    return np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=1)


def _mean_edge(mesh) -> float:
    return float(_edge_lengths(mesh.vertices, _edges(mesh.faces)).mean())


def _angles_deg(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    out = []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        u = vertices[faces[:, b]] - vertices[faces[:, a]]
        v = vertices[faces[:, c]] - vertices[faces[:, a]]
        cos = (u * v).sum(1) / (np.linalg.norm(u, axis=1) * np.linalg.norm(v, axis=1))
        out.append(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))
    return np.concatenate(out)


def _area_normalised(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    v0, v1, v2 = (vertices[faces[:, k]] for k in range(3))
    area = 0.5 * np.linalg.norm(np.cross(v1 - v0, v2 - v0), axis=1).sum()
    return vertices / np.sqrt(area)


def test_deterministic_by_seed():
    a = make_collection(2, 500, seed=3)
    b = make_collection(2, 500, seed=3)
    c = make_collection(2, 500, seed=4)
    for ma, mb, ua, ub in zip(a.meshes, b.meshes, a.params, b.params, strict=True):
        np.testing.assert_array_equal(ma.vertices, mb.vertices)
        np.testing.assert_array_equal(ma.faces, mb.faces)
        np.testing.assert_array_equal(ua, ub)
    assert not np.array_equal(a.meshes[0].vertices, c.meshes[0].vertices)
    # Shape i depends only on (seed, i), not on the collection size.
    first = make_collection(1, 500, seed=3)
    np.testing.assert_array_equal(first.meshes[0].vertices, a.meshes[0].vertices)


def test_names_and_counts(coll):
    assert coll.names == ["shape_00", "shape_01", "shape_02", "shape_03"]
    counts = [m.n_vertices for m in coll.meshes]
    assert len(set(counts)) == len(counts)
    assert all(0.9 * N_VERTICES - 1 <= n <= 1.1 * N_VERTICES + 1 for n in counts)
    for m, u in zip(coll.meshes, coll.params, strict=True):
        assert u.shape == (m.n_vertices, 3)
        np.testing.assert_allclose(np.linalg.norm(u, axis=1), 1.0, atol=1e-12)
        assert m.area == pytest.approx(1.0, rel=1e-12)


def test_meshes_are_closed_oriented_genus0(coll):
    for m in coll.meshes:
        f = m.faces
        directed = np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        # Consistent orientation and watertightness: every directed edge occurs once and its
        # reverse occurs too, so each undirected edge has exactly two faces.
        key = directed[:, 0] * m.n_vertices + directed[:, 1]
        rev = directed[:, 1] * m.n_vertices + directed[:, 0]
        assert np.unique(key).size == key.size
        assert np.isin(rev, key).all()
        n_edges = key.size // 2
        assert m.n_vertices - n_edges + m.n_faces == 2  # Euler characteristic of a sphere
        v0, v1, v2 = (m.vertices[f[:, k]] for k in range(3))
        volume = np.einsum("ij,ij->i", v0, np.cross(v1, v2)).sum() / 6.0
        assert volume > 0


def test_triangle_quality(coll):
    for m in coll.meshes:
        angles = _angles_deg(m.vertices, m.faces)
        assert np.mean(angles < 10.0) < 0.001
        assert np.mean(angles < 20.0) < 0.01
        assert angles.max() < 150.0
        lengths = _edge_lengths(m.vertices, _edges(m.faces))
        assert lengths.std() / lengths.mean() < 0.3  # evenly spaced vertices


def test_poses_are_near_isometric_but_not_rigid(coll):
    for m, u in zip(coll.meshes, coll.params, strict=True):
        edges = _edges(m.faces)
        rest = _area_normalised(rest_surface(u), m.faces)
        posed = _edge_lengths(m.vertices, edges)
        original = _edge_lengths(rest, edges)
        assert np.mean(np.abs(posed - original) / original) < 0.04
        # Yet points move far (several edge lengths): the pose is a genuine deformation.
        assert np.linalg.norm(m.vertices - rest, axis=1).max() > 0.02
    rest_coll = make_collection(1, 500, seed=0, bend=0.0)
    m, u = rest_coll.meshes[0], rest_coll.params[0]
    np.testing.assert_allclose(m.vertices, _area_normalised(rest_surface(u), m.faces))


def test_ground_truth_identity_and_dtype(coll):
    for i, m in enumerate(coll.meshes):
        gt = coll.ground_truth(i, i)
        assert gt.dtype == np.int64 and gt.shape == (m.n_vertices,)
        np.testing.assert_array_equal(gt, np.arange(m.n_vertices))


def test_ground_truth_nearly_bijective_and_cycle_consistent(coll):
    for i, j, k in ((0, 1, 2), (3, 2, 0)):
        gt_ij, gt_ji = coll.ground_truth(i, j), coll.ground_truth(j, i)
        gt_jk, gt_ik = coll.ground_truth(j, k), coll.ground_truth(i, k)
        vi, vk = coll.meshes[i].vertices, coll.meshes[k].vertices
        back = np.linalg.norm(vi[gt_ji[gt_ij]] - vi, axis=1)
        assert back.max() < 2.5 * _mean_edge(coll.meshes[i])
        cycle = np.linalg.norm(vk[gt_jk[gt_ij]] - vk[gt_ik], axis=1)
        assert cycle.max() < 3.0 * _mean_edge(coll.meshes[k])
        # Nearly onto: a nearest-vertex map of similar densities hits most vertices.
        assert np.unique(gt_ij).size > 0.6 * coll.meshes[j].n_vertices


def test_ground_truth_is_continuous(coll):
    edges = _edges(coll.meshes[0].faces)
    vi, vj = coll.meshes[0].vertices, coll.meshes[1].vertices
    gt = coll.ground_truth(0, 1)
    # Each image is within `snap` of the exact image point, and the exact images of an edge's
    # ends are at most its length times the largest local stretch (< 50 %) apart.
    snap = cKDTree(vj).query(coll.embed(1, coll.params[0]))[0].max()
    image_lengths = np.linalg.norm(vj[gt[edges[:, 0]]] - vj[gt[edges[:, 1]]], axis=1)
    assert np.all(image_lengths <= 1.5 * _edge_lengths(vi, edges) + 2.0 * snap)
    assert snap < 1.5 * _mean_edge(coll.meshes[1])


def test_pair_ground_truth_matches_raw_geometry():
    pair = make_pair(2000, seed=5)
    m0, m1 = pair.meshes
    assert m0.n_vertices != m1.n_vertices
    # Same surface: undo the per-mesh area normalisation and match vertices directly in 3-D.
    raw0, raw1 = m0.vertices / m0.scale, m1.vertices / m1.scale
    expected = cKDTree(raw1).query(raw0)[1]
    np.testing.assert_array_equal(pair.ground_truth(0, 1), expected)
    assert np.mean(cKDTree(raw1).query(raw0)[0]) < 0.5 * _mean_edge(m1) / m1.scale


@pytest.fixture(scope="module")
def bases(coll):
    return [compute_basis(m, 30, cache=False) for m in coll.meshes[:2]]


def _hks(basis, times: np.ndarray) -> np.ndarray:
    """Heat kernel signature ``(n_vertices, n_times)``, each column of unit integral."""
    h = (basis.evecs[:, None, :] ** 2 * np.exp(-np.outer(times, basis.evals))).sum(axis=2)
    return h / (basis.mass @ h)


def _mirrored_map(coll, i, j, diag) -> np.ndarray:
    points = coll.embed(j, coll.params[i] * np.asarray(diag, dtype=float))
    return cKDTree(coll.meshes[j].vertices).query(points)[1]


def _hks_mismatch(basis_0, basis_1, p2p_01: np.ndarray) -> float:
    times = np.array([0.1, 0.2, 0.5, 1.0]) / basis_0.evals[1]
    h0, h1 = _hks(basis_0, times), _hks(basis_1, times)
    return float(np.mean(np.abs(h1[p2p_01] - h0) / h0))


def _capsule_symmetries(coll) -> list[np.ndarray]:
    """Maps ``S_0 -> S_1`` composed with each symmetry of the bare capsule."""
    return [
        _mirrored_map(coll, 0, 1, (1, -1, 1)),
        _mirrored_map(coll, 0, 1, (1, 1, -1)),
        _mirrored_map(coll, 0, 1, (-1, 1, 1)),
        coll.rotated_map(0, 1, np.pi / 2),
        coll.rotated_map(0, 1, np.pi),
        coll.rotated_map(0, 1, np.pi, axis=(0.0, 0.0, 1.0)),
    ]


def test_no_symmetry_of_the_capsule_survives(coll, bases):
    # The symmetries of the bare capsule (mirrors, end-to-end flip, rotation about its axis)
    # must all be far from isometries of the bumpy surface: an intrinsic descriptor (the heat
    # kernel signature) matches well under the ground truth and badly under each of them.
    rest = make_collection(2, 2000, seed=0, bend=0.0)
    rest_bases = [compute_basis(m, 30, cache=False) for m in rest.meshes]
    truth = _hks_mismatch(*rest_bases, rest.ground_truth(0, 1))
    assert truth < 0.01
    for p2p in _capsule_symmetries(rest):
        assert _hks_mismatch(*rest_bases, p2p) > 5.0 * truth
    # Across two different poses the ground truth still beats every symmetric candidate.
    truth = _hks_mismatch(*bases, coll.ground_truth(0, 1))
    assert truth < 0.03
    for p2p in _capsule_symmetries(coll):
        assert _hks_mismatch(*bases, p2p) > 1.5 * truth


def test_spectrum_is_simple_and_pose_invariant(coll, bases):
    # A rest-pose shape with its own triangulation, so discretisation differences count too.
    rest = make_collection(1, N_VERTICES, seed=1, bend=0.0).meshes[0]
    ref = compute_basis(rest, 20, cache=False).evals[1:]
    for basis in bases:
        evals = basis.truncate(20).evals
        assert evals[0] == pytest.approx(0.0, abs=1e-6)
        assert np.all(np.diff(evals[1:]) / evals[2:] > 0.005)
        np.testing.assert_allclose(evals[1:], ref, rtol=0.05)


def test_rotated_map(coll):
    np.testing.assert_array_equal(coll.rotated_map(0, 1, 0.0), coll.ground_truth(0, 1))
    wrong = coll.rotated_map(0, 1, np.pi / 2, axis=(1.0, 0.0, 0.0))
    vj = coll.meshes[1].vertices
    err = np.linalg.norm(vj[wrong] - vj[coll.ground_truth(0, 1)], axis=1)
    assert err.mean() > 5.0 * _mean_edge(coll.meshes[1])
    with pytest.raises(ValueError, match="axis"):
        coll.rotated_map(0, 1, 1.0, axis=(0.0, 0.0, 0.0))


def test_noisy_map(coll):
    gt = coll.ground_truth(0, 1)
    np.testing.assert_array_equal(coll.noisy_map(0, 1, 0.0, rng=0), gt)
    noisy = coll.noisy_map(0, 1, 0.05, rng=1)
    np.testing.assert_array_equal(noisy, coll.noisy_map(0, 1, 0.05, rng=np.random.default_rng(1)))
    true_points = coll.embed(1, coll.params[0])
    dist = np.linalg.norm(coll.meshes[1].vertices[noisy] - true_points, axis=1)
    assert dist.max() <= 0.05 + 1e-12
    assert np.mean(noisy != gt) > 0.8
    assert dist.mean() > 0.02


def test_template_correspondence(coll):
    template = coll.template_correspondence(300)
    assert len(template) == len(coll.meshes)
    assert all(t.shape == (300,) and t.dtype == np.int64 for t in template)
    gt = coll.ground_truth(0, 2)
    v2 = coll.meshes[2].vertices
    gap = np.linalg.norm(v2[gt[template[0]]] - v2[template[2]], axis=1)
    assert gap.max() < 2.0 * _mean_edge(coll.meshes[2])
    # Evenly spread: the 300 points land on (almost) distinct vertices.
    assert np.unique(template[0]).size >= 298
    # The smallest template allowed works; fewer points are refused with a clear message.
    assert all(t.shape == (10,) for t in coll.template_correspondence(10))
    with pytest.raises(ValueError, match="n_points must be >= 10"):
        coll.template_correspondence(5)


def test_write_collection_round_trip(tmp_path):
    small = make_collection(2, 400, seed=2)
    folder = write_collection(small, tmp_path / "syn", n_template_points=50)
    assert (folder / "dataset.toml").read_text() == (
        'name = "synthetic"\nmeshes = "meshes/*.off"\n'
        '[ground_truth]\nkind = "template"\nfiles = "corres/{name}.vts"\nbase = 1\n'
    )
    template = small.template_correspondence(50)
    for mesh, ids in zip(small.meshes, template, strict=True):
        loaded = load_mesh(folder / "meshes" / f"{mesh.name}.off")
        np.testing.assert_array_equal(loaded.faces, mesh.faces)
        np.testing.assert_allclose(loaded.vertices, mesh.vertices, atol=1e-9)
        vts = np.loadtxt(folder / "corres" / f"{mesh.name}.vts", dtype=np.int64)
        np.testing.assert_array_equal(vts, ids + 1)
    assert not list(folder.rglob("*.tmp"))


def test_bad_arguments(coll):
    with pytest.raises(ValueError, match="n_shapes"):
        make_collection(0)
    with pytest.raises(ValueError, match="bend"):
        make_collection(2, 500, bend=-1.0)
    with pytest.raises(ValueError, match="n_vertices"):
        make_pair(10)
    with pytest.raises(ValueError, match="shape index 7"):
        coll.ground_truth(0, 7)
    with pytest.raises(ValueError, match="n_points"):
        coll.template_correspondence(2)
    with pytest.raises(ValueError, match="noise"):
        coll.noisy_map(0, 1, -0.1, rng=0)
