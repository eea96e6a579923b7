import numpy as np
import pytest

from czo.geometry.laplacian import cotangent_laplacian, lumped_mass
from czo.geometry.spectral import compute_basis
from tests.conftest import sphere_mesh


def test_sphere_spectrum_matches_spherical_harmonics(sphere):
    basis = compute_basis(sphere, 26, cache=False)
    # Unit-area sphere: R^2 = 1 / (4 pi), eigenvalues l (l + 1) / R^2 with multiplicity 2l + 1.
    assert basis.evals[0] == pytest.approx(0.0, abs=1e-8)
    start = 1
    for ell in range(1, 5):
        mult = 2 * ell + 1
        group = basis.evals[start : start + mult]
        expected = 4 * np.pi * ell * (ell + 1)
        np.testing.assert_allclose(group, expected, rtol=0.02)
        # The group is separated from its neighbours: multiplicity exactly 2l + 1.
        assert basis.evals[start + mult] > 1.2 * group.max()
        start += mult


def test_basis_is_mass_orthonormal_and_solves_the_pencil(sphere):
    basis = compute_basis(sphere, 30, cache=False)
    G = basis.evecs.T @ (basis.mass[:, None] * basis.evecs)
    np.testing.assert_allclose(G, np.eye(30), atol=1e-8)
    L = cotangent_laplacian(sphere.vertices, sphere.faces)
    M = lumped_mass(sphere.vertices, sphere.faces)
    resid = L @ basis.evecs - M @ basis.evecs * basis.evals
    assert np.abs(resid).max() < 1e-6 * basis.evals.max()
    assert np.all(np.diff(basis.evals) >= 0)


def test_cotangent_laplacian_kills_constants_and_is_symmetric(sphere):
    L = cotangent_laplacian(sphere.vertices, sphere.faces)
    assert abs(L - L.T).max() < 1e-12
    assert np.abs(L @ np.ones(sphere.n_vertices)).max() < 1e-9


def test_cache_roundtrip_and_reproducibility(tmp_path):
    mesh = sphere_mesh(800, seed=1)
    a = compute_basis(mesh, 12, cache=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 1
    b = compute_basis(mesh, 12, cache=tmp_path)  # from disk
    c = compute_basis(mesh, 12, cache=False)  # recomputed: same signs, same values
    np.testing.assert_array_equal(a.evecs, b.evecs)
    np.testing.assert_allclose(a.evecs, c.evecs, atol=1e-8)
    compute_basis(mesh, 14, cache=tmp_path)
    assert len(list(tmp_path.glob("*.npz"))) == 2  # keyed by k


def test_robust_laplacian_agrees_on_a_good_mesh(sphere):
    a = compute_basis(sphere, 10, cache=False)
    b = compute_basis(sphere, 10, laplacian="robust", cache=False)
    np.testing.assert_allclose(a.evals[1:], b.evals[1:], rtol=0.02)
    with pytest.raises(ValueError, match="unknown Laplacian"):
        compute_basis(sphere, 10, laplacian="fem", cache=False)


def test_real_mesh_basis(data_dir):
    from czo.io.meshes import load_mesh

    mesh = load_mesh(data_dir / "tosca_r" / "meshes" / "cat0.off", normalize=True)
    basis = compute_basis(mesh, 100, cache=False)
    G = basis.evecs.T @ (basis.mass[:, None] * basis.evecs)
    np.testing.assert_allclose(G, np.eye(100), atol=1e-8)
    # Weyl's law: lambda_k ~ 4 pi k / area for a unit-area surface.
    assert 0.5 < basis.evals[99] / (4 * np.pi * 99) < 2.0


def test_eigensolver_failure_names_the_mesh(monkeypatch):
    import dataclasses

    import scipy.sparse.linalg as sla

    def stalled(*args, **kwargs):
        raise sla.ArpackNoConvergence("ARPACK error -1: No convergence", np.zeros(0), None)

    monkeypatch.setattr("czo.geometry.spectral.sla.eigsh", stalled)
    mesh = dataclasses.replace(sphere_mesh(500), name="stalled_sphere")
    with pytest.raises(ValueError, match="stalled_sphere: the eigensolver failed.*robust"):
        compute_basis(mesh, 10, cache=False)
