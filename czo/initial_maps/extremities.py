"""Automatic landmarks at the shapes' extremities, labelled consistently over a collection.

Descriptor-based maps fail between bodies that are far from isometric (SHREC'07 human:
different people in different poses), while five landmarks per shape make the same maps
right.  The tips of an articulated shape -- head, hands and feet of a human, feet, head and
tail of an animal -- can be found without any: they are the local maxima of the average
geodesic distance (AGD, the mean distance to the rest of the surface), which neither pose
nor remeshing moves.  :func:`find_extremities` finds them; :func:`label_extremities` gives
them one numbering over the collection, so that they can serve as the landmarks of the
descriptor problem (:func:`czo.initial_maps.features.shape_features`):

1. a reference shape: among the shapes with the most common number of extremities, the one
   whose extremities match the others' best (:func:`central_shapes`);
2. per shape, its injective assignments to the reference's extremities ranked by how well
   they keep the geodesic distances between extremities and their AGD (scale-free: shapes
   are area-normalised and AGD is divided by its median);
3. those assignments are near-ties under the body's left/right symmetry (swapping both feet,
   both hands, or both), which intrinsic distances cannot separate; each near-tie gets the
   landmark map to the reference, and the one with the lowest two-measure cost
   (:func:`czo.evaluation.quality.orientation_score`: a mirrored or half-mirrored map turns
   its triangles over) labels the shape.

Shapes with fewer extremities than the reference (a hand touching the body closes a loop
and its tip is no longer a maximum) are labelled on the roles they have, from more
near-ties, by their summed cost against the :data:`N_REFERENCES` most central labelled
shapes (a few distances tell less, and one reference was wrong on such a shape of
SHREC'07 human where four were right); an edge uses the
roles both of its shapes have, if at least :data:`MIN_COMMON`.  A collection whose shapes
have fewer than :data:`MIN_COMMON` extremities in common gets no labels, and then no
``"extremities"`` hypothesis (:mod:`czo.initial_maps.hypotheses`).  The labels are guesses:
they make one more hypothesis per edge, which the network chooses or not like the others,
and which is built only where the descriptor maps look wrong on most edges.
Measurements: docs/benchmarks.md, "Extremities as automatic landmarks".
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.sparse.csgraph import dijkstra

from czo.evaluation.quality import QualityProbe, map_quality_at, orientation_score
from czo.geometry.descriptors import landmark_descriptors
from czo.geometry.mesh import Mesh, edge_graph, vertex_components
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.spectral import Basis
from czo.initial_maps.features import (
    DEFAULT_N_LANDMARK_SCALES,
    ShapeFeatures,
    descriptor_coefs,
)
from czo.initial_maps.fmap_solve import fmap_from_features
from czo.maps.convert import p2p_from_fmap

__all__ = [
    "MIN_COMMON",
    "N_REFERENCES",
    "Extremities",
    "find_extremities",
    "assignments",
    "central_shapes",
    "landmark_coefs",
    "with_landmarks",
    "common_roles",
    "near_ties",
    "labelling_costs",
    "roles_from",
]

MIN_COMMON = 3  # labelled extremities two shapes must share for a landmark map
N_REFERENCES = 4  # labelled shapes that label a shape with missing extremities
# Near-tied assignments scored by their maps: more when some extremities are missing, whose
# few distances tell less (SHREC'07 human 18, three of five: the right one ranks 18th).
_MAX_CANDIDATES = (8, 24)
_TIE = (1.5, 0.02)  # an assignment is a near-tie when its cost <= 1.5 best + 0.02


@dataclass(frozen=True, eq=False)
class Extremities:
    """The extremities of one shape.

    Attributes
    ----------
    vertices : ``(p,)`` int64 vertex ids, by decreasing AGD.
    distances : ``(p, p)`` geodesic (edge-graph) distances between them.
    agd : ``(p,)`` their AGD over the median AGD of the shape.
    """

    vertices: np.ndarray
    distances: np.ndarray
    agd: np.ndarray

    @property
    def count(self) -> int:
        return int(self.vertices.size)


def find_extremities(
    mesh: Mesh, *, radius: float = 0.2, n_sources: int = 48, max_count: int = 8, seed: int = 0
) -> Extremities:
    """The local maxima of the average geodesic distance over geodesic discs of ``radius``.

    Parameters
    ----------
    mesh : area-normalised mesh (``radius`` is in units of ``sqrt(area)``).
    radius : a vertex is an extremity when its AGD is above the median and no vertex within
        this edge-graph distance has a larger one (0.2: the width of a hand on a unit-area
        body).
    n_sources : farthest-point samples whose distance fields average into the AGD.
    max_count : keep at most this many, those of largest AGD.
    seed : seed of the farthest-point sampling.

    Returns
    -------
    Extremities
        Only on the mesh's largest connected piece.
    """
    if radius <= 0 or n_sources < 1 or max_count < 1:
        raise ValueError(
            f"radius, n_sources and max_count must be positive, got {radius}, {n_sources}, "
            f"{max_count}"
        )
    comp = vertex_components(mesh)
    main = np.flatnonzero(comp == np.bincount(comp).argmax())
    graph = edge_graph(mesh)
    sources = main[farthest_point_sampling(mesh.vertices[main], n_sources, seed=seed)]
    agd = dijkstra(graph, indices=sources)[:, main].mean(axis=0)
    # Candidates: maxima over the one-ring, then checked over the disc, largest first.
    ring = graph[main][:, main].tocsr()
    ring.data = agd[ring.indices]
    # A tip lies farther from the rest than the median point does.
    median = float(np.median(agd))
    cand = np.flatnonzero((agd >= ring.max(axis=1).toarray().ravel()) & (agd > median))
    cand = cand[np.argsort(-agd[cand], kind="stable")]
    found: list[int] = []
    for start in range(0, cand.size, 64):
        block = main[cand[start : start + 64]]
        near = dijkstra(graph, indices=block, limit=radius)[:, main] <= radius
        for row, c in zip(near, cand[start : start + 64], strict=True):
            if agd[row].max() <= agd[c]:
                found.append(int(c))
        if len(found) >= max_count:
            break
    keep = np.array(found[:max_count], dtype=np.int64)
    vertices = main[keep]
    dist = dijkstra(graph, indices=vertices)[:, vertices] if vertices.size else np.zeros((0, 0))
    return Extremities(vertices, (dist + dist.T) / 2, agd[keep] / median)


def _injections(p: int, q: int) -> np.ndarray:
    """``(N, min(p, q))`` rows: ordered choices of ``min(p, q)`` of ``range(max(p, q))``."""
    return np.array(list(itertools.permutations(range(max(p, q)), min(p, q))), dtype=np.int64)


def assignments(
    ext: Extremities, ref: Extremities, *, agd_weight: float = 1.0
) -> list[tuple[float, np.ndarray, np.ndarray]]:
    """Injective assignments of ``ext``'s extremities to ``ref``'s, best first.

    The cost of matching extremities ``a_t`` of ``ext`` to ``b_t`` of ``ref`` is the mean
    ``|D(a_s, a_t) - D_ref(b_s, b_t)|`` over matched pairs, divided by the mean of those
    ``D_ref``, plus ``agd_weight`` times the mean ``|agd(a_t) - agd_ref(b_t)|``.

    Returns
    -------
    list of ``(cost, a, b)``: ``a`` ``(q,)`` indices into ``ext``, ``b`` ``(q,)`` into ``ref``,
    ``q = min(ext.count, ref.count)``; empty when ``q < 2``.
    """
    p, r = ext.count, ref.count
    q = min(p, r)
    if q < 2:
        return []
    perms = _injections(p, r)
    fixed = np.broadcast_to(np.arange(q), perms.shape)
    a, b = (fixed, perms) if p <= r else (perms, fixed)
    iu = np.triu_indices(q, 1)
    d_a = ext.distances[a[:, iu[0]], a[:, iu[1]]]
    d_b = ref.distances[b[:, iu[0]], b[:, iu[1]]]
    scale = np.maximum(d_b.mean(axis=1), 1e-300)
    cost = np.abs(d_a - d_b).mean(axis=1) / scale
    cost += agd_weight * np.abs(ext.agd[a] - ref.agd[b]).mean(axis=1)
    order = np.argsort(cost, kind="stable")
    return [(float(cost[t]), a[t].copy(), b[t].copy()) for t in order]


def near_ties(
    ranked: list[tuple[float, np.ndarray, np.ndarray]], complete: bool
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The assignments of ``ranked`` (:func:`assignments`) within the near-tie margin of the
    best: at most 8 when ``complete`` (every extremity of the reference matched), else 24."""
    if not ranked:
        return []
    bound = _TIE[0] * ranked[0][0] + _TIE[1]
    cap = _MAX_CANDIDATES[0] if complete else _MAX_CANDIDATES[1]
    return [(a, b) for c, a, b in ranked if c <= bound][:cap]


def central_shapes(extremities: Mapping[int, Extremities]) -> list[int]:
    """The shapes with the most common number of extremities (ties: the larger count), those
    whose extremities match the others' best first (the first is the reference); empty when
    that count is below :data:`MIN_COMMON` or fewer than two shapes have it."""
    counts = {s: e.count for s, e in extremities.items()}
    values = list(counts.values())
    if not values:
        return []
    mode = max(set(values), key=lambda c: (values.count(c), c))
    peers = sorted(s for s, c in counts.items() if c == mode)
    if mode < MIN_COMMON or len(peers) < 2:
        return []
    total = [
        sum(assignments(extremities[s], extremities[t])[0][0] for t in peers if t != s)
        for s in peers
    ]
    return [peers[t] for t in np.argsort(total, kind="stable")]


def landmark_coefs(basis: Basis, features: ShapeFeatures, vertices: np.ndarray) -> np.ndarray:
    """``(k, p * 20)`` coefficients of the wave kernel maps at ``vertices`` on ``features``'
    basis, landmark-major, normalised as :func:`czo.initial_maps.features.shape_features`
    normalises its landmark descriptors (so :func:`with_landmarks` gives its features)."""
    desc = landmark_descriptors(basis, vertices, n_scales=DEFAULT_N_LANDMARK_SCALES)
    return descriptor_coefs(desc, basis, features.basis)


def with_landmarks(features: ShapeFeatures, coefs: np.ndarray, order: np.ndarray) -> ShapeFeatures:
    """``features`` with the landmark coefficients of extremities ``order`` (indices into
    :func:`landmark_coefs`' landmarks) appended, in that order."""
    cols = (
        np.asarray(order)[:, None] * DEFAULT_N_LANDMARK_SCALES
        + np.arange(DEFAULT_N_LANDMARK_SCALES)
    ).ravel()
    return ShapeFeatures(
        features.basis,
        np.hstack([features.coefs, coefs[:, cols]]),
        features.orient_ops,
        features.mult_ops,
    )


def common_roles(roles_i: np.ndarray, roles_j: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(a, b)`` into two shapes' extremities with the same role, in role order.

    ``roles_*`` give each extremity's role (an index of the reference's extremities) or -1.
    """
    shared = np.intersect1d(roles_i[roles_i >= 0], roles_j[roles_j >= 0])
    pos_i = {int(r): t for t, r in enumerate(roles_i)}
    pos_j = {int(r): t for t, r in enumerate(roles_j)}
    a = np.array([pos_i[int(r)] for r in shared], dtype=np.int64)
    b = np.array([pos_j[int(r)] for r in shared], dtype=np.int64)
    return a, b


def labelling_costs(
    features: ShapeFeatures,
    ref_features: ShapeFeatures,
    coefs: np.ndarray,
    ref_coefs: np.ndarray,
    probe: QualityProbe,
    ref_probe: QualityProbe,
    candidates: list[tuple[np.ndarray, np.ndarray]],
    weights: Mapping[str, float],
) -> np.ndarray:
    """``(m,)`` two-measure cost of the landmark map ``S -> S_ref`` of each candidate
    assignment ``(a, b)`` (:func:`near_ties`): extremity ``a[t]`` of ``S`` as ``b[t]`` of
    the reference."""
    rows = features.basis.evecs[probe.points]  # only the probe points' images are measured
    out = np.empty(len(candidates))
    for t, (a, b) in enumerate(candidates):
        f_s = with_landmarks(features, coefs, a)
        f_r = with_landmarks(ref_features, ref_coefs, b)
        fmap = fmap_from_features(f_r, f_s, **weights)  # C: functions of S_ref to S
        images = p2p_from_fmap(fmap, f_r.basis.evecs, rows, n_jobs=1, dtype=np.float32)
        out[t] = float(orientation_score(*map_quality_at(probe, ref_probe, images)[:2]))
    return out


def roles_from(count: int, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``(count,)`` role of each extremity: ``b[t]`` for extremity ``a[t]``, -1 for others."""
    roles = np.full(count, -1, dtype=np.int64)
    roles[a] = b
    return roles
