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


def test_bases_in_worker_processes_equal_the_threads_and_keep_warnings(monkeypatch, tmp_path):
    import warnings
    from concurrent.futures import ThreadPoolExecutor

    import czo.geometry.shape as shape_module
    from czo.geometry.mesh import Mesh
    from czo.geometry.shape import prepare_shapes
    from czo.parallel import n_cores

    base = sphere_mesh(600, seed=2)
    # A second, disconnected piece: compute_basis warns, and the warning must reach the caller.
    loose = sphere_mesh(60, seed=3)
    two = Mesh(
        np.vstack([base.vertices, 0.05 * loose.vertices + 3.0]),
        np.vstack([base.faces, loose.faces + base.n_vertices]),
        name="two_pieces",
    )
    meshes = [sphere_mesh(500 + 50 * t, seed=t) for t in range(3)] + [two]
    monkeypatch.setattr(shape_module, "PROCESS_MIN_WORK", 10**18)
    with warnings.catch_warnings(record=True) as in_threads:
        warnings.simplefilter("always")
        threads = prepare_shapes(meshes, 12, n_samples=100, cache=tmp_path / "a")
    monkeypatch.setattr(shape_module, "PROCESS_MIN_WORK", 1)
    calls = []
    in_workers = shape_module.iter_in_processes

    def spy(fn, arg_tuples, workers):
        calls.append((len(arg_tuples), workers))
        return in_workers(fn, arg_tuples, workers)

    monkeypatch.setattr(shape_module, "iter_in_processes", spy)
    assert shape_module._process_workers([s.mesh for s in threads], 12, "cotan", False, None)
    with warnings.catch_warnings(record=True) as in_processes:
        warnings.simplefilter("always")
        processes = prepare_shapes(meshes, 12, n_samples=100, cache=tmp_path / "b")
    assert calls == [(4, min(4, n_cores()))]
    for a, b in zip(threads, processes, strict=True):
        assert a.name == b.name
        np.testing.assert_array_equal(a.basis.evecs, b.basis.evecs)
        np.testing.assert_array_equal(a.basis.evals, b.basis.evals)
        np.testing.assert_array_equal(a.samples, b.samples)
    pieces = [str(w.message) for w in in_processes if "connected components" in str(w.message)]
    assert pieces == [
        str(w.message) for w in in_threads if "connected components" in str(w.message)
    ]
    assert len(pieces) == 1 and pieces[0].startswith("two_pieces: 2 connected components")
    # The worker processes wrote the cache; with every basis cached, no processes are started.
    assert len(list((tmp_path / "b").glob("*.npz"))) == 4
    cached = [s.mesh for s in processes]
    assert not shape_module._process_workers(cached, 12, "cotan", tmp_path / "b", None)
    # A thread pool of N (czo sync --jobs N) gets N worker processes; one thread, none.
    calls.clear()
    with ThreadPoolExecutor(2) as pool, pytest.warns(UserWarning, match="two_pieces: 2 conn"):
        pooled = prepare_shapes(meshes, 12, n_samples=100, cache=False, executor=pool)
    assert calls == [(4, 2)]
    np.testing.assert_array_equal(pooled[3].basis.evecs, threads[3].basis.evecs)
    with ThreadPoolExecutor(1) as pool:
        prepare_shapes(meshes[:2], 12, n_samples=100, cache=False, executor=pool)
    assert calls == [(4, 2)]
