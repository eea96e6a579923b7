"""Spectral point descriptors and the orientation operators of functional-map pipelines.

* :func:`wks` -- Wave Kernel Signature (Aubry, Schlickewei & Cremers 2011).
* :func:`hks` -- Heat Kernel Signature (Sun, Ovsjanikov & Guibas 2009).
* :func:`landmark_descriptors` -- heat or wave kernel maps ``k(x, l)`` to given landmarks.
* :func:`gradient_operator`, :func:`orientation_operator`, :func:`orientation_operators` --
  the reduced orientation-aware operator of Ren et al. 2018 (BCICP).
* :func:`multiplication_operators` -- reduced pointwise products with descriptors
  (Nogneng & Ovsjanikov 2017), the operators of the descriptor-commutativity term.

All descriptors are computed from a :class:`czo.geometry.spectral.Basis` (``evals (k,)``,
``evecs (n_vertices, k)``) and are therefore invariant to vertex order and rigid motions.

Orientation operator
--------------------
For a function ``f`` on an oriented surface with unit normal ``n``, the operator

    ``O_f(g) = < n x grad f, grad g > = n . (grad f x grad g)``

is the signed area rate of the pair ``(f, g)``: it is antisymmetric in ``(f, g)`` and
commutes with a map ``T`` between surfaces exactly when ``T`` preserves orientation
(``O_{f o T}(g o T) = (O_f g) o T``); an orientation-*reversing* isometry flips its sign.
On a mesh, gradients are constant per face, the value per face is averaged to the vertices
with weights ``area(t) / 3`` (divided by the vertex area), and the operator is reduced to the
basis: ``O_f = Phi^+ W_f Phi``, shape ``(k, k)``, with ``Phi^+ = Phi.T diag(mass)``.

**Sign convention.**  ``n`` is the face normal given by the vertex order of each face
(right-hand rule, ``(v1 - v0) x (v2 - v0)``), so meshes must be consistently oriented (outward
normals, as every loader and generator of this package produces).  A functional map ``C_ij``
(functions ``S_i -> S_j``) of a *direct* (orientation-preserving) map satisfies
``C_ij O_i^f ~ O_j^{f'} C_ij`` for corresponding descriptors ``f, f'``; a *reversing* map
(e.g. a left-right mirror) satisfies it with ``-O_j^{f'}``.  Mirroring a mesh's vertices *and*
reversing its faces' vertex order (so normals stay outward) keeps the Laplacian and flips the
sign of every ``O_f``; mirroring the vertices alone makes the normals point inward and leaves
``O_f`` unchanged.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from czo.geometry.mesh import Mesh, face_areas, vertex_areas
from czo.geometry.spectral import Basis
from czo.validation import check_indices

__all__ = [
    "wks",
    "hks",
    "landmark_descriptors",
    "face_normals",
    "outward_sign",
    "gradient_operator",
    "orientation_operator",
    "orientation_operators",
    "multiplication_operators",
    "wks_energies",
    "hks_times",
]

# Faces per chunk when reducing orientation operators: bounds the (faces, d, k) buffer.
_FACE_CHUNK = 2048


def _positive_spectrum(basis: Basis) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvalues ``> 0`` and their eigenvectors (the constant mode carries no information)."""
    keep = basis.evals > 1e-8 * max(float(basis.evals[-1]), 1e-300)
    if keep.sum() < 2:
        raise ValueError(f"basis has {int(keep.sum())} positive eigenvalues; need at least 2")
    return basis.evals[keep], basis.evecs[:, keep]


def wks_energies(
    evals: np.ndarray, n_energies: int, variance: float = 6.0
) -> tuple[np.ndarray, float]:
    """Log-energy centres ``(n_energies,)`` and band width ``sigma`` of the WKS.

    ``e_min = log lambda_1``, ``e_max = log lambda_max`` over the positive eigenvalues,
    ``sigma = variance * (e_max - e_min) / n_energies``; the centres are spread evenly over
    ``[e_min + 2 sigma, e_max - 2 sigma]`` so that every band is well covered by the spectrum.
    """
    log_ev = np.log(evals[evals > 0])
    e_min, e_max = float(log_ev.min()), float(log_ev.max())
    sigma = variance * (e_max - e_min) / n_energies
    lo, hi = e_min + 2 * sigma, e_max - 2 * sigma
    if hi <= lo:  # very wide bands: fall back to the full range
        lo, hi = e_min, e_max
    return np.linspace(lo, hi, n_energies), sigma


def _wks_filters(evals: np.ndarray, n_energies: int, variance: float) -> np.ndarray:
    """Normalised Gaussian band filters ``(k_pos, n_energies)`` in log-eigenvalue."""
    energies, sigma = wks_energies(evals, n_energies, variance)
    g = np.exp(-((energies[None, :] - np.log(evals)[:, None]) ** 2) / (2 * sigma**2))
    # Aubry's normalisation: each band's weights sum to one, so bands are comparable.
    return g / g.sum(axis=0, keepdims=True)


def wks(basis: Basis, n_descriptors: int = 100, *, variance: float = 6.0) -> np.ndarray:
    """Wave Kernel Signature.

    ``WKS(x, e) = sum_k phi_k(x)^2 g_e(lambda_k) / sum_k g_e(lambda_k)`` with Gaussian bands
    ``g_e(lambda) = exp(-(e - log lambda)^2 / (2 sigma^2))`` on the log-energy scale (see
    :func:`wks_energies`); the zero eigenvalue is skipped.

    Parameters
    ----------
    basis : Laplace--Beltrami basis of the shape (``evals (k,)``, ``evecs (n_vertices, k)``).
    n_descriptors : number of energy bands.
    variance : band width in units of the band spacing (6 in Aubry et al.).

    Returns
    -------
    ndarray, shape (n_vertices, n_descriptors)
        Low energies (coarse, global) first.
    """
    evals, evecs = _positive_spectrum(basis)
    return (evecs**2) @ _wks_filters(evals, n_descriptors, variance)


def hks_times(evals: np.ndarray, n_times: int) -> np.ndarray:
    """Log-spaced diffusion times ``(n_times,)`` from ``4 ln 10 / lambda_max`` to
    ``4 ln 10 / lambda_1`` (Sun et al. 2009)."""
    pos = evals[evals > 0]
    return np.geomspace(4 * np.log(10) / pos.max(), 4 * np.log(10) / pos.min(), n_times)


def hks(basis: Basis, n_descriptors: int = 100, times: np.ndarray | None = None) -> np.ndarray:
    """Scaled Heat Kernel Signature.

    ``HKS(x, t) = sum_k exp(-lambda_k t) phi_k(x)^2 / sum_k exp(-lambda_k t)`` (divided by the
    heat trace so that all times have comparable magnitude).

    Parameters
    ----------
    basis : Laplace--Beltrami basis.
    n_descriptors : number of times when ``times`` is not given (:func:`hks_times`).
    times : ``(n_times,)`` diffusion times, overriding ``n_descriptors``.

    Returns
    -------
    ndarray, shape (n_vertices, n_times)
        Small times (local) first.
    """
    times = hks_times(basis.evals, n_descriptors) if times is None else np.asarray(times, float)
    g = np.exp(-np.outer(basis.evals, times))
    return (basis.evecs**2) @ (g / g.sum(axis=0, keepdims=True))


def landmark_descriptors(
    basis: Basis,
    landmarks: np.ndarray,
    kind: str = "wks",
    *,
    n_scales: int = 20,
    variance: float = 6.0,
    times: np.ndarray | None = None,
) -> np.ndarray:
    """Heat or wave kernel maps to landmarks: ``k_s(x, l) = sum_k g_s(lambda_k) phi_k(x) phi_k(l)``.

    With ``kind="wks"`` the filters ``g_s`` are the normalised WKS bands of :func:`wks`
    (zero eigenvalue skipped); with ``kind="hks"`` they are ``exp(-lambda t)`` divided by the
    heat trace at the times of :func:`hks_times` (or ``times``).  Each column is a smooth bump
    centred at its landmark whose width shrinks with the scale.

    Parameters
    ----------
    basis : Laplace--Beltrami basis of the shape.
    landmarks : ``(L,)`` int vertex ids; the same order on every shape of a collection.
    kind : ``"wks"`` or ``"hks"``.
    n_scales : scales per landmark (``m``).
    variance : WKS band width.
    times : HKS times ``(m,)``, overriding ``n_scales``.

    Returns
    -------
    ndarray, shape (n_vertices, L * m)
        Landmark-major: column ``l * m + s`` is scale ``s`` of landmark ``l``.
    """
    landmarks = check_indices(landmarks, basis.n_vertices, "landmark ids")
    if kind == "wks":
        evals, evecs = _positive_spectrum(basis)
        g = _wks_filters(evals, n_scales, variance)
    elif kind == "hks":
        evals, evecs = basis.evals, basis.evecs
        t = hks_times(evals, n_scales) if times is None else np.asarray(times, float)
        g = np.exp(-np.outer(evals, t))
        g = g / g.sum(axis=0, keepdims=True)
    else:
        raise ValueError(f"unknown landmark descriptor kind {kind!r}; use 'wks' or 'hks'")
    m = g.shape[1]
    # (k, L, m) filtered landmark coefficients, then one product for all columns.
    coef = evecs[landmarks].T[:, :, None] * g[:, None, :]
    return evecs @ coef.reshape(evecs.shape[1], landmarks.size * m)


def face_normals(mesh: Mesh) -> np.ndarray:
    """Unit face normals ``(n_faces, 3)`` by the right-hand rule on each face's vertex order."""
    v = mesh.vertices[mesh.faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    return n / np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)


def outward_sign(mesh: Mesh) -> float:
    """``+1.0`` when the faces' winding makes the normals point outward, ``-1.0`` when inward.

    The sign of the signed volume ``sum_t x_0 . (x_1 x x_2) / 6``; on a consistently wound
    open mesh (a scan with holes) it still tells which side the winding faces.
    """
    v = mesh.vertices[mesh.faces]
    volume = float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum())
    return -1.0 if volume < 0 else 1.0


def gradient_operator(mesh: Mesh) -> sp.csr_matrix:
    """Per-face gradient of piecewise-linear vertex functions.

    ``grad g`` on face ``t = (v0, v1, v2)`` is ``sum_c g(v_c) (n_t x e_c) / (2 area_t)`` where
    ``e_c`` is the edge opposite corner ``c`` in the face's winding order (``e_0 = v2 - v1``,
    ...).

    Returns
    -------
    scipy.sparse.csr_matrix, shape (3 * n_faces, n_vertices)
        Face-major: ``(G @ g).reshape(n_faces, 3)`` is the gradient on each face.
    """
    v, f = mesh.vertices, mesh.faces
    n = face_normals(mesh)
    two_area = 2 * np.maximum(face_areas(v, f), 1e-300)
    m = f.shape[0]
    rows, cols, vals = [], [], []
    for c in range(3):
        e = v[f[:, (c + 2) % 3]] - v[f[:, (c + 1) % 3]]
        w = np.cross(n, e) / two_area[:, None]  # (m, 3)
        for a in range(3):
            rows.append(3 * np.arange(m) + a)
            cols.append(f[:, c])
            vals.append(w[:, a])
    G = sp.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
        shape=(3 * m, v.shape[0]),
    )
    return G.tocsr()


def orientation_operators(
    mesh: Mesh, basis: Basis, descriptors: np.ndarray, *, k: int | None = None
) -> np.ndarray:
    """Reduced orientation operators ``O_f = Phi^+ W_f Phi`` for several functions at once.

    ``(W_f g)(v) = sum_{t ∋ v} (area_t / 3) <n_t x grad_t f, grad_t g> / vertex_area(v)``
    (see the module docstring for the formula and the sign convention).

    Parameters
    ----------
    mesh : the (consistently oriented) mesh of ``basis``.
    basis : its Laplace--Beltrami basis.
    descriptors : ``(n_vertices, d)`` functions ``f`` (or ``(n_vertices,)`` for one).
    k : basis size (default: all of ``basis``).

    Returns
    -------
    ndarray, shape (d, k, k)
        ``O[f]`` maps basis coefficients of ``g`` to those of ``O_f(g)``.  With the lumped
        mass it is exactly antisymmetric on a closed mesh: ``n x grad f`` has continuous
        flux across edges, so the discrete integration by parts has no remainder.
    """
    k = basis.k if k is None else int(k)
    desc = np.asarray(descriptors, dtype=np.float64)
    desc = desc[:, None] if desc.ndim == 1 else desc
    if desc.shape[0] != mesh.n_vertices or basis.n_vertices != mesh.n_vertices:
        raise ValueError(
            f"{mesh.name or 'mesh'}: descriptors {desc.shape} / basis {basis.n_vertices} do not "
            f"match {mesh.n_vertices} vertices"
        )
    phi = basis.evecs[:, :k]
    G = gradient_operator(mesh)
    m = mesh.n_faces
    grad_phi = (G @ phi).reshape(m, 3, k)
    rot = np.cross(face_normals(mesh)[:, :, None], (G @ desc).reshape(m, 3, -1), axis=1)
    # Phi^+ of the vertex average: row t of `weights` is sum_{v in t} (area_t/3) phi(v) m_v/a_v,
    # where m_v / a_v = 1 for the lumped mass of the cotangent basis.
    ratio = basis.mass / vertex_areas(mesh.vertices, mesh.faces)
    weights = (face_areas(mesh.vertices, mesh.faces) / 3)[:, None] * (
        phi[mesh.faces] * ratio[mesh.faces][:, :, None]
    ).sum(axis=1)
    d = desc.shape[1]
    out = np.zeros((k, d * k))
    for s in range(0, m, _FACE_CHUNK):
        sl = slice(s, s + _FACE_CHUNK)
        # Per face t: <n x grad f, grad phi_c> for every (f, c), then one GEMM with the weights.
        vals = np.einsum("taf,tac->tfc", rot[sl], grad_phi[sl]).reshape(-1, d * k)
        out += weights[sl].T @ vals
    return np.ascontiguousarray(out.reshape(k, d, k).transpose(1, 0, 2))


def orientation_operator(
    mesh: Mesh, basis: Basis, f: np.ndarray, *, k: int | None = None
) -> np.ndarray:
    """Reduced orientation operator ``O_f = Phi^+ ((n x grad f) . grad) Phi`` of one function.

    Parameters
    ----------
    mesh, basis : the shape and its basis.
    f : ``(n_vertices,)`` function.
    k : basis size (default all).

    Returns
    -------
    ndarray, shape (k, k)
    """
    return orientation_operators(mesh, basis, np.asarray(f)[:, None], k=k)[0]


def multiplication_operators(
    basis: Basis, descriptors: np.ndarray, *, k: int | None = None
) -> np.ndarray:
    """Reduced multiplication operators ``D_f = Phi^+ diag(f) Phi`` of several functions.

    A map that preserves ``f`` commutes with multiplication by it: ``C_ij D_i^f = D_j^f C_ij``
    (Nogneng & Ovsjanikov 2017).  ``D_f`` is symmetric and does not depend on orientation.

    Parameters
    ----------
    basis : Laplace--Beltrami basis of the shape.
    descriptors : ``(n_vertices, d)`` functions ``f``.
    k : basis size (default all).

    Returns
    -------
    ndarray, shape (d, k, k)
    """
    k = basis.k if k is None else int(k)
    desc = np.asarray(descriptors, dtype=np.float64)
    if desc.ndim != 2 or desc.shape[0] != basis.n_vertices:
        raise ValueError(f"descriptors {desc.shape} do not match {basis.n_vertices} vertices")
    phi = basis.evecs[:, :k]
    weighted = phi * basis.mass[:, None]  # rows of Phi^+ transposed
    # D[f, r, c] = sum_v mass_v phi_r(v) f(v) phi_c(v): one GEMM over (v) for all (f, c).
    prod = (desc[:, :, None] * phi[:, None, :]).reshape(basis.n_vertices, -1)
    return np.ascontiguousarray((weighted.T @ prod).reshape(k, desc.shape[1], k).transpose(1, 0, 2))
