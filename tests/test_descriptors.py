"""Spectral descriptors and orientation operators against identities that hold exactly."""

from __future__ import annotations

import numpy as np
import pytest

from czo.datasets.synthetic import make_collection
from czo.geometry.descriptors import (
    face_normals,
    gradient_operator,
    hks,
    landmark_descriptors,
    multiplication_operators,
    orientation_operator,
    orientation_operators,
    wks,
)
from czo.geometry.mesh import Mesh, face_areas, vertex_areas
from czo.geometry.spectral import Basis, compute_basis


@pytest.fixture(scope="module")
def shape() -> tuple[Mesh, Basis]:
    mesh = make_collection(1, 600, seed=3).meshes[0]
    return mesh, compute_basis(mesh, 40, cache=False)


@pytest.fixture(scope="module")
def permuted(shape) -> tuple[Mesh, Basis, np.ndarray]:
    """A copy whose vertex ``p`` is vertex ``perm[p]`` of the original."""
    mesh, _ = shape
    perm = np.random.default_rng(0).permutation(mesh.n_vertices)
    inv = np.argsort(perm)
    copy = Mesh(mesh.vertices[perm], inv[mesh.faces], name="permuted")
    return copy, compute_basis(copy, 40, cache=False), perm


def test_wks_integrates_to_one_per_band(shape):
    # Each band is a convex combination of the M-normalised phi_k^2.
    mesh, basis = shape
    desc = wks(basis, 30)
    assert desc.shape == (mesh.n_vertices, 30)
    assert np.all(desc >= 0)
    np.testing.assert_allclose(basis.mass @ desc, 1.0, rtol=1e-9)
    np.testing.assert_allclose(basis.mass @ hks(basis, 12), 1.0, rtol=1e-9)


def test_descriptors_invariant_to_vertex_order(shape, permuted):
    mesh, basis = shape
    _, basis_p, perm = permuted
    np.testing.assert_allclose(wks(basis_p, 50), wks(basis, 50)[perm], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(hks(basis_p, 20), hks(basis, 20)[perm], rtol=1e-6, atol=1e-9)
    lm = np.array([5, 100, 321])
    inv = np.argsort(perm)
    np.testing.assert_allclose(
        landmark_descriptors(basis_p, inv[lm], n_scales=6),
        landmark_descriptors(basis, lm, n_scales=6)[perm],
        rtol=1e-6,
        atol=1e-9,
    )


@pytest.mark.parametrize("kind", ["wks", "hks"])
def test_landmark_kernels_are_symmetric_and_landmark_major(shape, kind):
    _, basis = shape
    a, b = 17, 400
    ka = landmark_descriptors(basis, np.array([a, b]), kind, n_scales=5)
    assert ka.shape == (basis.n_vertices, 10)
    kb = landmark_descriptors(basis, np.array([b]), kind, n_scales=5)
    # k_s(x, a) = k_s(a, x); columns 5..9 belong to landmark b.
    np.testing.assert_allclose(ka[b, :5], kb[a], rtol=1e-10)
    np.testing.assert_allclose(ka[:, 5:], kb, rtol=1e-12)
    # Each bump peaks at (or next to) its landmark at the finest scale.
    assert np.argmax(ka[:, 4]) == a or ka[a, 4] > 0.9 * ka[:, 4].max()


def test_landmark_descriptors_reject_bad_ids(shape):
    _, basis = shape
    with pytest.raises(ValueError, match="out of range"):
        landmark_descriptors(basis, np.array([0, basis.n_vertices]))
    with pytest.raises(ValueError, match="kind"):
        landmark_descriptors(basis, np.array([0]), kind="sihks")


def test_gradient_is_exact_on_linear_functions(shape):
    mesh, _ = shape
    a = np.array([0.3, -1.2, 0.7])
    grad = (gradient_operator(mesh) @ (mesh.vertices @ a)).reshape(-1, 3)
    n = face_normals(mesh)
    tangential = a[None, :] - (n @ a)[:, None] * n
    np.testing.assert_allclose(grad, tangential, atol=1e-9)


def _flat_square(n: int = 8) -> Mesh:
    """Unit square in the xy-plane, faces counter-clockwise seen from +z."""
    x, y = np.meshgrid(np.linspace(0, 1, n), np.linspace(0, 1, n))
    v = np.column_stack([x.ravel(), y.ravel(), np.zeros(n * n)])
    idx = np.arange(n * n).reshape(n, n)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1]
    faces = np.vstack([np.column_stack([a, b, c]), np.column_stack([a, c, d.ravel()])])
    return Mesh(v, faces)


def test_orientation_operator_sign_on_a_plane():
    # n . (grad x  x  grad y) = +1 on the plane with normal +z: O_x maps y to 1, so the
    # coefficient of y on the constant function is the integral of 1, the area.
    mesh = _flat_square()
    assert np.all(face_normals(mesh)[:, 2] > 0.99)
    mass = vertex_areas(mesh.vertices, mesh.faces)
    fake = Basis(
        np.zeros(2), np.column_stack([np.ones(mesh.n_vertices), mesh.vertices[:, 1]]), mass
    )
    op = orientation_operator(mesh, fake, mesh.vertices[:, 0])
    np.testing.assert_allclose(
        op[0], [0.0, face_areas(mesh.vertices, mesh.faces).sum()], atol=1e-12
    )
    flipped = Mesh(mesh.vertices, mesh.faces[:, ::-1].copy())
    np.testing.assert_allclose(orientation_operator(flipped, fake, mesh.vertices[:, 0]), -op)


def test_orientation_operator_flips_under_mirroring(shape):
    mesh, basis = shape
    desc = wks(basis, 20)[:, ::5]
    ops = orientation_operators(mesh, basis, desc, k=30)
    assert ops.shape == (4, 30, 30)
    # Antisymmetric (discrete integration by parts is exact for this discretisation).
    np.testing.assert_allclose(ops, -ops.transpose(0, 2, 1), atol=1e-10 * np.abs(ops).max())
    # A mirror image with outward normals (faces reversed) has the same Laplacian and
    # opposite orientation; mirroring the coordinates alone turns the normals inward.
    reflect = np.array([-1.0, 1.0, 1.0])
    mirror = Mesh(mesh.vertices * reflect, mesh.faces[:, ::-1].copy())
    np.testing.assert_allclose(orientation_operators(mirror, basis, desc, k=30), -ops, atol=1e-12)
    inward = Mesh(mesh.vertices * reflect, mesh.faces)
    np.testing.assert_allclose(orientation_operators(inward, basis, desc, k=30), ops, atol=1e-12)


def test_orientation_operators_commute_with_vertex_order(shape, permuted):
    mesh, basis = shape
    copy, basis_p, perm = permuted
    ops = orientation_operators(mesh, basis, wks(basis, 10)[:, [2, 7]], k=20)
    ops_p = orientation_operators(copy, basis_p, wks(basis_p, 10)[:, [2, 7]], k=20)
    # The permuted basis equals the original up to eigenvector signs s: O_p = S O S.
    signs = np.sign(
        np.sum(basis_p.evecs[:, :20] * basis.evecs[perm, :20] * basis.mass[perm, None], 0)
    )
    np.testing.assert_allclose(ops_p, signs[:, None] * ops * signs[None, :], atol=1e-8)


def test_multiplication_operators(shape):
    mesh, basis = shape
    f = wks(basis, 8)[:, [1, 6]]
    ops = multiplication_operators(basis, np.column_stack([np.ones(mesh.n_vertices), f]), k=25)
    assert ops.shape == (3, 25, 25)
    np.testing.assert_allclose(ops[0], np.eye(25), atol=1e-10)  # M-orthonormal basis
    np.testing.assert_allclose(ops, ops.transpose(0, 2, 1), atol=1e-12)
    # D_f applied to coefficients of g gives the projection of f * g.
    g = basis.evecs[:, 3]
    proj = basis.evecs[:, :25].T @ (basis.mass * f[:, 0] * g)
    np.testing.assert_allclose(ops[1][:, 3], proj, atol=1e-12)
