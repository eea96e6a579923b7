"""Network topology builders."""

from __future__ import annotations

import numpy as np
import pytest

from czo.datasets.synthetic import make_collection
from czo.geometry.spectral import compute_basis
from czo.maps.topology import (
    complete_graph,
    edges_from_list,
    is_connected,
    knn_graph,
    shape_dna,
    symmetrize_edges,
)


def test_complete_graph_counts_and_connectivity():
    edges = complete_graph(5)
    assert len(edges) == 20 and len(set(edges)) == 20
    assert all(i != j for i, j in edges)
    assert complete_graph(5, directed=False) == [(i, j) for i, j in edges if i < j]
    assert is_connected(5, edges)
    assert complete_graph(1) == []
    with pytest.raises(ValueError):
        complete_graph(0)


def test_is_connected():
    assert is_connected(4, [(0, 1), (2, 1), (3, 2)])  # direction is irrelevant
    assert not is_connected(4, [(0, 1), (2, 3)])
    assert not is_connected(3, [])
    assert is_connected(1, [])


def test_knn_graph_is_symmetric_and_repairs_disconnection():
    # Three tight, far-apart clusters: 1-NN links stay inside them, the spanning tree must
    # add exactly the two cheapest links between clusters.
    rng = np.random.default_rng(0)
    centres = np.array([[0.0, 0.0], [10.0, 0.0], [30.0, 0.0]])
    desc = np.repeat(centres, 4, axis=0) + 0.01 * rng.standard_normal((12, 2))
    edges = knn_graph(desc, 1)
    assert is_connected(12, edges)
    assert set(edges) == set(symmetrize_edges(edges))
    cluster = np.repeat(np.arange(3), 4)
    between = {
        tuple(sorted((cluster[i], cluster[j]))) for i, j in edges if cluster[i] != cluster[j]
    }
    assert between == {(0, 1), (1, 2)}
    assert sum(cluster[i] != cluster[j] for i, j in edges) == 4  # two links, both ways
    # Each shape keeps its nearest neighbour.
    d = np.linalg.norm(desc[:, None] - desc[None], axis=2) + np.diag(np.full(12, np.inf))
    assert all((i, int(np.argmin(d[i]))) in edges for i in range(12))


def test_knn_graph_large_k_is_complete():
    desc = np.random.default_rng(1).standard_normal((6, 3))
    assert knn_graph(desc, 10) == complete_graph(6)
    with pytest.raises(ValueError):
        knn_graph(desc, 0)


def test_knn_graph_from_bases_and_shape_dna():
    coll = make_collection(4, 300, seed=5)
    bases = [compute_basis(m, 12, cache=False) for m in coll.meshes]
    dna = shape_dna(bases, 10)
    assert dna.shape == (4, 10)
    assert np.all(np.diff(dna, axis=1) >= -1e-9)  # log of ascending eigenvalues
    # Scale invariance: a basis of the same shape scaled by 2 has evals / 4, mass * 4.
    scaled = type(bases[0])(bases[0].evals / 4, bases[0].evecs / 2, bases[0].mass * 4)
    np.testing.assert_allclose(shape_dna([scaled], 10)[0], dna[0])
    edges = knn_graph(bases, 1, n_eigenvalues=10)
    assert is_connected(4, edges)
    assert edges == knn_graph(dna, 1)


def test_edges_from_list():
    names = ["cat0", "cat1", "dog0"]
    assert edges_from_list([("cat0", "cat1"), ("dog0", "cat0")], names) == [(0, 1), (2, 0)]
    assert edges_from_list([("cat0", "cat1"), ("cat1", "cat0")], names, symmetric=True) == [
        (0, 1),
        (1, 0),
    ]
    with pytest.raises(ValueError, match="'horse0'"):
        edges_from_list([("cat0", "horse0")], names)
    with pytest.raises(ValueError, match="itself"):
        edges_from_list([("cat0", "cat0")], names)
    with pytest.raises(ValueError, match="twice"):
        edges_from_list([], ["a", "a"])
