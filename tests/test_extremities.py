"""Extremities as automatic landmarks: found on any triangulation, matched by their distances,
labelled consistently (not mirrored) over a collection, checked against the exact truth."""

from __future__ import annotations

import numpy as np
import pytest

from czo.datasets.symmetric import make_symmetric_collection
from czo.geometry.mesh import Mesh
from czo.geometry.shape import prepare_shapes
from czo.initial_maps.extremities import (
    Extremities,
    assignments,
    central_shapes,
    common_roles,
    find_extremities,
    near_ties,
)
from czo.initial_maps.features import shape_features
from czo.initial_maps.hypotheses import automatic_network
from czo.maps.topology import complete_graph

N_SHAPES = 6


@pytest.fixture(scope="module")
def coll():
    return make_symmetric_collection(N_SHAPES, 1500, seed=0)


@pytest.fixture(scope="module")
def auto(coll):
    shapes = prepare_shapes(coll.meshes, 60, n_samples=300, cache=False)
    bases = [s.basis for s in shapes]
    feats = [shape_features(m, b, k=30) for m, b in zip(coll.meshes, bases, strict=True)]
    edges = complete_graph(N_SHAPES)
    # The descriptor maps are right on most of these edges, so by default the hypothesis
    # is not built; extremity_gate=0 builds it whatever they look like.
    plain = automatic_network(coll.meshes, feats, bases, edges)
    assert not plain.extremities
    assert all("extremities" not in plain.names[e] for e in edges)
    forced = automatic_network(coll.meshes, feats, bases, edges, extremity_gate=0.0)
    for e in edges:  # the other hypotheses are the same maps
        n = len(plain.candidates[e])
        for got, ref in zip(forced.candidates[e][:n], plain.candidates[e], strict=True):
            np.testing.assert_array_equal(got, ref)
    return forced


def _permuted(mesh: Mesh, seed: int) -> tuple[Mesh, np.ndarray]:
    """A copy with its vertices renumbered: ``copy.vertices[new] = mesh.vertices``."""
    new = np.random.default_rng(seed).permutation(mesh.n_vertices)
    vertices = np.empty_like(mesh.vertices)
    vertices[new] = mesh.vertices
    return Mesh(vertices, new[mesh.faces], name="copy"), new


def test_extremities_of_a_permuted_copy_are_the_same_points(coll):
    mesh = coll.meshes[0]
    ext = find_extremities(mesh)
    copy, new = _permuted(mesh, 1)
    other = find_extremities(copy, seed=0)
    assert ext.count >= 3
    # The farthest-point sources of the AGD depend on the numbering, so a weak tip (a broad
    # bump) may come and go; the others are the same vertices, at the same distances.
    shared, here, there = np.intersect1d(new[ext.vertices], other.vertices, return_indices=True)
    assert shared.size >= 3
    np.testing.assert_allclose(
        other.distances[np.ix_(there, there)], ext.distances[np.ix_(here, here)], rtol=1e-9
    )
    assert np.all(ext.agd > 1.0) and np.all(np.diff(ext.agd) <= 0)
    with pytest.raises(ValueError, match="positive"):
        find_extremities(mesh, radius=0.0)


def test_extremities_are_the_same_body_parts_on_every_pose(coll):
    # Independently triangulated poses: at least three extremities of every shape land, by
    # the exact truth, within 0.05 of one of shape 0 (the poses bend the body, the tips stay).
    ref = find_extremities(coll.meshes[0])
    x0 = coll.meshes[0].vertices
    for s in range(1, N_SHAPES):
        ext = find_extremities(coll.meshes[s])
        images = x0[coll.ground_truth(s, 0)[ext.vertices]]
        near = np.linalg.norm(images[:, None] - x0[ref.vertices][None], axis=2).min(axis=1)
        assert (near < 0.05).sum() >= 3, (s, near)


def _relabelled(ext: Extremities, order: np.ndarray) -> Extremities:
    return Extremities(ext.vertices[order], ext.distances[np.ix_(order, order)], ext.agd[order])


def test_assignments_recover_a_relabelling_and_a_subset():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(6, 3))
    ext = Extremities(
        np.arange(6), np.linalg.norm(pts[:, None] - pts[None], axis=2), rng.uniform(1, 2, 6)
    )
    order = rng.permutation(6)
    cost, a, b = assignments(_relabelled(ext, order), ext)[0]
    assert cost == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_array_equal(order[a], b)  # extremity a[t] of the copy is b[t]
    # Four of the six: each of them finds its own, the others stay unmatched.
    cost, a, b = assignments(_relabelled(ext, order[:4]), ext)[0]
    assert cost == pytest.approx(0.0, abs=1e-12) and a.size == 4
    np.testing.assert_array_equal(order[:4][a], b)
    # And the other way round: six onto four.
    cost, a, b = assignments(ext, _relabelled(ext, order[:4]))[0]
    assert cost == pytest.approx(0.0, abs=1e-12) and b.size == 4
    np.testing.assert_array_equal(a, order[:4][b])
    ranked = assignments(_relabelled(ext, order), ext)
    assert 1 <= len(near_ties(ranked, True)) <= 8
    assert assignments(_relabelled(ext, order[:1]), ext) == []


def test_central_shapes_need_a_common_count_of_at_least_three():
    def ext(p: int, shift: float) -> Extremities:
        pts = np.arange(p, dtype=float)[:, None] * [1.0, 0.3, 0.0] + shift
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2) * (1 + shift)
        return Extremities(np.arange(p), d, np.linspace(2, 1.1, p))

    assert central_shapes({0: ext(2, 0), 1: ext(2, 0.1), 2: ext(2, 0.2)}) == []
    assert central_shapes({0: ext(5, 0), 1: ext(4, 0.1)}) == []  # no count shared
    # Shapes 0, 1, 3 share five; 1 is between the others, so it is the reference.
    order = central_shapes({0: ext(5, 0.0), 1: ext(5, 0.1), 2: ext(3, 0.0), 3: ext(5, 0.2)})
    assert order[0] == 1 and sorted(order) == [0, 1, 3]


def test_common_roles_in_role_order():
    a, b = common_roles(np.array([2, -1, 0, 4]), np.array([0, 1, 2, -1, 3]))
    np.testing.assert_array_equal(a, [2, 0])
    np.testing.assert_array_equal(b, [0, 2])


def test_labels_follow_the_truth_not_the_mirror(coll, auto):
    # The collection is mirror-symmetric: the distances between extremities cannot tell a
    # left tip from a right one; the labels must still name the same tip on every shape.
    labels = auto.extremities
    assert len(labels) >= N_SHAPES - 1
    for s, t in complete_graph(N_SHAPES):
        if s not in labels or t not in labels:
            continue
        (v_s, r_s), (v_t, r_t) = labels[s], labels[t]
        a, b = common_roles(r_s, r_t)
        x = coll.meshes[t].vertices
        true = np.linalg.norm(x[coll.ground_truth(s, t)[v_s[a]]] - x[v_t[b]], axis=1)
        mirror = np.linalg.norm(
            x[coll.ground_truth(s, t, mirrored=True)[v_s[a]]] - x[v_t[b]], axis=1
        )
        # A tip found on one shape only may take a free role; the real tips must agree.
        assert (true < 0.1).sum() >= 3, (s, t, true)
        assert np.median(true) < np.median(mirror)


def test_extremity_hypothesis_is_on_every_labelled_edge_and_unflipped(coll, auto):
    labelled = set(auto.extremities)
    edges = complete_graph(N_SHAPES)
    with_ext = [e for e in edges if "extremities" in auto.names[e]]
    assert len(with_ext) >= len([e for e in edges if set(e) <= labelled]) - 2 > 0
    x = [m.vertices for m in coll.meshes]
    for i, j in with_ext:
        p2p = auto.candidates[(i, j)][auto.names[(i, j)].index("extremities")]
        err = np.linalg.norm(x[j][p2p] - x[j][coll.ground_truth(i, j)], axis=1).mean()
        mir = np.linalg.norm(x[j][p2p] - x[j][coll.ground_truth(i, j, mirrored=True)], axis=1)
        assert err < 0.6 * mir.mean(), (i, j, err, mir.mean())
