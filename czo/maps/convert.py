"""Point-wise and functional maps, and the conversions between them.

Convention (as in the paper, written once here and followed everywhere; see
``docs/conventions.md``):

* A point-wise map ``T_ij : S_i -> S_j`` is an int array ``p2p_ij`` of shape ``(n_i,)``.
* Its functional map carries functions the *other* way: ``C_ji = Phi_i^+ Pi_ij Phi_j`` has
  shape ``(k_i, k_j)`` and sends coefficients of a function on ``S_j`` to coefficients on
  ``S_i``.  Written from ``T_ji`` this is Eq. (1): ``C_ij = Phi_j^+ Pi_ji Phi_i``.
* ``Pi_ij Phi_j`` is the row gather ``Phi_j[p2p_ij]``.
* ``Phi^+`` is ``Phi.T @ diag(mass)`` on a full mesh (:func:`pinv_mass`) and the
  least-squares pseudo-inverse on a vertex subsample (:func:`pinv_lstsq`).
"""

from __future__ import annotations

import numpy as np

from czo.errors import MapError, MeshError
from czo.maps.knn import Patches, nearest_neighbors, nearest_neighbors_pruned
from czo.validation import check_indices

__all__ = [
    "MapError",
    "check_p2p",
    "pinv_mass",
    "pinv_lstsq",
    "check_gram",
    "MAX_CONDITION",
    "fmap_from_p2p",
    "p2p_from_fmap",
    "p2p_from_embeddings",
    "compose_p2p",
]


def check_p2p(p2p_ij: np.ndarray, n_i: int, n_j: int, where: str = "map") -> np.ndarray:
    """Check ``p2p_ij : S_i -> S_j``: ``n_i`` integer entries in ``[0, n_j)``.

    Returns
    -------
    p2p_ij : ndarray, shape (n_i,), int64

    Raises
    ------
    MapError
        Naming ``where`` (:func:`czo.validation.check_indices`).
    """
    return check_indices(p2p_ij, n_j, where, length=n_i, length_of="one per source vertex")


def pinv_mass(evecs: np.ndarray, mass: np.ndarray) -> np.ndarray:
    """``Phi^+ = Phi.T diag(mass)`` for an M-orthonormal basis, shape ``(k, n_vertices)``."""
    return np.ascontiguousarray(evecs.T * mass[None, :])


MAX_CONDITION = 100.0
"""Largest condition number :func:`pinv_lstsq` accepts for a sampled basis.  Farthest-point
samples keep it small: at most 6.6 (median 1.8) for 1000 samples and ``k = 100`` on every
mesh of the benchmark data (FAUST_r, TOSCA_r, SHREC'07, camel), 7.3 on all vertices."""


def check_gram(gram: np.ndarray, n_rows: int, where: str) -> None:
    """Raise unless ``gram = A.T @ A`` of ``n_rows`` sampled basis rows is well conditioned.

    Raises
    ------
    MeshError
        Fewer rows than basis functions, or a condition number of ``A`` above
        :data:`MAX_CONDITION` (a basis function that the rows barely see, whose
        coefficients a least-squares fit would amplify without bound); the message starts
        with ``where``.
    """
    k = gram.shape[0]
    if n_rows < k:
        raise MeshError(
            f"{where}: {n_rows} samples cannot determine {k} basis functions; use at least "
            f"{k} samples (more than 2 k for good maps)"
        )
    w = np.linalg.eigvalsh(gram)
    if not (np.isfinite(w).all() and w[0] > w[-1] / MAX_CONDITION**2):
        cond = float(np.sqrt(w[-1] / w[0])) if w[0] > 0 else float("inf")
        raise MeshError(
            f"{where}: its first {k} eigenfunctions are not determined by its {n_rows} "
            f"samples (condition number {cond:.3g} > {MAX_CONDITION:g}); use more samples "
            "or a smaller k"
        )


def pinv_lstsq(evecs_sub: np.ndarray, where: str = "sampled basis") -> np.ndarray:
    """Least-squares pseudo-inverse of a subsampled basis, with its conditioning checked.

    ``(n_samples, k)`` -> ``(k, n_samples)``, through the Cholesky factor of the ``k x k``
    Gram matrix.

    Raises
    ------
    MeshError
        When :func:`check_gram` refuses the samples; the message starts with ``where``.
    """
    gram = evecs_sub.T @ evecs_sub
    check_gram(gram, evecs_sub.shape[0], where)
    c = np.linalg.cholesky(gram)
    return np.linalg.solve(c.T, np.linalg.solve(c, evecs_sub.T))


def fmap_from_p2p(p2p_ji: np.ndarray, evecs_i: np.ndarray, pinv_j: np.ndarray) -> np.ndarray:
    """Eq. (1): ``C_ij = Phi_j^+ Pi_ji Phi_i`` from ``T_ji : S_j -> S_i``.

    Parameters
    ----------
    p2p_ji : (n_j,) int
        Point-wise map from ``S_j`` to ``S_i`` (rows of ``pinv_j``'s columns to rows of
        ``evecs_i``).
    evecs_i : (n_i, k_i)
        Basis on ``S_i``.
    pinv_j : (k_j, n_j)
        Pseudo-inverse of the basis on ``S_j`` (:func:`pinv_mass` or :func:`pinv_lstsq`).

    Returns
    -------
    C_ij : (k_j, k_i)
        Carries coefficients of functions on ``S_i`` to ``S_j``.
    """
    return pinv_j @ evecs_i[p2p_ji]


def p2p_from_fmap(
    fmap_ij: np.ndarray,
    evecs_i: np.ndarray,
    evecs_j: np.ndarray,
    *,
    n_jobs: int | None = None,
    dtype: type = np.float64,
    patches_i: Patches | None = None,
    patches_j: Patches | None = None,
) -> np.ndarray:
    """Eq. (2): ``T_ji`` from ``C_ij`` by nearest neighbours.

    Parameters
    ----------
    fmap_ij : (k_j, k_i)
        Functional map from ``S_i`` to ``S_j``.
    evecs_i : (n_i, k_i)
    evecs_j : (n_j, k_j)
    n_jobs : threads of the search (:func:`czo.maps.knn.nearest_neighbors`).
    dtype : arithmetic of the search: np.float64 (exact) or np.float32 (about twice as
        fast; near-ties may go the other way).
    patches_i : :class:`~czo.maps.knn.Patches` of the vertices of ``S_i`` (the points
        searched, e.g. :func:`czo.geometry.shape.mesh_patches`): the search skips the
        patches that cannot hold a nearest point (:func:`czo.maps.knn.nearest_neighbors_pruned`:
        the same map in float64, up to near-ties in float32); ``None``: the full search.
    patches_j : patches of ``S_j`` (the queries), which order the pruned search's tiles.

    Returns
    -------
    p2p_ji : (n_j,) int64
        ``T_ji(p) = argmin_q || C_ij Phi_i(q) - Phi_j(p) ||``.
    """
    k_j, k_i = fmap_ij.shape
    queries, points = evecs_j[:, :k_j], evecs_i[:, :k_i] @ fmap_ij.T
    if patches_i is None:
        return nearest_neighbors(queries, points, n_jobs=n_jobs, dtype=dtype)
    return nearest_neighbors_pruned(
        queries,
        points,
        patches_i,
        query_order=None if patches_j is None else patches_j.order,
        dtype=dtype,
        n_jobs=n_jobs,
    )


def p2p_from_embeddings(
    emb_i: np.ndarray,
    emb_j: np.ndarray,
    *,
    n_jobs: int | None = None,
    dtype: type = np.float64,
) -> np.ndarray:
    """Eq. (5): ``T_ij(p) = argmin_q || Psi_j(q) - Psi_i(p) ||``.

    Parameters
    ----------
    emb_i : (n_i, m)
        Embedding ``Psi_i`` of ``S_i``.
    emb_j : (n_j, m)
    n_jobs : threads of the search (:func:`czo.maps.knn.nearest_neighbors`).
    dtype : arithmetic of the search: np.float64 (exact) or np.float32 (about twice as
        fast; near-ties may go the other way).

    Returns
    -------
    p2p_ij : (n_i,) int64
    """
    return nearest_neighbors(emb_i, emb_j, n_jobs=n_jobs, dtype=dtype)


def compose_p2p(p2p_ij: np.ndarray, p2p_jk: np.ndarray) -> np.ndarray:
    """``T_ik = T_jk o T_ij``: shape ``(n_i,)``."""
    return p2p_jk[p2p_ij]
