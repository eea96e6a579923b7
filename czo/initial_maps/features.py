"""Per-shape features of the descriptor-based functional map problem, and its defaults.

WKS descriptors (optionally landmark wave kernel maps) projected on the basis, with the
orientation and multiplication operators built from every ``op_step``-th WKS band; each
descriptor scaled to unit ``M``-norm and each operator to unit Frobenius norm, so the
default weights work on any dataset (the objective: :mod:`czo.initial_maps.fmap_solve`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from czo.geometry.descriptors import (
    landmark_descriptors,
    multiplication_operators,
    orientation_operators,
    outward_sign,
    wks,
)
from czo.geometry.mesh import Mesh
from czo.geometry.spectral import Basis
from czo.maps.convert import pinv_mass

# Defaults chosen on FAUST_r and TOSCA_r test pairs (module docstring).
DEFAULT_K = 50


DEFAULT_W_LAP = 1e-1


DEFAULT_W_ORIENT = 1e-1


DEFAULT_N_DESCRIPTORS = 100


DEFAULT_W_COMM = 1e-1


DEFAULT_OP_STEP = 10  # one orientation / multiplication operator per this many WKS bands


DEFAULT_N_LANDMARK_SCALES = 20  # wave kernel maps per landmark


@dataclass(frozen=True, eq=False)
class ShapeFeatures:
    """Per-shape data of the descriptor-based functional map problem.

    Attributes
    ----------
    basis : Basis
        Truncated to ``k`` eigenpairs.
    coefs : ndarray, shape (k, d)
        ``Phi^+`` of the descriptors, each scaled to unit ``M``-norm.
    orient_ops : ndarray, shape (d_o, k, k), or None
        Orientation operators (:func:`czo.geometry.descriptors.orientation_operators`), each scaled
        to unit Frobenius norm.
    mult_ops : ndarray, shape (d_m, k, k), or None
        Multiplication operators (:func:`czo.geometry.descriptors.multiplication_operators`), each
        scaled to unit Frobenius norm.
    """

    basis: Basis
    coefs: np.ndarray
    orient_ops: np.ndarray | None = None
    mult_ops: np.ndarray | None = None

    @property
    def k(self) -> int:
        return self.basis.k


def _unit_mass_norm(desc: np.ndarray, mass: np.ndarray) -> np.ndarray:
    norm = np.sqrt(mass @ desc**2)
    return desc / np.maximum(norm, 1e-300)


def descriptor_coefs(desc: np.ndarray, basis: Basis, small: Basis) -> np.ndarray:
    """``(k, d)`` coefficients ``Phi^+`` on ``small`` (``basis`` truncated to ``k``) of the
    descriptors ``desc`` ``(n_vertices, d)``, each first scaled to unit ``M``-norm: the
    descriptor term of the functional map problem (:mod:`czo.initial_maps.fmap_solve`)."""
    return pinv_mass(small.evecs, small.mass) @ _unit_mass_norm(desc, basis.mass)


def _unit_frobenius(ops: np.ndarray) -> np.ndarray:
    norm = np.linalg.norm(ops.reshape(ops.shape[0], -1), axis=1)
    return ops / np.maximum(norm, 1e-300)[:, None, None]


def shape_features(
    mesh: Mesh,
    basis: Basis,
    *,
    k: int = DEFAULT_K,
    n_descriptors: int = DEFAULT_N_DESCRIPTORS,
    landmarks: np.ndarray | None = None,
    n_landmark_scales: int = DEFAULT_N_LANDMARK_SCALES,
    op_step: int | None = DEFAULT_OP_STEP,
) -> ShapeFeatures:
    """WKS (and optional landmark) descriptors of one shape, projected on its basis.

    Parameters
    ----------
    mesh : consistently wound mesh of ``basis`` (outward or inward normals: the orientation
        operators are taken with outward normals, :func:`czo.geometry.descriptors.outward_sign`).
    basis : Laplace--Beltrami basis with at least ``k`` eigenpairs; the descriptors use all
        of it, the functional map its first ``k``.
    k : functional map size.
    n_descriptors : WKS bands.
    landmarks : ``(L,)`` vertex ids, the same order on every shape; adds
        ``L * n_landmark_scales`` wave kernel maps
        (:func:`czo.geometry.descriptors.landmark_descriptors`).
    n_landmark_scales : scales per landmark.
    op_step : build orientation and multiplication operators from every ``op_step``-th WKS
        band; ``None`` for none.

    Returns
    -------
    ShapeFeatures
    """
    if basis.k < k:
        raise ValueError(f"{mesh.name or 'mesh'}: basis has {basis.k} eigenpairs, k={k} asked")
    desc = wks(basis, n_descriptors)
    orient = mult = None
    if op_step:
        bands = desc[:, ::op_step]
        # Operators of an inward-wound mesh flip sign; outward_sign makes "direct" mean
        # orientation-preserving whichever way each mesh's faces are wound.
        orient = outward_sign(mesh) * _unit_frobenius(
            orientation_operators(mesh, basis, bands, k=k)
        )
        mult = _unit_frobenius(multiplication_operators(basis, bands, k=k))
    if landmarks is not None:
        desc = np.hstack([desc, landmark_descriptors(basis, landmarks, n_scales=n_landmark_scales)])
    small = basis.truncate(k)
    return ShapeFeatures(small, descriptor_coefs(desc, basis, small), orient, mult)
