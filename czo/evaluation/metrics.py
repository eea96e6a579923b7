"""Evaluation metrics of the paper (Section 6 "Metrics" and Appendix E).

All functions take 0-based point-wise maps ``p2p_ij`` (length ``n_i``, ``S_i -> S_j``, see
``docs/conventions.md``) and return per-point errors, normalised by the square root of the
total area of the shape the distance is measured on, so that errors of shapes of different
sizes are comparable (on area-normalised meshes the factor is 1).

* accuracy (:func:`geodesic_error`, :func:`symmetric_geodesic_error`): geodesic distance on
  the target between the image of a ground-truth point and its true partner;
* bijectivity (:func:`bijectivity_error`): Euclidean distance on ``S_i`` between ``x_p``
  and ``x_{T_ji(T_ij(p))}``;
* cycle consistency (:func:`cycle_error`): the same for a cycle of any length,
  ``T_11^(k) = T_k1 o ... o T_23 o T_12``;
* :func:`cumulative_curve`: the fraction of errors below each threshold (Figs. 5 and 10).

A map or id array of the wrong length, type or range raises :class:`~czo.errors.MapError`
naming it (:func:`czo.validation.check_indices`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from czo.errors import MapError
from czo.geometry.geodesic import GeodesicSolver
from czo.geometry.mesh import Mesh
from czo.validation import check_indices

__all__ = [
    "geodesic_error",
    "symmetric_geodesic_error",
    "SymmetricError",
    "bijectivity_error",
    "compose_cycle",
    "cycle_error",
    "return_error",
    "cumulative_curve",
]


def _solver_for(target: Mesh, solver: GeodesicSolver | None) -> GeodesicSolver:
    if solver is None:
        return GeodesicSolver(target)
    # Compare geometry, not names: a solver of the un-normalised mesh has other units.
    same = solver.mesh is target or (
        solver.n_vertices == target.n_vertices
        and np.array_equal(solver.mesh.vertices, target.vertices)
    )
    if not same:
        raise ValueError(
            f"geodesic solver was built for {solver.mesh.name!r} "
            f"({solver.n_vertices} vertices), not for target {target.name!r} "
            f"({target.n_vertices} vertices): the geometry differs"
        )
    return solver


def _name(mesh: Mesh, fallback: str) -> str:
    return mesh.name or fallback


def geodesic_error(
    target: Mesh,
    p2p_source_to_target: np.ndarray,
    ids_source: np.ndarray,
    ids_target: np.ndarray,
    solver: GeodesicSolver | None = None,
    *,
    exact: bool = False,
) -> np.ndarray:
    """Normalised geodesic error of a map at ground-truth points.

    Parameters
    ----------
    target : mesh ``T`` the map lands on; distances are measured on it.
    p2p_source_to_target : ndarray, shape (n_s,), int
        The map ``S -> T``: vertex ``p`` of ``S`` goes to ``p2p[p]`` on ``T``.
    ids_source, ids_target : ndarray, shape (p,), int
        Ground truth: vertex ``ids_source[t]`` of ``S`` corresponds to ``ids_target[t]`` of ``T``.
    solver : a :class:`GeodesicSolver` of ``target`` to reuse (built if ``None``). When it
        caches fields, distances are solved from the ground-truth vertices, so evaluating
        several maps into the same target reuses them.
    exact : polyhedral geodesics per pair (:meth:`GeodesicSolver.exact_pairwise`, ~1 ms a
        pair) instead of heat-method fields: for sparse (landmark) ground truth.

    Returns
    -------
    errors : ndarray, shape (p,), float64
        ``d_T(p2p[ids_source[t]], ids_target[t]) / sqrt(area(T))``.
    """
    tname = _name(target, "target")
    p2p = check_indices(p2p_source_to_target, target.n_vertices, f"map source -> {tname}")
    ids_source = check_indices(ids_source, p2p.shape[0], f"ground-truth ids on source of {tname}")
    ids_target = check_indices(
        ids_target,
        target.n_vertices,
        f"ground-truth ids on {tname}",
        length=ids_source.shape[0],
        length_of="one per source ground-truth id",
    )
    solver = _solver_for(target, solver)
    if exact:
        return solver.exact_pairwise(p2p[ids_source], ids_target) / np.sqrt(target.area)
    # With a cache, solve from the ground-truth side: it is the same for every pair with
    # this target, so its fields are reused; otherwise from whichever side is cheaper.
    sources = "b" if solver.caching else "auto"
    dist = solver.pairwise(p2p[ids_source], ids_target, sources=sources)
    return dist / np.sqrt(target.area)


class SymmetricError(NamedTuple):
    """Result of :func:`symmetric_geodesic_error`; every array has shape (p,)."""

    errors: np.ndarray
    """The errors against whichever ground truth (direct or mirrored) has the lower mean."""
    direct: np.ndarray
    """Errors against the direct ground truth."""
    mirrored: np.ndarray
    """Errors against the mirrored ground truth."""
    used_mirrored: bool
    """True when ``errors`` is ``mirrored``."""


def symmetric_geodesic_error(
    target: Mesh,
    p2p_source_to_target: np.ndarray,
    ids_source: np.ndarray,
    ids_target: np.ndarray,
    ids_target_mirrored: np.ndarray,
    solver: GeodesicSolver | None = None,
    *,
    exact: bool = False,
) -> SymmetricError:
    """Geodesic error that forgives a left/right flip of the whole map.

    The choice between the direct and the mirrored ground truth is made **once per shape
    pair**, by the lower mean error (standard practice: a map is either orientation
    preserving or flipped as a whole), not point by point, which would under-estimate the
    error of maps that mix the two.

    Parameters
    ----------
    target, p2p_source_to_target, ids_source, ids_target, solver, exact :
        As in :func:`geodesic_error`.
    ids_target_mirrored : ndarray, shape (p,), int
        Mirrored ground truth: ``ids_source[t]`` corresponds to the mirror image of
        ``ids_target[t]``, i.e. to vertex ``ids_target_mirrored[t]`` of ``T``.

    Returns
    -------
    SymmetricError
        ``(errors, direct, mirrored, used_mirrored)``.
    """
    tname = _name(target, "target")
    ids_target = check_indices(ids_target, None, f"ground-truth ids on {tname}")
    mirrored = check_indices(
        ids_target_mirrored,
        target.n_vertices,
        f"mirrored ground-truth ids on {tname}",
        length=ids_target.shape[0],
        length_of="one per direct ground-truth id",
    )
    ids_source = check_indices(ids_source, None, f"ground-truth ids on source of {tname}")
    # One call, so the fields from the mapped points are shared by both ground truths.
    both = geodesic_error(
        target,
        p2p_source_to_target,
        np.concatenate([ids_source, ids_source]),
        np.concatenate([ids_target, mirrored]),
        solver,
        exact=exact,
    )
    direct, flipped = both[: ids_source.shape[0]], both[ids_source.shape[0] :]
    use_flipped = bool(flipped.mean() < direct.mean()) if direct.size else False
    return SymmetricError(flipped if use_flipped else direct, direct, flipped, use_flipped)


def bijectivity_error(source: Mesh, p2p_ij: np.ndarray, p2p_ji: np.ndarray) -> np.ndarray:
    """Bijectivity error of a pair of maps (paper Section 6, Fig. 10).

    Parameters
    ----------
    source : mesh ``S_i``.
    p2p_ij : ndarray, shape (n_i,), int, the map ``S_i -> S_j``.
    p2p_ji : ndarray, shape (n_j,), int, the map ``S_j -> S_i``.

    Returns
    -------
    errors : ndarray, shape (n_i,), float64
        ``||x_p - x_{T_ji(T_ij(p))}|| / sqrt(area(S_i))``, zero where ``T_ji o T_ij`` is the
        identity.
    """
    return cycle_error(source, [p2p_ij, p2p_ji])


def compose_cycle(maps: Sequence[np.ndarray]) -> np.ndarray:
    """Compose point-wise maps along a path: ``T_1,k+1 = T_k,k+1 o ... o T_23 o T_12``.

    Parameters
    ----------
    maps : sequence of ndarray
        ``maps[0]`` is ``p2p_12`` (length ``n_1``), ``maps[1]`` is ``p2p_23`` (length
        ``n_2``), and so on.

    Returns
    -------
    p2p : ndarray, shape (n_1,), int64
        Vertex ``p`` of ``S_1`` goes to ``p2p[p]`` on the last shape.
    """
    if len(maps) == 0:
        raise ValueError("compose_cycle: need at least one map")
    out = check_indices(maps[0], None, "map 0 of the path")
    for k in range(1, len(maps)):
        m = check_indices(maps[k], None, f"map {k} of the path")
        if out.size and (out.min() < 0 or out.max() >= m.shape[0]):
            raise MapError(
                f"map {k - 1} of the path produces vertex ids up to {out.max()} (min "
                f"{out.min()}), but map {k}, defined on the next shape, has only "
                f"{m.shape[0]} entries"
            )
        out = m[out]
    return out


def cycle_error(start: Mesh, maps_along_cycle: Sequence[np.ndarray]) -> np.ndarray:
    """Cycle-consistency error of maps around a cycle of shapes (Appendix E).

    Parameters
    ----------
    start : mesh ``S_1`` where the cycle starts and ends.
    maps_along_cycle : sequence of ``k >= 2`` maps ``p2p_12, p2p_23, ..., p2p_k1``.

    Returns
    -------
    errors : ndarray, shape (n_1,), float64
        ``||x_p - x_{T_11^(k)(p)}|| / sqrt(area(S_1))`` with
        ``T_11^(k) = T_k1 o ... o T_23 o T_12``.
    """
    sname = _name(start, "start shape")
    if len(maps_along_cycle) < 2:
        raise ValueError(f"{sname}: a cycle needs at least 2 maps, got {len(maps_along_cycle)}")
    check_indices(
        maps_along_cycle[0],
        None,
        f"first map of the cycle from {sname}",
        length=start.n_vertices,
        length_of=f"one per vertex of {sname}",
    )
    loop = compose_cycle(maps_along_cycle)
    check_indices(loop, start.n_vertices, f"last map of the cycle back to {sname}")
    return return_error(start, np.arange(start.n_vertices), loop)


def return_error(start: Mesh, vertices: np.ndarray, returned: np.ndarray) -> np.ndarray:
    """Distance from each vertex to where a round trip brought it back, per ``sqrt(area)``.

    Parameters
    ----------
    start : mesh ``S_1``.
    vertices : ndarray, shape (p,), int, vertices of ``S_1``.
    returned : ndarray, shape (p,), int, vertex of ``S_1`` each one came back to (e.g.
        ``T_21(T_12(p))`` for bijectivity).

    Returns
    -------
    errors : ndarray, shape (p,), float64, ``||x_p - x_returned|| / sqrt(area(S_1))``.
    """
    sname = _name(start, "start shape")
    vertices = check_indices(vertices, start.n_vertices, f"vertices of {sname}")
    returned = check_indices(
        returned,
        start.n_vertices,
        f"round trip back to {sname}",
        length=vertices.shape[0],
        length_of="one per vertex",
    )
    x = start.vertices
    return np.linalg.norm(x[vertices] - x[returned], axis=1) / np.sqrt(start.area)


def cumulative_curve(
    errors: np.ndarray, thresholds: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative error curve: fraction of errors at or below each threshold.

    Parameters
    ----------
    errors : ndarray, shape (p,), float, finite.
    thresholds : ndarray, shape (t,), float; default 100 values evenly spaced in [0, 0.25].

    Returns
    -------
    thresholds : ndarray, shape (t,)
    fractions : ndarray, shape (t,)
        ``fractions[k] = mean(errors <= thresholds[k])``, in [0, 1].
    """
    errors = np.asarray(errors, dtype=np.float64).ravel()
    if errors.size == 0:
        raise ValueError("cumulative_curve: no errors given")
    if not np.isfinite(errors).all():
        raise ValueError("cumulative_curve: errors contain NaN or infinity")
    if thresholds is None:
        thresholds = np.linspace(0.0, 0.25, 100)
    thresholds = np.asarray(thresholds, dtype=np.float64)
    if thresholds.ndim != 1:
        raise ValueError(f"cumulative_curve: thresholds must be 1-D, got {thresholds.shape}")
    counts = np.searchsorted(np.sort(errors), thresholds, side="right")
    return thresholds, counts / errors.size
