"""Add a shape to an already synchronised collection, through the limit shape.

A :class:`~czo.sync.consistent.CZOResult` holds, for every shape ``S_j``, the CCLB ``Y_j``
``(K, m)`` (functional maps from the limit shape to ``S_j``) and the dense embedding
``Psi_j = Phi_j Y_j`` ``(n_j, m)``.  A new shape ``S_new`` joins by finding its own latent
basis ``Y_new`` ``(K, m)``, so that ``Psi_new = Phi_new Y_new`` is comparable with every
``Psi_j`` and the map between ``S_new`` and ANY shape follows by Eq. (5).  The collection's
own embeddings are not changed.

Algorithm (:func:`extend_result`), for ``k`` in the schedule ``k_init, ..., K`` with
``m_k = floor(latent_fraction * k)`` latent functions:

1. least squares for ``Y_new`` ``(k, m_k)`` over the current point correspondences:
   a map ``T_new,j`` contributes ``Phi_new[p, :k] Y ~ Psi_j[T(p), :m_k]`` for the samples
   ``p`` of ``S_new``, a map ``T_j,new`` contributes ``Phi_new[T(q), :k] Y ~ Psi_j[q, :m_k]``
   for the samples ``q`` of ``S_j`` (the point-wise form of
   ``min sum_j ||C_new,j Y_new - Y_j||^2``; it needs no basis of ``S_j``);
2. unless ``k = K``: new maps ``T_new,j = NN(Psi_new, Psi_j)`` and ``T_j,new`` (Eq. 5) on the
   samples, against every shape of the collection, not just the given neighbours.

The first step at ``k_init`` uses the given maps.  When the collection's latent bases were
orthonormalised (``params["orthonormalize"]``, the CZO-iso default), the final ``Y_new`` is
too, so every shape obeys the same constraint ``Y^T Y = I``.  The leading columns
``Psi_j[:, :m_k]`` stand in for the CCLB at dimension ``k``: the CCLB columns are ordered
by ascending limit-shape eigenvalue, so the first ``m_k`` of them live almost entirely in
the first ``k`` eigenfunctions of ``S_j``.  Why the schedule is the default, and how close
the leading columns come to the CCLB: docs/benchmarks.md, "Design measurements".
"""

from __future__ import annotations

import time
from collections.abc import Mapping

import numpy as np

from czo.errors import NetworkError
from czo.geometry.shape import Shape, mesh_patches
from czo.maps.convert import check_gram, check_p2p
from czo.maps.knn import nearest_neighbors
from czo.sync.consistent import CZOResult, IterationRecord
from czo.sync.latent import orthonormalize_columns
from czo.sync.zoomout import dimension_schedule

__all__ = ["extend_result"]


def _solve(a: np.ndarray, b: np.ndarray, name: str) -> np.ndarray:
    """Least squares ``a Y ~ b`` for ``a (N, k)``, ``b (N, m)`` by the normal equations.

    Raises :class:`~czo.errors.MeshError` naming shape ``name`` when the rows of ``a`` (the
    vertices of the new shape that the correspondences reach) do not determine ``Y``.
    """
    gram = a.T @ a
    check_gram(gram, np.unique(a, axis=0).shape[0], f"shape {name!r} (the vertices its maps reach)")
    gram[np.diag_indices_from(gram)] += 1e-10 * np.trace(gram) / gram.shape[0]
    return np.linalg.solve(gram, a.T @ b)


def extend_result(
    result: CZOResult,
    new: Shape,
    maps_from_new: Mapping[int, np.ndarray] | None = None,
    maps_to_new: Mapping[int, np.ndarray] | None = None,
    *,
    k_init: int = 20,
    step: int = 5,
    latent_fraction: float = 0.9,
    n_samples: int = 1000,
    seed: int = 0,
) -> CZOResult:
    """A copy of ``result`` with ``new`` appended as the last shape.

    Parameters
    ----------
    result : the synchronised collection; its shapes and embeddings are kept unchanged.
    new : the new shape (area-normalised mesh, basis with at least ``K`` eigenpairs where
        ``K = result.cclb[0].shape[0]``, farthest-point samples).
    maps_from_new : ``{j: p2p}`` with ``p2p`` int ``(n_new,)`` the map ``S_new -> S_j``.
    maps_to_new : ``{j: p2p}`` with ``p2p`` int ``(n_j,)`` the map ``S_j -> S_new``.
        At least one map in all.
    k_init, step : dimension schedule ``k_init, k_init + step, ..., K``.
    latent_fraction : ``m_k = floor(latent_fraction * k)`` latent functions at dimension
        ``k`` (capped at the stored ``m``); the collection's value, normally 0.9.
    n_samples : vertices of each collection shape drawn (seeded, uniformly) for the
        sample-level maps.
    seed : seed of that draw.

    Returns
    -------
    CZOResult
        ``names``, ``embeddings`` and ``cclb`` with the new shape last (``Psi_new (n_new, m)``,
        ``Y_new (K, m)``); ``history`` is the collection's followed by one record per
        dimension of this step (stage ``"extend"``); ``params`` gain ``"extended"``;
        ``patches`` the collection's and the new shape's, where the collection had them.
    """
    maps_from_new = dict(maps_from_new or {})
    maps_to_new = dict(maps_to_new or {})
    if not maps_from_new and not maps_to_new:
        raise NetworkError(f"shape {new.name}: no map links it to the collection")
    if new.name in result.names:
        raise NetworkError(f"shape {new.name!r} is already in the collection")
    big_k, m = result.cclb[0].shape
    if new.basis.k < big_k:
        raise ValueError(f"shape {new.name}: basis has {new.basis.k} < {big_k} eigenpairs")
    n = len(result.names)
    psi = result.embeddings
    n_new = new.n_vertices
    for j, p2p in maps_from_new.items():
        maps_from_new[j] = check_p2p(
            p2p, n_new, psi[j].shape[0], f"map {new.name} -> {result.names[j]}"
        )
    for j, p2p in maps_to_new.items():
        maps_to_new[j] = check_p2p(
            p2p, psi[j].shape[0], n_new, f"map {result.names[j]} -> {new.name}"
        )

    rng = np.random.default_rng(seed)
    samples = [
        np.sort(rng.choice(e.shape[0], min(n_samples, e.shape[0]), replace=False)) for e in psi
    ]
    s_new = new.samples
    phi_new = new.basis.evecs
    # Current correspondences as index pairs (rows of Phi_new, rows of Psi_j), per shape j.
    pairs: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for j, p2p in maps_from_new.items():
        pairs.setdefault(j, []).append((s_new, p2p[s_new]))
    for j, p2p in maps_to_new.items():
        pairs.setdefault(j, []).append((p2p[samples[j]], samples[j]))

    history = []
    ks = dimension_schedule(k_init, big_k, step)
    for t, k in enumerate(ks):
        t0 = time.perf_counter()
        mk = m if k == big_k else min(m, max(1, int(np.floor(latent_fraction * k))))
        rows_new = np.concatenate([a for js in pairs.values() for a, _ in js])
        targets = np.vstack([psi[j][b, :mk] for j, js in pairs.items() for _, b in js])
        y = _solve(phi_new[rows_new, :k], targets, new.name)
        if t + 1 < len(ks):
            emb = phi_new[s_new, :k] @ y
            pairs = {}
            for j in range(n):
                emb_j = psi[j][samples[j], :mk]
                fwd = samples[j][nearest_neighbors(emb, emb_j, n_jobs=1)]
                back = s_new[nearest_neighbors(emb_j, emb, n_jobs=1)]
                pairs[j] = [(s_new, fwd), (back, samples[j])]
        history.append(IterationRecord(k, {}, {"extend": time.perf_counter() - t0}))
    if result.params.get("orthonormalize"):
        y = orthonormalize_columns(y)
    params = dict(result.params)
    params["extended"] = [*params.get("extended", []), new.name]
    return CZOResult(
        names=[*result.names, new.name],
        embeddings=[*result.embeddings, phi_new[:, :big_k] @ y],  # y is (K, m) after k = K
        cclb=[*result.cclb, y],
        history=[*result.history, *history],
        params=params,
        patches=None if result.patches is None else [*result.patches, mesh_patches(new.mesh)],
    )
