"""Automatic maps on a mirror-symmetric collection: hypotheses, the network's choice and the
ground-truth-free quality signal, all checked against the exact truth and its mirror."""

from __future__ import annotations

import numpy as np
import pytest

from czo.datasets.symmetric import make_symmetric_collection
from czo.evaluation.quality import map_quality, network_map_quality, quality_probe
from czo.geometry.mesh import Mesh
from czo.geometry.shape import prepare_shapes
from czo.initial_maps.consensus import choose_hypotheses
from czo.initial_maps.features import shape_features
from czo.initial_maps.hypotheses import automatic_network
from czo.maps.result import InputMaps
from czo.maps.topology import complete_graph

N_SHAPES = 6


@pytest.fixture(scope="module")
def coll():
    return make_symmetric_collection(N_SHAPES, 1500, seed=0)


@pytest.fixture(scope="module")
def shapes(coll):
    return prepare_shapes(coll.meshes, 60, n_samples=300, cache=False)


@pytest.fixture(scope="module")
def probes(coll, shapes):
    return [quality_probe(m, s.basis) for m, s in zip(coll.meshes, shapes, strict=True)]


def error(coll, i: int, j: int, p2p: np.ndarray, mirrored: bool = False) -> float:
    """Mean Euclidean distance on ``S_j`` to the true (or the mirrored) images."""
    x = coll.meshes[j].vertices
    return float(
        np.linalg.norm(x[p2p] - x[coll.ground_truth(i, j, mirrored=mirrored)], axis=1).mean()
    )


def test_mirror_map_is_plausible_but_far_and_reversed(coll, probes):
    # The mirror map is the ambiguity this collection is made of: intrinsically as good as
    # the truth (same descriptors), far from it, and orientation-reversing.
    true, mirror = coll.ground_truth(0, 1), coll.ground_truth(0, 1, mirrored=True)
    assert error(coll, 0, 1, mirror) > 0.15
    rev_true, disc_true, dist_true = map_quality(probes[0], probes[1], true)
    rev_mirror, disc_mirror, dist_mirror = map_quality(probes[0], probes[1], mirror)
    assert rev_true < 0.1 and rev_mirror > 0.85
    assert disc_mirror < 1.5 * disc_true
    assert dist_mirror < 1.2 * dist_true  # the mirror is an isometry


def test_network_choice_recovers_unflipped_maps(coll):
    # Two hypotheses per edge, the true map and its mirror, in random order; on a third of the
    # edges the edge's own cost prefers the mirror.  Cycles through the other edges must
    # overrule every one of them.
    rng = np.random.default_rng(3)
    edges = complete_graph(N_SHAPES)
    cands, costs, truth = {}, {}, {}
    misled = set(rng.choice(len(edges), len(edges) // 3, replace=False).tolist())
    for t, (i, j) in enumerate(edges):
        pair = [coll.ground_truth(i, j), coll.ground_truth(i, j, mirrored=True)]
        order = rng.permutation(2)
        cands[(i, j)] = [pair[o] for o in order]
        truth[(i, j)] = int(np.flatnonzero(order == 0)[0])
        own = np.where(order == 0, 0.10, 0.05) if t in misled else np.where(order == 0, 0.02, 0.3)
        costs[(i, j)] = own
    samples = [np.arange(0, m.n_vertices, 10) for m in coll.meshes]
    vertices = [m.vertices for m in coll.meshes]
    alone = choose_hypotheses(cands, costs, vertices, samples, weight=0.0)
    assert sum(alone[e] != truth[e] for e in edges) == len(misled)
    chosen = choose_hypotheses(cands, costs, vertices, samples)
    assert chosen == truth


def _inward(mesh: Mesh) -> Mesh:
    return Mesh(mesh.vertices, mesh.faces[:, ::-1].copy(), name=mesh.name, scale=mesh.scale)


def test_automatic_maps_are_unflipped(coll, shapes):
    # One mesh wound inward (a common export bug): without outward_sign its orientation
    # operators flip and every map from and to it comes out mirrored.
    meshes = list(coll.meshes)
    meshes[2] = _inward(meshes[2])
    bases = [s.basis for s in shapes]
    feats = [shape_features(m, b, k=30) for m, b in zip(meshes, bases, strict=True)]
    edges = complete_graph(N_SHAPES)
    auto = automatic_network(meshes, feats, bases, edges)
    assert sorted(auto.maps) == edges
    errors = np.array([error(coll, i, j, auto.maps[(i, j)]) for i, j in edges])
    mirrored = np.array([error(coll, i, j, auto.maps[(i, j)], mirrored=True) for i, j in edges])
    # None is mirrored: every map is far from the mirror and much closer to the truth.  One
    # pair (0, 4) is hard for both hypotheses (0.09, half its mirror distance).
    assert mirrored.min() > 0.15
    assert (errors < 0.6 * mirrored).all()
    assert errors.mean() < 0.03 and (errors < 0.05).sum() >= len(edges) - 2
    assert sum(auto.chosen_counts().values()) == len(edges)


def _maps(coll, maps: dict) -> InputMaps:
    return InputMaps(
        names=[m.name for m in coll.meshes],
        maps=maps,
        n_vertices=tuple(m.n_vertices for m in coll.meshes),
    )


def test_quality_flags_swapped_edge_and_mirrored_shape(coll, shapes):
    edges = complete_graph(N_SHAPES)
    bases = [s.basis for s in shapes]
    swapped = (1, 4)

    maps = _maps(coll, {e: coll.ground_truth(*e, mirrored=e == swapped) for e in edges})
    report = network_map_quality(coll.meshes, bases, edges, maps)
    flagged = [tuple(e) for e in report.edges[report.flagged].tolist()]
    assert flagged == [swapped]
    assert report.score[edges.index(swapped)] > 0.1
    assert not report.shape_flagged.any()
    # Every map from and to shape 3 mirrored: perfectly consistent (mirror o mirror = id
    # around every cycle), and wrong.  The shape is flagged, nothing else.
    maps = _maps(coll, {e: coll.ground_truth(*e, mirrored=3 in e) for e in edges})
    mirrored = network_map_quality(coll.meshes, bases, edges, maps)
    touching = np.array([3 in e for e in edges])
    np.testing.assert_array_equal(mirrored.flagged, touching)
    np.testing.assert_array_equal(np.flatnonzero(mirrored.shape_flagged), [3])
