"""Encoding point-wise maps by Eq. (1), per shape and per edge.

The per-shape pseudo-inverses of the sampled bases are computed once per dimension ``k``;
encoding one edge is then one ``(k, n_samples) x (n_samples, k)`` product.  Across the
dimensions of one refinement the samples' basis rows and their least-squares factor are
computed once per shape (:func:`sample_factor`, from one ``K x K`` Gram matrix): the
pseudo-inverse at every ``k <= K`` is a product of leading blocks (:func:`factor_pinv`).  The task
functions take only the data of the shapes they touch (a :class:`SampledBasis` each), so a
cluster receives each shape's data once (:mod:`czo.parallel`, :mod:`czo.cluster`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg
import scipy.sparse as sp

from czo.errors import MeshError
from czo.geometry.shape import Shape
from czo.maps.convert import check_gram, fmap_from_p2p, pinv_lstsq, pinv_mass

__all__ = [
    "SampledBasis",
    "SampleFactor",
    "sample_factor",
    "factor_rows",
    "factor_pinv",
    "encode_on_samples",
    "embed_samples",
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


@dataclass(frozen=True, eq=False)
class SampleFactor:
    """The samples' basis rows of one shape and their least-squares factor, for every ``k``.

    With ``A = Phi[samples, :K]`` and the Cholesky factor ``A^T A = R^T R`` (``R`` upper
    triangular), ``Q = A R^{-1}`` has orthonormal columns, and for every ``k <= K`` the
    leading blocks factor the first ``k`` columns: ``A[:, :k] = Q[:, :k] R[:k, :k]``.  So
    ``A[:, :k]^+ = R^{-1}[:k, :k] Q[:, :k]^T`` (:func:`factor_pinv`) without refactorising.

    Attributes
    ----------
    where : what the rows are, starting error messages (e.g. ``"shape 'cat0'"``).
    rows : ``(n_samples, K)`` ``A = Phi[samples, :K]``, C-contiguous.
    q : ``(n_samples, K)`` ``Q = A R^{-1}``, or ``None`` when the samples do not determine
        all ``K`` eigenfunctions (then :func:`factor_pinv` factorises each ``k`` anew and
        raises at the first ``k`` they do not determine, as :func:`basis_pinv` does).
    r_inv : ``(K, K)`` upper triangular ``R^{-1}``, or ``None`` with ``q``.
    """

    where: str
    rows: np.ndarray
    q: np.ndarray | None
    r_inv: np.ndarray | None


def sample_factor(data: SampledBasis) -> SampleFactor:
    """:func:`factor_rows` of a shape's samples, ``Phi[samples, :K]``."""
    return factor_rows(data.evecs[data.samples], f"shape {data.name!r}")


def factor_rows(rows: np.ndarray, where: str = "sampled basis") -> SampleFactor:
    """:class:`SampleFactor` of sampled basis rows ``(n_samples, K)``: one ``K x K`` Gram
    matrix, its Cholesky factor and the triangular inverse, ``O(n_samples K^2)`` once for
    every ``k <= K``.

    The conditioning check of :func:`czo.maps.convert.check_gram` runs once, at ``K``: the
    eigenvalues of a leading block of a Gram matrix lie between the extreme eigenvalues of
    the whole (Cauchy interlacing), so every ``k <= K`` passes when ``K`` does.
    """
    rows = np.ascontiguousarray(rows)
    gram = rows.T @ rows
    try:
        check_gram(gram, rows.shape[0], where)
    except MeshError:
        return SampleFactor(where, rows, None, None)
    r_inv = scipy.linalg.solve_triangular(
        np.linalg.cholesky(gram).T, np.eye(gram.shape[0]), lower=False
    )
    return SampleFactor(where, rows, rows @ r_inv, r_inv)


def factor_pinv(factor: SampleFactor, k: int) -> np.ndarray:
    """Least-squares pseudo-inverse of ``Phi[samples, :k]``, ``(k, n_samples)``, from the
    leading blocks of ``factor``: ``R^{-1}[:k, :k] Q[:, :k]^T`` (equal to :func:`basis_pinv`
    up to rounding).

    Raises
    ------
    MeshError
        When the samples do not determine the first ``k`` eigenfunctions (the message of
        :func:`czo.maps.convert.pinv_lstsq`, naming the shape).
    """
    if factor.q is None:
        return pinv_lstsq(factor.rows[:, :k], factor.where)
    return factor.r_inv[:k, :k] @ factor.q[:, :k].T


def factor_solve(factor: SampleFactor, k: int, rhs: np.ndarray) -> np.ndarray:
    """Least-squares coefficients ``Phi[samples, :k]^+ rhs``, ``(k, m)``, for ``rhs``
    ``(n_samples, m)``: ``R^{-1}[:k, :k] (Q[:, :k]^T rhs)``, without forming the
    pseudo-inverse (:func:`factor_pinv` ``@ rhs`` up to rounding, at about half the
    arithmetic when the pseudo-inverse is used once).

    Raises
    ------
    MeshError
        As :func:`factor_pinv`.
    """
    if factor.q is None:
        return pinv_lstsq(factor.rows[:, :k], factor.where) @ rhs
    return factor.r_inv[:k, :k] @ (factor.q[:, :k].T @ rhs)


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


def encode_on_samples(
    pinv_i: np.ndarray, target: SampleFactor, images: np.ndarray | sp.spmatrix, k: int
) -> np.ndarray:
    """Eq. (1) from a map between samples: ``C_ji = Phi_i^+ Pi_ij Phi_j``, ``(k, k)``.

    Parameters
    ----------
    pinv_i : ``(k, n_samples_i)`` from :func:`factor_pinv` of the source ``S_i``.
    target : the :class:`SampleFactor` of the target ``S_j``.
    images : ``(n_samples_i,)`` int, the SAMPLE of ``S_j`` (an index into its samples) each
        sample of ``S_i`` maps to; or a soft map, a sparse ``(n_samples_i, n_samples_j)``
        matrix whose rows sum to one (:func:`czo.maps.soft.sinkhorn_soft_maps`), whose
        images are the weighted means of the rows of ``Phi_j``.
    """
    if sp.issparse(images):
        if images.shape != (pinv_i.shape[1], target.rows.shape[0]):
            raise ValueError(
                f"encode_on_samples: a soft map of shape {images.shape} for "
                f"{pinv_i.shape[1]} source and {target.rows.shape[0]} target samples"
            )
        return pinv_i @ (images @ target.rows[:, :k])
    return fmap_from_p2p(images, target.rows[:, :k], pinv_i)


def embed_samples(factor: SampleFactor, Y: np.ndarray) -> np.ndarray:
    """``Psi = Phi[samples, :k] Y`` on the samples, ``(n_samples, m)``; ``Y`` is ``(k, m)``
    (:func:`embed` without gathering the rows)."""
    return factor.rows[:, : Y.shape[0]] @ Y


def embed(data: SampledBasis, Y: np.ndarray, *, dense: bool = False) -> np.ndarray:
    """``Psi = Phi[:, :k] Y`` on the samples ``(n_samples, m)``, or on every vertex
    ``(n_vertices, m)`` with ``dense``; ``Y`` is ``(k, m)``."""
    k = Y.shape[0]
    phi = data.evecs[:, :k] if dense else data.evecs[data.samples, :k]
    return phi @ Y
