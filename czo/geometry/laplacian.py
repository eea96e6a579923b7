"""Discrete Laplace–Beltrami operators: cotangent stiffness and lumped mass matrices.

Convention: the stiffness matrix ``L`` is symmetric positive semi-definite
(``L = D - W`` with cotangent weights ``W``), so the generalized eigenproblem
``L phi = lambda M phi`` has eigenvalues ``0 = lambda_0 <= lambda_1 <= ...``.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from czo.geometry.mesh import vertex_areas

__all__ = ["cotangent_laplacian", "lumped_mass", "robust_laplacian", "laplacian_and_mass"]


def cotangent_laplacian(vertices: np.ndarray, faces: np.ndarray) -> sp.csr_matrix:
    """Cotangent stiffness matrix, shape ``(n_vertices, n_vertices)``, symmetric PSD.

    ``W_ij = (cot alpha_ij + cot beta_ij) / 2`` over the two angles opposite edge ``ij``.
    """
    n = vertices.shape[0]
    rows, cols, vals = [], [], []
    for a, b, c in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        # Angle at corner c is opposite edge (a, b).
        u = vertices[faces[:, a]] - vertices[faces[:, c]]
        v = vertices[faces[:, b]] - vertices[faces[:, c]]
        cross = np.linalg.norm(np.cross(u, v), axis=1)
        cot = np.einsum("ij,ij->i", u, v) / np.maximum(cross, 1e-300)
        rows.append(faces[:, a])
        cols.append(faces[:, b])
        vals.append(0.5 * cot)
    i = np.concatenate(rows)
    j = np.concatenate(cols)
    w = np.concatenate(vals)
    W = sp.coo_matrix((w, (i, j)), shape=(n, n)).tocsr()
    W = W + W.T
    d = np.asarray(W.sum(axis=1)).ravel()
    return (sp.diags(d) - W).tocsr()


def lumped_mass(vertices: np.ndarray, faces: np.ndarray) -> sp.dia_matrix:
    """Diagonal lumped (barycentric) mass matrix, shape ``(n_vertices, n_vertices)``."""
    return sp.diags(vertex_areas(vertices, faces))


def robust_laplacian(
    vertices: np.ndarray, faces: np.ndarray
) -> tuple[sp.csr_matrix, sp.dia_matrix]:
    """Intrinsic-Delaunay ("robust") Laplacian and mass (``robust-laplacian`` package).

    Use it for meshes with obtuse or sliver triangles, where cotangent weights go negative.
    """
    import robust_laplacian as rl

    L, M = rl.mesh_laplacian(np.asarray(vertices, dtype=np.float64), np.asarray(faces))
    return L.tocsr(), sp.diags(M.diagonal())


def laplacian_and_mass(
    vertices: np.ndarray, faces: np.ndarray, kind: str = "cotan"
) -> tuple[sp.csr_matrix, sp.dia_matrix]:
    """``(L, M)`` for ``kind`` in ``{"cotan", "robust"}``."""
    if kind == "cotan":
        return cotangent_laplacian(vertices, faces), lumped_mass(vertices, faces)
    if kind == "robust":
        return robust_laplacian(vertices, faces)
    raise ValueError(f"unknown Laplacian kind {kind!r}; use 'cotan' or 'robust'")
