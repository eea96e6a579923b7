"""Encoding point-wise maps by Eq. (1), per shape and per edge.

The per-shape pseudo-inverses of the sampled bases are computed once per dimension ``k``;
encoding one edge is then one ``(k, n_samples) x (n_samples, k)`` product.  The task
functions take only the data of the shapes they touch (a :class:`SampledBasis` each), so a
cluster receives each shape's data once (:mod:`czo.parallel`, :mod:`czo.cluster`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from czo.geometry.shape import Shape
from czo.maps.convert import fmap_from_p2p, pinv_lstsq, pinv_mass

__all__ = [
    "SampledBasis",
    "sample_pinv",
    "basis_pinv",
    "basis_pinv_mass",
    "encode_edge",
    "embed",
]


@dataclass(frozen=True, eq=False)
class SampledBasis:
    """What the per-edge work needs of one shape.

    Attributes
    ----------
    name : shape name (for messages).
    evecs : ``(n_vertices, K)`` eigenbasis ``Phi`` (its first ``K`` columns).
    mass : ``(n_vertices,)`` lumped mass (``Phi^T diag(mass) Phi = I``).
    samples : ``(n_samples,)`` int64 farthest-point sample vertices.
    """

    name: str
    evecs: np.ndarray
    mass: np.ndarray
    samples: np.ndarray

    def __post_init__(self) -> None:
        # Aligned, so that numpy multiplies with BLAS wherever the data was unpickled.
        object.__setattr__(self, "evecs", np.require(self.evecs, requirements="A"))

    def __reduce__(self) -> tuple:
        return (SampledBasis, (self.name, self.evecs, self.mass, self.samples))

    @classmethod
    def of(cls, shape: Shape, k: int) -> SampledBasis:
        """The first ``k`` basis columns and the samples of ``shape`` (views, no copy)."""
        return cls(shape.name, shape.basis.evecs[:, :k], shape.basis.mass, shape.samples)


def sample_pinv(shape: Shape, k: int) -> np.ndarray:
    """Least-squares pseudo-inverse of ``Phi[samples, :k]``, shape ``(k, n_samples)``.

    Raises
    ------
    MeshError
        When the samples do not determine the first ``k`` eigenfunctions
        (:func:`czo.maps.convert.pinv_lstsq`); the message names the shape.
    """
    return basis_pinv(SampledBasis.of(shape, k), k)


def basis_pinv(data: SampledBasis, k: int) -> np.ndarray:
    """:func:`sample_pinv` of a :class:`SampledBasis`: ``(k, n_samples)``."""
    return pinv_lstsq(data.evecs[data.samples, :k], f"shape {data.name!r}")


def basis_pinv_mass(data: SampledBasis, k: int) -> np.ndarray:
    """Mass-weighted pseudo-inverse ``Phi[:, :k]^T diag(mass)`` on every vertex,
    ``(k, n_vertices)`` (:func:`czo.maps.convert.pinv_mass`)."""
    return pinv_mass(data.evecs[:, :k], data.mass)


def encode_edge(pinv_i: np.ndarray, target: SampledBasis, images: np.ndarray, k: int) -> np.ndarray:
    """Eq. (1): ``C_ji = Phi_i^+ Pi_ij Phi_j``, shape ``(k, k)``.

    Parameters
    ----------
    pinv_i : ``(k, p)`` from :func:`basis_pinv` (``p`` samples) or :func:`basis_pinv_mass`
        (``p`` vertices) of the source ``S_i``.
    target : the target ``S_j``.
    images : ``(p,)`` int, the vertex of ``S_j`` each of those points of ``S_i`` maps to.
    """
    return fmap_from_p2p(images, target.evecs[:, :k], pinv_i)


def embed(data: SampledBasis, Y: np.ndarray, *, dense: bool = False) -> np.ndarray:
    """``Psi = Phi[:, :k] Y`` on the samples ``(n_samples, m)``, or on every vertex
    ``(n_vertices, m)`` with ``dense``; ``Y`` is ``(k, m)``."""
    k = Y.shape[0]
    phi = data.evecs[:, :k] if dense else data.evecs[data.samples, :k]
    return phi @ Y
