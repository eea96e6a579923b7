"""Pairwise ZoomOut (Melzi et al., SIGGRAPH Asia 2019): the paper's main baseline.

From an initial point-wise map ``T_ij : S_i -> S_j`` the functional map
``C_ji = Phi_i^+ Pi_ij Phi_j`` (``(k, k)``, functions of ``S_j`` to ``S_i``) and the map are
alternately re-estimated while ``k`` grows from ``k_init`` to ``k_final``:
``T_ij = NN(rows of Phi_i, rows of Phi_j C_ji^T)`` (Eq. 2), then Eq. (1) at ``k + step``.
Iterations run on farthest-point samples (Eq. (1) by least squares at every ``k`` from one
factorisation of the source's sampled basis, :func:`czo.sync.encode.factor_rows` and
:func:`czo.sync.encode.factor_solve`; the searches between samples in float32 with their
near-ties checked in float64, :func:`czo.maps.knn.nearest_neighbors_checked`); the dense map
is recovered once at the end, by a float32 search (:func:`czo.maps.knn.nearest_neighbors`,
or with the shapes' patches :func:`czo.maps.knn.nearest_neighbors_pruned`, the same map in
about half the time).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.spectral import Basis
from czo.maps.convert import check_p2p, p2p_from_fmap
from czo.maps.knn import Patches, nearest_neighbors_checked
from czo.parallel import blas_threads
from czo.sync.encode import factor_rows, factor_solve
from czo.validation import check_indices

__all__ = ["ZoomOutResult", "zoomout", "dimension_schedule"]


def dimension_schedule(k_init: int, k_final: int, step: int) -> list[int]:
    """Dimensions visited: ``k_init, k_init + step, ..., k_final`` (``k_final`` always last).

    Raises
    ------
    ValueError
        Values that are not integers, or not ``1 <= k_init <= k_final`` and ``step >= 1``.
    """
    for name, value in (("k_init", k_init), ("k_final", k_final), ("step", step)):
        if isinstance(value, bool) or not isinstance(value, int | np.integer):
            raise ValueError(f"{name} must be an integer, got {value!r}")
    if not (1 <= k_init <= k_final) or step < 1:
        raise ValueError(
            f"need 1 <= k_init <= k_final and step >= 1, got {k_init}, {k_final}, {step}"
        )
    ks = list(range(k_init, k_final + 1, step))
    if ks[-1] != k_final:
        ks.append(k_final)
    return ks


@dataclass(frozen=True, eq=False)
class ZoomOutResult:
    """Output of :func:`zoomout`.

    Attributes
    ----------
    p2p_ij : (n_i,) int64
        Refined dense map ``S_i -> S_j``.
    fmap_ji : (k_final, k_final)
        Final functional map carrying functions of ``S_j`` to ``S_i``.
    seconds : float
        Wall time of the refinement (bases excluded).
    """

    p2p_ij: np.ndarray
    fmap_ji: np.ndarray
    seconds: float = field(default=0.0)


def zoomout(
    p2p_ij: np.ndarray,
    basis_i: Basis,
    basis_j: Basis,
    *,
    k_init: int = 20,
    k_final: int = 100,
    step: int = 5,
    n_samples: int | None = 1000,
    samples_i: np.ndarray | None = None,
    samples_j: np.ndarray | None = None,
    seed: int = 0,
    vertices_i: np.ndarray | None = None,
    vertices_j: np.ndarray | None = None,
    patches_i: Patches | None = None,
    patches_j: Patches | None = None,
    n_jobs: int | None = None,
) -> ZoomOutResult:
    """Refine ``T_ij : S_i -> S_j`` by ZoomOut.

    Parameters
    ----------
    p2p_ij : (n_i,) int
        Initial map.
    basis_i, basis_j : eigenbases with at least ``k_final`` eigenpairs.
    k_init, k_final, step : dimension schedule (paper default 20 -> 100 step 5).
    n_samples : farthest-point samples per shape for the iterations; ``None`` uses full meshes.
    samples_i, samples_j : explicit sample indices (int, into the vertices), overriding
        ``n_samples``.
    seed : seed of the farthest point sampling.
    vertices_i, vertices_j : (n, 3) coordinates for Euclidean FPS; without them the samples
        are drawn in the spectral embedding (first 3 nontrivial eigenvectors).
    patches_i, patches_j : :class:`~czo.maps.knn.Patches` of the shapes' vertices
        (:func:`czo.geometry.shape.mesh_patches`): with ``patches_j`` the dense map's search
        skips the patches of ``S_j`` that cannot hold a nearest point, ordered by
        ``patches_i`` (:func:`czo.maps.convert.p2p_from_fmap`; the same map up to float32
        near-ties).
    n_jobs : threads of each nearest-neighbour search (:mod:`czo.parallel`; 1 inside tasks).

    Returns
    -------
    ZoomOutResult

    Raises
    ------
    TypeError
        A basis that is not a :class:`~czo.geometry.spectral.Basis` (a Shape, say).
    MapError, ValueError
        A map, samples or vertices that do not fit the bases; the message names which.
    """
    t0 = time.perf_counter()
    for side, basis in (("basis_i", basis_i), ("basis_j", basis_j)):
        if not isinstance(basis, Basis):
            raise TypeError(
                f"zoomout: {side} is a {type(basis).__name__}: pass a czo.Basis "
                "(a Shape's .basis, or czo.compute_basis(mesh, k))"
            )
    n_i, n_j = basis_i.n_vertices, basis_j.n_vertices
    p2p_ij = check_p2p(p2p_ij, n_i, n_j, where="zoomout initial map i->j")
    for side, vertices, n in (("vertices_i", vertices_i, n_i), ("vertices_j", vertices_j, n_j)):
        if vertices is not None and np.shape(vertices) != (n, 3):
            raise ValueError(
                f"zoomout: {side} must have shape ({n}, 3), one row per basis row, got "
                f"{np.shape(vertices)}"
            )
    ks = dimension_schedule(k_init, k_final, step)
    if k_final > min(basis_i.k, basis_j.k):
        raise ValueError(f"k_final={k_final} exceeds the bases ({basis_i.k}, {basis_j.k})")
    if samples_i is None:
        samples_i = _samples(basis_i, vertices_i, n_samples, seed)
    else:
        samples_i = check_indices(samples_i, n_i, "zoomout samples_i")
    if samples_j is None:
        samples_j = _samples(basis_j, vertices_j, n_samples, seed)
    else:
        samples_j = check_indices(samples_j, n_j, "zoomout samples_j")
    phi_i = basis_i.evecs[samples_i]
    phi_j_samples = basis_j.evecs[samples_j, :k_final]
    # Basis rows of the images of T_ij on the samples of S_i: first those of the given map,
    # then those of the samples of S_j that Eq. (2) picks (gathered from the small array).
    images = basis_j.evecs[p2p_ij[samples_i], :k_final]
    fmap_ji = None
    # Small products: one BLAS thread is faster than two fighting over them.
    with blas_threads(1):
        # Eq. (1) by least squares at every k from one factorisation.
        factor = factor_rows(phi_i[:, :k_final], "zoomout source shape")
        for t, k in enumerate(ks):
            fmap_ji = factor_solve(factor, k, images[:, :k])
            if t + 1 < len(ks):
                # Eq. (2) on the samples: float64 maps at float32 speed (checked near-ties).
                points = phi_j_samples[:, :k] @ fmap_ji.T
                sub = nearest_neighbors_checked(phi_i[:, :k], points, n_jobs=n_jobs)
                images = phi_j_samples[sub]
    # The dense map in float32: twice as fast, metrics unchanged (docs/benchmarks.md).
    dense = p2p_from_fmap(
        fmap_ji,
        basis_j.evecs,
        basis_i.evecs,
        n_jobs=n_jobs,
        dtype=np.float32,
        patches_i=patches_j,
        patches_j=patches_i,
    )
    return ZoomOutResult(dense, fmap_ji, time.perf_counter() - t0)


def _samples(basis: Basis, vertices: np.ndarray | None, n_samples: int | None, seed: int):
    if n_samples is None or n_samples >= basis.n_vertices:
        return np.arange(basis.n_vertices)
    pts = vertices if vertices is not None else basis.evecs[:, 1:4]
    return farthest_point_sampling(pts, n_samples, seed=seed)
