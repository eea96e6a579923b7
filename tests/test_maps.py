import numpy as np
import pytest

from czo.errors import MapError
from czo.geometry.mesh import Mesh
from czo.geometry.spectral import compute_basis
from czo.maps.convert import (
    check_p2p,
    compose_p2p,
    fmap_from_p2p,
    p2p_from_embeddings,
    p2p_from_fmap,
    pinv_lstsq,
    pinv_mass,
)
from tests.conftest import sphere_mesh


@pytest.fixture(scope="module")
def permuted_pair():
    """A mesh and a vertex-permuted copy: the true map is known exactly."""
    a = sphere_mesh(2000, seed=4)
    perm = np.random.default_rng(0).permutation(a.n_vertices)
    inv = np.argsort(perm)
    # Vertex p of b is vertex perm[p] of a.
    b = Mesh(a.vertices[perm], inv[a.faces], name="b")
    ba, bb = compute_basis(a, 30, cache=False), compute_basis(b, 30, cache=False)
    return a, b, ba, bb, perm


def test_fmap_of_a_permutation_is_orthogonal_and_roundtrips(permuted_pair):
    a, b, ba, bb, perm = permuted_pair
    p2p_ba = perm  # T_ba : S_b -> S_a
    C_ab = fmap_from_p2p(p2p_ba, ba.evecs, pinv_mass(bb.evecs, bb.mass))
    assert C_ab.shape == (30, 30)
    # An isometry gives an orthogonal functional map (block-diagonal on eigenspaces).
    np.testing.assert_allclose(C_ab.T @ C_ab, np.eye(30), atol=1e-6)
    # Eq. (2) recovers T_ba exactly from C_ab.
    np.testing.assert_array_equal(p2p_from_fmap(C_ab, ba.evecs, bb.evecs), p2p_ba)


def test_lstsq_pinv_on_samples_equals_mass_pinv_on_functions_in_the_span(permuted_pair):
    a, _, ba, _, _ = permuted_pair
    samples = np.random.default_rng(1).choice(a.n_vertices, 400, replace=False)
    coef = np.random.default_rng(2).standard_normal(30)
    f = ba.evecs @ coef
    np.testing.assert_allclose(pinv_lstsq(ba.evecs[samples]) @ f[samples], coef, atol=1e-9)
    np.testing.assert_allclose(pinv_mass(ba.evecs, ba.mass) @ f, coef, atol=1e-9)


def test_embedding_map_and_composition(permuted_pair):
    _, _, ba, bb, perm = permuted_pair
    # Psi_b = Phi_b and Psi_a = Phi_a C^T align exactly for the true map.
    p2p_ba = p2p_from_embeddings(bb.evecs[:, :3], ba.evecs[:, :3][:, :3])
    assert (p2p_ba == perm).mean() > 0.99
    inv = np.argsort(perm)
    np.testing.assert_array_equal(compose_p2p(perm, inv), np.arange(len(perm)))


def test_check_p2p_errors():
    with pytest.raises(
        MapError, match=r"edge a -> b: has 3 entries, expected 4 \(one per source vertex\)"
    ):
        check_p2p(np.zeros(3, dtype=int), 4, 5, "edge a -> b")
    with pytest.raises(MapError, match="out of range"):
        check_p2p(np.array([0, 1, 5]), 3, 5, "edge a -> b")
    with pytest.raises(MapError, match="expected integer indices"):
        check_p2p(np.array([0.0, 1.0]), 2, 5)
    with pytest.raises(MapError, match="edge a -> b"):
        check_p2p(np.array([-1, 0]), 2, 5, "edge a -> b")
