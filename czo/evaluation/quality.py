"""Ground-truth-free quality of point-wise maps: which maps of a network are likely wrong.

Consistency (bijectivity, cycles) says whether maps agree with each other, not whether they
are right: a collection can be perfectly consistent with the left and right legs swapped on
some shapes.  Between near-isometric shapes a wrong map shows in three intrinsic ways, and
:func:`map_quality` measures them on a map ``T_ij : S_i -> S_j`` (``p2p_ij``, ``(n_i,)``):

* **reversal** -- the fraction of small positively oriented triangles ``(p, q, r)`` of
  ``S_i`` (three per sample point, corners about ``radius`` apart along the surface) whose
  images ``(T p, T q, T r)`` on ``S_j`` are negatively oriented with respect to the normals
  of ``S_j``.  A map is orientation-preserving, so a mirrored map (left <-> right) scores
  about 1 and a mirrored part (one leg) the fraction of the surface it covers; a good map
  scores the fraction of triangles that noise or a tear crumples (a few per cent after
  refinement).
* **descriptor discrepancy** -- the mean absolute difference between the WKS of each probe
  vertex and the WKS of its image (each band scaled to unit mean square on its shape).  It is
  blind to symmetric flips (WKS is intrinsic) but catches maps that send parts to
  non-corresponding parts (an arm onto a leg, a collapsed map).
* **metric distortion** -- the mean ``|d_i(a, b) - d_j(T a, T b)|`` over pairs of sample
  points ``a, b`` of ``S_i`` closer than 0.5 (geodesic distances along mesh edges, units of
  ``sqrt(area)``).  It does not fall when a map gets smoother: parts swapped left/right
  while the rest is not, or parts sent onto other parts, change the distances between them
  whatever the orientation and the descriptors say.  A whole mirror is an isometry and
  leaves it small (the reversal sees it).  The probe holds, per shape and once, the
  distances among its sample points (the triangles' apexes, 300 farthest-point samples) and
  every vertex's nearest sample; an image is snapped to its nearest sample, so a map costs
  ``O(samples^2)`` and no geodesic solve.

All three are measured at the probe's points only (the apexes and corners of its triangles,
about a thousand vertices per shape), so a result that computes maps row by row
(embeddings, Eq. 5) costs one nearest-neighbour search of those rows per edge, whatever the
mesh size: :func:`map_quality_at` takes their images, :func:`map_quality` a dense map.

They are combined into one **score**, an estimate of the map's mean error in units of
``sqrt(area)`` (:func:`score_from_measures`: a log-linear fit of the true error on the
two-measure :func:`orientation_score` and the distortion, with a floor for mirrored maps),
and a map is **flagged** when the score exceeds :data:`FLAG_SCORE`.  The input maps of a
refinement are scored against its result (:func:`input_map_quality`): where the refined map
of an edge is a reference (it and its shapes not flagged, few refined maps flagged), the
input map's estimated error is its distance from the refined map (:func:`map_disagreement`),
which ranks and flags wrong input maps far better than their own measures
(docs/benchmarks.md, "Quality signal").  Per shape, the score
is the median over the maps from and to it, so a shape whose maps are wrong against most
others stands out even when every map agrees with the others (the "consistent but wrong"
case).  Calibration and validation against ground truth (Spearman rank correlation with the
true per-pair error, flag rates, leave-one-dataset-out check): docs/benchmarks.md,
"Quality signal".
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from scipy.sparse.csgraph import dijkstra

from czo.geometry.descriptors import outward_sign, wks
from czo.geometry.mesh import Mesh, edge_graph
from czo.geometry.sampling import farthest_point_sampling
from czo.geometry.spectral import Basis
from czo.maps.result import MapResult
from czo.parallel import iter_in_processes, process_count, runner_for

__all__ = [
    "QualityProbe",
    "QualityReport",
    "FLAG_SCORE",
    "REFERENCE_MAX_FLAGGED",
    "quality_probe",
    "map_quality",
    "map_quality_at",
    "map_disagreement",
    "input_map_quality",
    "score_from_measures",
    "orientation_score",
    "network_map_quality",
    "network_probes",
    "summary_lines",
    "validate_quality",
    "benchmark_quality",
    "quality_table",
]

# A map whose estimated mean error (units of sqrt(area)) exceeds this is flagged: the largest
# threshold (steps of 0.005) that flags 90 % of the calibration pairs with a true error above
# 0.1, each group of pairs weighted equally (issue 12's rule; it flags 1.4 % of those below
# 0.05; docs/benchmarks.md, "Quality signal").
FLAG_SCORE = 0.07
_N_WKS = 50  # WKS bands of the descriptor discrepancy
_RING = (0.7, 1.4)  # corners of the probe triangles lie this many radii from their apex
# The distortion compares sample pairs closer than this on S_i (units of sqrt(area); the mean
# geodesic distance between two points of an area-normalised human or animal is 0.5-0.6).
_DISTORTION_RADIUS = 0.5


@dataclass(frozen=True, eq=False)
class QualityProbe:
    """Per-shape data of :func:`map_quality`.

    Attributes
    ----------
    vertices : ndarray, shape (n, 3)
    normals : ndarray, shape (n, 3)
        Area-weighted unit vertex normals, pointing outward.
    points : ndarray, shape (p,), int64
        Sorted vertex ids at which a map from this shape is measured: the apexes and corners
        of the probe triangles.
    triangles : ndarray, shape (t, 3), int64
        Positively oriented probe triangles ``(p, q, r)`` as positions in ``points``:
        ``(x_q - x_p) x (x_r - x_p)`` points along the normal at ``p``.
    descriptors : ndarray, shape (n, d)
        WKS, each band scaled to unit mean square over the vertices.
    samples : ndarray, shape (s,), int64, or None
        Positions in ``points`` of the distortion samples (the apexes, farthest-point
        samples); ``None`` for a probe without distances (``distances=False``).
    sample_distances : ndarray, shape (s, s), float32, or None
        Geodesic distances between the samples along mesh edges (units of ``sqrt(area)``;
        between disconnected components, the largest finite one).
    nearest_sample : ndarray, shape (n,), int64, or None
        For every vertex, the position in ``samples`` of its nearest sample along edges (the
        sample an image vertex on this shape is snapped to).
    """

    vertices: np.ndarray
    normals: np.ndarray
    points: np.ndarray
    triangles: np.ndarray
    descriptors: np.ndarray
    samples: np.ndarray | None = None
    sample_distances: np.ndarray | None = None
    nearest_sample: np.ndarray | None = None


def _vertex_normals(mesh: Mesh) -> np.ndarray:
    v, f = mesh.vertices, mesh.faces
    fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    vn = np.zeros_like(v)
    for c in range(3):
        np.add.at(vn, f[:, c], fn)
    return vn / np.maximum(np.linalg.norm(vn, axis=1, keepdims=True), 1e-300)


def quality_probe(
    mesh: Mesh,
    basis: Basis,
    *,
    n_points: int = 300,
    radius: float | None = None,
    seed: int = 0,
    distances: bool = True,
) -> QualityProbe:
    """Probe triangles, descriptors and sample distances of one shape.

    Parameters
    ----------
    mesh : consistently wound mesh (outward or inward: normals are taken outward,
        :func:`czo.geometry.descriptors.outward_sign`), area-normalised.
    basis : its eigenbasis (the WKS uses all of it).
    n_points : apexes (farthest-point samples); three triangles each, 120 degrees apart.
    radius : distance from apex to corners along mesh edges (graph distance); default
        three mean edge lengths, at least 0.04 (units of ``sqrt(area)``).
    seed : seed of the farthest-point sampling.
    distances : also the geodesic distances among the apexes and every vertex's nearest
        apex, for the metric distortion (one Dijkstra solve per apex over the whole edge
        graph instead of its neighbourhood; ``False``: the probe measures reversal and
        discrepancy only, as the per-hypothesis cost of the automatic initial maps does).

    Returns
    -------
    QualityProbe
    """
    v = mesh.vertices
    graph = edge_graph(mesh)
    if radius is None:
        radius = max(0.04, 3.0 * float(graph.data.mean()))
    normals = outward_sign(mesh) * _vertex_normals(mesh)
    apex = np.asarray(farthest_point_sampling(v, n_points, seed=seed), dtype=np.int64)
    dist = dijkstra(graph, indices=apex, limit=np.inf if distances else _RING[1] * radius)
    tris = []
    for row, p in zip(dist, apex, strict=True):
        ring = np.flatnonzero((row > _RING[0] * radius) & (row < _RING[1] * radius))
        if ring.size < 3:
            continue
        u = v[ring] - v[p]
        u -= np.outer(u @ normals[p], normals[p])
        e1 = u[0] / max(float(np.linalg.norm(u[0])), 1e-300)
        angle = np.arctan2(u @ np.cross(normals[p], e1), u @ e1)
        corners = [
            ring[np.argmin(np.abs(np.angle(np.exp(1j * (angle - a)))))] for a in (0, 2.1, 4.2)
        ]
        tris += [(p, corners[a], corners[(a + 1) % 3]) for a in range(3)]
    desc = wks(basis, _N_WKS)
    desc = desc / np.maximum(np.sqrt((desc**2).mean(axis=0)), 1e-300)
    tris_v = np.array(tris, dtype=np.int64).reshape(-1, 3)
    points = np.unique(np.concatenate([apex, tris_v.ravel()]))
    probe = QualityProbe(v, normals, points, np.searchsorted(points, tris_v), desc)
    if not distances:
        return probe
    finite = np.isfinite(dist)
    dist[~finite] = dist[finite].max() if finite.any() else 0.0
    return replace(
        probe,
        samples=np.searchsorted(points, apex),
        sample_distances=dist[:, apex].astype(np.float32),
        nearest_sample=np.argmin(dist, axis=0).astype(np.int64),
    )


def map_quality(
    probe_i: QualityProbe, probe_j: QualityProbe, p2p_ij: np.ndarray
) -> tuple[float, float, float]:
    """Reversal, descriptor discrepancy and metric distortion of ``T_ij : S_i -> S_j`` given
    densely.

    Parameters
    ----------
    probe_i, probe_j : :func:`quality_probe` of ``S_i`` and ``S_j``.
    p2p_ij : ``(n_i,)`` int, vertex of ``S_j`` for every vertex of ``S_i``.

    Returns
    -------
    reversal, discrepancy, distortion : as :func:`map_quality_at` of
        ``p2p_ij[probe_i.points]``.
    """
    return map_quality_at(probe_i, probe_j, np.asarray(p2p_ij)[probe_i.points])


def map_quality_at(
    probe_i: QualityProbe, probe_j: QualityProbe, images: np.ndarray
) -> tuple[float, float, float]:
    """Reversal, descriptor discrepancy and metric distortion of ``T_ij : S_i -> S_j`` from
    the probe's images.

    Parameters
    ----------
    probe_i, probe_j : :func:`quality_probe` of ``S_i`` and ``S_j``.
    images : ``(p_i,)`` int, vertex of ``S_j`` for each of ``probe_i.points``
        (``T_ij`` at those vertices).

    Returns
    -------
    reversal : float in [0, 1]
        Fraction of the probe triangles of ``S_i`` whose images are reversed on ``S_j``
        (image triangles of zero area count as half reversed).
    discrepancy : float
        Mean ``|WKS_i(p) - WKS_j(T_ij p)|`` over the probe points and bands.
    distortion : float
        Mean ``|d_i(a, b) - d_j(T_ij a, T_ij b)|`` over the pairs of distinct distortion
        samples ``a, b`` of ``S_i`` closer than 0.5 on ``S_i`` (units of ``sqrt(area)``), each
        image snapped to its nearest sample of ``S_j`` (so ``d_j`` is read from
        ``probe_j.sample_distances``); NaN when either probe has no distances.
    """
    images = np.asarray(images)
    if images.shape != probe_i.points.shape:
        raise ValueError(
            f"images must hold one vertex per probe point, shape {probe_i.points.shape}; "
            f"got {images.shape}"
        )
    tri = images[probe_i.triangles]  # (t, 3) image corners on S_j
    x = probe_j.vertices
    cross = np.cross(x[tri[:, 1]] - x[tri[:, 0]], x[tri[:, 2]] - x[tri[:, 0]])
    side = np.einsum("ij,ij->i", cross, probe_j.normals[tri].sum(axis=1))
    reversal = float(np.mean(np.where(side < 0, 1.0, np.where(side > 0, 0.0, 0.5))))
    desc_i = probe_i.descriptors[probe_i.points]
    discrepancy = float(np.abs(desc_i - probe_j.descriptors[images]).mean())
    return reversal, discrepancy, _distortion(probe_i, probe_j, images)


def _distortion(probe_i: QualityProbe, probe_j: QualityProbe, images: np.ndarray) -> float:
    if probe_i.sample_distances is None or probe_j.sample_distances is None:
        return float("nan")
    snapped = probe_j.nearest_sample[images[probe_i.samples]]
    d_i = probe_i.sample_distances
    d_j = probe_j.sample_distances[np.ix_(snapped, snapped)]
    near = (d_i < _DISTORTION_RADIUS) & ~np.eye(len(snapped), dtype=bool)
    if not near.any():
        return float("nan")
    return float(np.abs(d_i[near] - d_j[near]).mean(dtype=np.float64))


def map_disagreement(probe_j: QualityProbe, images_a: np.ndarray, images_b: np.ndarray) -> float:
    """Mean geodesic distance on ``S_j`` between the images of the same points under two maps
    into ``S_j`` (units of ``sqrt(area)``), each image snapped to its nearest distortion
    sample of ``S_j`` (as in :func:`map_quality_at`; exact distances would need a geodesic
    solve per image).

    Parameters
    ----------
    probe_j : :func:`quality_probe` of ``S_j``, with distances.
    images_a, images_b : ``(p,)`` int, vertices of ``S_j``: the images of the same ``p``
        points under the two maps.

    Returns
    -------
    float, NaN when ``probe_j`` has no distances or ``p = 0``.
    """
    a = np.asarray(images_a)
    b = np.asarray(images_b)
    if a.shape != b.shape or a.ndim != 1:
        raise ValueError(f"images must be two (p,) arrays of one shape: {a.shape}, {b.shape}")
    if probe_j.sample_distances is None or a.size == 0:
        return float("nan")
    near = probe_j.nearest_sample
    return float(probe_j.sample_distances[near[a], near[b]].mean(dtype=np.float64))


# orientation_score = 3 (reversal + 0.02) discrepancy: the scale is the least-squares fit (in
# log error) over candidate and refined maps of FAUST_r test pairs made when it was designed
# (session 3); it was the whole score until the distortion was added.
_SCORE_SCALE = 3.0
_SCORE_REVERSAL_FLOOR = 0.02


def orientation_score(reversal: np.ndarray | float, discrepancy: np.ndarray | float) -> np.ndarray:
    """Two-measure estimate of a map's mean error: ``3 (reversal + 0.02) discrepancy``.

    The per-hypothesis cost of the automatic initial maps (their probes have no distances),
    and the ``quality_score`` of result files written before the distortion was measured.
    A right map has both measures small, a mirrored one a large reversal, a map onto the
    wrong parts a large discrepancy; it underestimates a wrong map that keeps orientation
    and most descriptors (parts partly swapped, a limb turned about its axis).  Arrays
    broadcast.
    """
    rev = np.asarray(reversal, dtype=np.float64)
    return _SCORE_SCALE * (rev + _SCORE_REVERSAL_FLOOR) * np.asarray(discrepancy, dtype=np.float64)


# score = max(a orientation_score^b1 distortion^b2, mirror floor).  (log a, b1, b2) =
# (1.79, 0.43, 1.13): the least-squares fit of log(true mean error) over the test pairs of
# FAUST_r (auto init), TOSCA_r (given and auto init) and SHREC'07 human and fourleg (auto
# init), initial and CZO-iso maps, each of those groups weighted equally;
# leave-one-dataset-out check and validation: docs/benchmarks.md, "Quality signal".
_FIT = (6.0, 0.43, 1.13)
# Mirror floor: a map reversing a fraction r of the probe triangles mirrors about
# (r - noise) / (1 - noise) of the surface (right maps reverse up to 0.3 of them in the data
# above), and a mirrored point lies about 0.25 from its true image (the smallest mean
# distance between a point and its mirror image among the TOSCA_r animals; humans 0.45-0.6).
_MIRROR_NOISE = 0.3
_MIRROR_DISTANCE = 0.25


def score_from_measures(
    reversal: np.ndarray | float,
    discrepancy: np.ndarray | float,
    distortion: np.ndarray | float,
) -> np.ndarray:
    """Estimated mean error of a map (units of ``sqrt(area)``) from its three measures.

    ``max(6.0 o^0.43 d^1.13, 0.25 clip((r - 0.3) / 0.7, 0, 1))`` with ``o`` the
    :func:`orientation_score` ``3 (r + 0.02) q`` of reversal ``r`` and discrepancy ``q``,
    and ``d`` the metric distortion.  The first term is a log-linear fit of the true error
    (docs/benchmarks.md, "Quality signal"): the distortion carries most of it, as it grows
    with every way a map can be wrong except a whole mirror (an isometry); the second, a
    floor for mirrored maps, which reverse most triangles without distorting distances (none
    is in the fitted data: about ``(r - 0.3) / 0.7`` of the surface is mirrored, each point
    about 0.25 from its partner).  Where the distortion is NaN (a probe without distances)
    the score is the :func:`orientation_score`.  Arrays broadcast.
    """
    rev = np.asarray(reversal, dtype=np.float64)
    dist = np.asarray(distortion, dtype=np.float64)
    orient = orientation_score(rev, discrepancy)
    a, b1, b2 = _FIT
    with np.errstate(divide="ignore", invalid="ignore"):
        fitted = a * orient**b1 * np.maximum(dist, 0.0) ** b2
    floor = _MIRROR_DISTANCE * np.clip((rev - _MIRROR_NOISE) / (1 - _MIRROR_NOISE), 0.0, 1.0)
    return np.where(np.isnan(dist), orient, np.maximum(fitted, floor))


@dataclass(frozen=True, eq=False)
class QualityReport:
    """Quality signal of the maps on a network's edges, and of each shape.

    Attributes
    ----------
    edges : ndarray, shape (E, 2), int64
        Row ``(i, j)``: the map ``T_ij : S_i -> S_j`` measured.
    reversal, discrepancy, distortion : ndarray, shape (E,)
        The measures of :func:`map_quality` (distortion NaN in a report read from a result
        file written before it was measured).
    score : ndarray, shape (E,)
        Estimated mean error of each map: :func:`score_from_measures`, or where
        ``disagreement`` is finite, that distance.
    shape_score : ndarray, shape (n,)
        Per shape, the median score of the measured maps from and to it (NaN if none).
    threshold : float
        Maps and shapes with a score above it are flagged.
    disagreement : ndarray, shape (E,), or None
        Input maps scored against a refinement (:func:`input_map_quality`): the distance of
        each map from the refined one where that is a reference, NaN elsewhere; ``None`` for
        maps scored by their own measures only.
    """

    edges: np.ndarray
    reversal: np.ndarray
    discrepancy: np.ndarray
    distortion: np.ndarray
    score: np.ndarray
    shape_score: np.ndarray
    threshold: float = FLAG_SCORE
    disagreement: np.ndarray | None = None

    @property
    def flagged(self) -> np.ndarray:
        """``(E,)`` bool: maps whose estimated error exceeds the threshold."""
        return self.score > self.threshold

    @property
    def shape_flagged(self) -> np.ndarray:
        """``(n,)`` bool: shapes wrong against most others (:func:`flag_shapes`)."""
        return flag_shapes(self.shape_score, self.threshold)

    def worst_edges(self, count: int) -> list[tuple[int, int]]:
        """Up to ``count`` flagged edges, highest score first."""
        order = np.argsort(-self.score, kind="stable")
        return [tuple(int(v) for v in self.edges[t]) for t in order[:count] if self.flagged[t]]

    def with_shape_added(self) -> QualityReport:
        """The same report for a collection with one more shape (last), which it did not
        measure: its shape score is NaN (``czo add``)."""
        return replace(self, shape_score=np.append(self.shape_score, np.nan))

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The report as the ``quality_*`` arrays of a result file (docs/results.md)."""
        return {
            "quality_edges": np.asarray(self.edges, dtype=np.int64).reshape(-1, 2),
            "quality_reversal": np.asarray(self.reversal, dtype=np.float64),
            "quality_discrepancy": np.asarray(self.discrepancy, dtype=np.float64),
            "quality_distortion": np.asarray(self.distortion, dtype=np.float64),
            "quality_score": np.asarray(self.score, dtype=np.float64),
            "quality_shape_score": np.asarray(self.shape_score, dtype=np.float64),
            "quality_threshold": np.array(self.threshold, dtype=np.float64),
        } | (
            {}
            if self.disagreement is None
            else {"quality_disagreement": np.asarray(self.disagreement, dtype=np.float64)}
        )

    @classmethod
    def from_arrays(cls, arrays) -> QualityReport:
        """Inverse of :meth:`to_arrays` (any mapping with those keys).

        ``quality_distortion`` may be missing (files written before the metric distortion
        was measured): it reads as NaN for every edge, and the stored ``quality_score`` (the
        two-measure :func:`orientation_score` of those versions) and threshold are kept as
        written, so the flags of an old file do not change when it is read.
        """
        edges = np.asarray(arrays["quality_edges"], dtype=np.int64).reshape(-1, 2)
        if "quality_distortion" in arrays:
            distortion = np.asarray(arrays["quality_distortion"], dtype=np.float64)
        else:
            distortion = np.full(len(edges), np.nan)
        return cls(
            edges=edges,
            reversal=np.asarray(arrays["quality_reversal"], dtype=np.float64),
            discrepancy=np.asarray(arrays["quality_discrepancy"], dtype=np.float64),
            distortion=distortion,
            score=np.asarray(arrays["quality_score"], dtype=np.float64),
            shape_score=np.asarray(arrays["quality_shape_score"], dtype=np.float64),
            threshold=float(arrays["quality_threshold"]),
            disagreement=(
                np.asarray(arrays["quality_disagreement"], dtype=np.float64)
                if "quality_disagreement" in arrays
                else None
            ),
        )


def _measure(
    result: MapResult, probe_i: QualityProbe, probe_j: QualityProbe, i: int, j: int, n_jobs
) -> tuple[float, float, float]:
    images = result.p2p(i, j, vertices=probe_i.points, n_jobs=n_jobs)
    return map_quality_at(probe_i, probe_j, images)


def network_map_quality(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    edges: Sequence[tuple[int, int]],
    result: MapResult,
    *,
    probes: Sequence[QualityProbe] | None = None,
    threshold: float = FLAG_SCORE,
    executor: Executor | Any | None = None,
    n_jobs: int | None = None,
) -> QualityReport:
    """Quality of the maps ``p2p(i, j)`` on ``edges``, per edge and per shape.

    Parameters
    ----------
    meshes, bases : the ``n`` area-normalised shapes and their eigenbases.
    edges : directed ``(i, j)`` pairs whose maps are measured.
    result : the maps (:class:`czo.maps.result.MapResult`, e.g. the input maps as
        :class:`~czo.maps.result.InputMaps`); ``T_ij`` is asked for at the probe points of
        ``S_i`` only, once per edge.
    probes : per shape :func:`quality_probe` (computed when ``None``).
    threshold : flag maps and shapes whose score exceeds it.
    executor : where the probes run, one task per shape (:func:`czo.parallel.runner_for`).
    n_jobs : threads of each nearest-neighbour search of ``result``.

    Returns
    -------
    QualityReport
    """
    edges = [(int(i), int(j)) for i, j in edges]
    if probes is None:
        probes = _edge_probes(meshes, bases, edges, executor)
    measures = np.array(
        [_measure(result, probes[i], probes[j], i, j, n_jobs) for i, j in edges],
        dtype=np.float64,
    ).reshape(-1, 3)
    score = score_from_measures(measures[:, 0], measures[:, 1], measures[:, 2])
    return QualityReport(
        edges=np.array(edges, dtype=np.int64).reshape(-1, 2),
        reversal=measures[:, 0],
        discrepancy=measures[:, 1],
        distortion=measures[:, 2],
        score=score,
        shape_score=_shape_scores(edges, score, len(meshes)),
        threshold=threshold,
    )


def _edge_probes(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    edges: Sequence[tuple[int, int]],
    executor: Executor | Any | None,
) -> list[QualityProbe | None]:
    """Per shape its :func:`quality_probe` if an edge touches it, else ``None``."""
    used = sorted({s for e in edges for s in e})
    by_shape = dict(zip(used, network_probes(meshes, bases, used, executor), strict=True))
    return [by_shape.get(s) for s in range(len(meshes))]


def _too_many_flagged(flagged: np.ndarray) -> bool:
    """Whether the refined maps ``flagged (E,)`` are no reference at all (none, or more than
    :data:`REFERENCE_MAX_FLAGGED` of them flagged): :func:`input_map_quality`."""
    return not len(flagged) or float(np.mean(flagged)) > REFERENCE_MAX_FLAGGED


SHAPE_OUTLIER_RATIO = 2.5
"""A shape whose median map score is this many times the collection's median shape score
(and above half the threshold) is flagged even below the threshold (:func:`flag_shapes`).
On right refinements (FAUST_r whole and in 20-shape subsets, default and longer schedules;
the classes of TOSCA_r) the largest shape score was 1.1-2.3 times the median; a 20-shape
FAUST_r subset (``--subset 20:4``) with one shape wrong against all 19 others (true error
0.148, its maps scored 0.051-0.077) had 3.1 (docs/benchmarks.md, "Session 18: 20-shape
subsets of FAUST_r")."""


def flag_shapes(shape_score: np.ndarray, threshold: float = FLAG_SCORE) -> np.ndarray:
    """``(n,)`` bool: shapes wrong against most others.

    A shape is flagged when its score ``shape_score[s]`` (the median estimated error of its
    maps, NaN for a shape without measured maps) is above ``threshold``, or when it is an
    outlier of its collection: above :data:`SHAPE_OUTLIER_RATIO` times the median shape
    score and above ``threshold / 2``.  The second rule catches one shape whose maps all
    look worse than the others' while staying below the threshold, which is what a shape
    mapped wrong to every other one can look like when its maps keep orientation and most
    distances.
    """
    raw = np.asarray(shape_score, dtype=np.float64)
    measured = np.isfinite(raw)
    sc = np.where(measured, raw, 0.0)
    if not measured.any():
        return np.zeros(len(sc), dtype=bool)
    typical = float(np.median(sc[measured]))
    outlier = (sc > SHAPE_OUTLIER_RATIO * typical) & (sc > 0.5 * threshold)
    return (sc > threshold) | outlier


def _shape_scores(edges: Sequence[tuple[int, int]], score: np.ndarray, n: int) -> np.ndarray:
    """``(n,)``: per shape the median score of the edges from and to it (NaN if none)."""
    per_shape: list[list[float]] = [[] for _ in range(n)]
    for (i, j), sc in zip(edges, score, strict=True):
        per_shape[int(i)].append(float(sc))
        per_shape[int(j)].append(float(sc))
    return np.array([np.median(v) if v else np.nan for v in per_shape])


REFERENCE_MAX_FLAGGED = 0.25
"""Largest fraction of flagged refined maps for which :func:`input_map_quality` takes the
refined maps as a reference.  Where many are flagged, the unflagged ones are no safer: on
SHREC'07 human (256 of 380 refined maps flagged) 60 of the 124 unflagged ones were wrong,
and scoring the input maps against them flagged 11 of the 33 right ones (their own measures:
4).  Not fitted: the refinements measured flag 0-8 % (FAUST_r, the classes of TOSCA_r) or
67-98 % (SHREC'07) of their maps (docs/benchmarks.md, "Quality signal")."""


def _references(
    edges: Sequence[tuple[int, int]], score: np.ndarray, n: int, threshold: float
) -> np.ndarray:
    """``(E,)`` bool: the refined maps (scores ``score`` on ``edges``) that
    :func:`input_map_quality` takes as references: not flagged, neither shape flagged
    (:func:`flag_shapes` of the median over its edges), and at most
    :data:`REFERENCE_MAX_FLAGGED` of them flagged."""
    score = np.asarray(score, dtype=np.float64)
    flagged = score > threshold
    if _too_many_flagged(flagged):
        return np.zeros(len(score), dtype=bool)
    bad_shape = flag_shapes(_shape_scores(edges, score, n), threshold)
    return ~flagged & ~np.array([bad_shape[i] or bad_shape[j] for i, j in edges], dtype=bool)


def _disagreements(
    inputs: MapResult,
    refined: MapResult,
    probes: Sequence[QualityProbe | None],
    edges: Sequence[tuple[int, int]],
    measured: np.ndarray,
    n_jobs: int | None,
) -> np.ndarray:
    """``(E,)``: :func:`map_disagreement` of the two maps on the ``measured`` edges at the
    distortion samples of the source's probe, NaN elsewhere."""
    out = np.full(len(edges), np.nan)
    for t in np.flatnonzero(measured):
        i, j = (int(v) for v in edges[t])
        at = probes[i].points[probes[i].samples]
        a = inputs.p2p(i, j, vertices=at, n_jobs=n_jobs)
        b = refined.p2p(i, j, vertices=at, n_jobs=n_jobs)
        out[t] = map_disagreement(probes[j], a, b)
    return out


def input_map_quality(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    inputs: MapResult,
    refined: MapResult,
    refined_report: QualityReport,
    *,
    probes: Sequence[QualityProbe] | None = None,
    executor: Executor | Any | None = None,
    n_jobs: int | None = None,
) -> QualityReport:
    """Quality of the input maps of a refinement, scored against its result.

    Where the refined map of an edge is a reference, the input map's estimated error is its
    distance from the refined map (:func:`map_disagreement` at the distortion samples of the
    source); elsewhere it is the input map's own score (:func:`network_map_quality`).  A
    refined map is a reference when ``refined_report`` flags neither it nor its two shapes,
    and flags at most :data:`REFERENCE_MAX_FLAGGED` of the maps.  A right refined map is a
    far better reference than a map's own measures: on FAUST_r's automatic maps the distance
    ranks the true errors with Spearman 0.92 (own measures 0.88) and flags all 45 input maps
    above 0.1 and none of the 217 below 0.05 (own: 33 and 0; docs/benchmarks.md, "Quality
    signal").  Where a refined map is wrong but not flagged, the distance says how far the
    refinement moved the input map, not whether either is right.

    Parameters
    ----------
    meshes, bases : the ``n`` area-normalised shapes and their eigenbases.
    inputs : the input maps (e.g. :class:`~czo.maps.result.InputMaps` of the network).
    refined : the refinement's maps.
    refined_report : :func:`network_map_quality` of ``refined``; its edges are measured.
    probes : per shape :func:`quality_probe` (computed when ``None``).
    executor, n_jobs : as in :func:`network_map_quality`.

    Returns
    -------
    QualityReport
        With ``disagreement`` set; its threshold is the refined report's.
    """
    edges = [(int(i), int(j)) for i, j in refined_report.edges]
    if probes is None:
        probes = _edge_probes(meshes, bases, edges, executor)
    own = network_map_quality(
        meshes,
        bases,
        edges,
        inputs,
        probes=probes,
        threshold=refined_report.threshold,
        n_jobs=n_jobs,
    )
    refs = _references(edges, refined_report.score, len(meshes), refined_report.threshold)
    dis = _disagreements(inputs, refined, probes, edges, refs, n_jobs)
    score = np.where(np.isnan(dis), own.score, dis)
    return replace(
        own,
        score=score,
        shape_score=_shape_scores(edges, score, len(meshes)),
        disagreement=dis,
    )


def summary_lines(
    before: QualityReport,
    after: QualityReport,
    names: Sequence[str],
    result_path: str | os.PathLike,
    *,
    max_listed: int = 5,
) -> list[str]:
    """Lines of the ``czo sync`` summary about likely wrong maps.

    Parameters
    ----------
    before, after : reports of the input and the refined maps on the same edges.
    names : shape names.
    result_path : the result file, for the ``czo show`` hint.
    max_listed : at most this many shapes and maps are named.

    Returns
    -------
    list of str, without newlines.
    """
    n_edges = len(after.edges)
    lines = [
        f"{'likely wrong maps':24s}{int(before.flagged.sum()):>9d}{int(after.flagged.sum()):>9d}"
        f"   (of {n_edges}; estimated error > {after.threshold:.2f}: reversed orientation, "
        "mismatched descriptors or distorted distances)"
    ]
    if before.disagreement is not None:
        n_ref = int(np.isfinite(before.disagreement).sum())
        if n_ref:
            lines.append(
                f"  input maps: on {n_ref} of {n_edges} edges, where the refined map looks "
                "right, the estimated error is the input map's distance from it"
            )
        elif n_edges and _too_many_flagged(after.flagged):
            lines.append(
                f"  input maps: scored by their own measures (over "
                f"{REFERENCE_MAX_FLAGGED:.0%} of the refined maps are flagged: no reference)"
            )
    # Once: each access of shape_flagged takes the median over the shapes.
    shape_flagged = after.shape_flagged
    if not after.flagged.any() and not shape_flagged.any():
        if n_edges:
            t = int(np.argmax(after.score))
            i, j = after.edges[t]
            lines.append(
                f"quality: no refined map looks wrong (largest estimated error "
                f"{after.score[t]:.3f}, {names[i]} -> {names[j]})"
            )
        return lines
    shapes = [int(s) for s in np.argsort(-np.nan_to_num(after.shape_score)) if shape_flagged[s]]
    if after.flagged.any():
        lines.append(
            f"warning: {int(after.flagged.sum())} of {n_edges} refined maps are likely wrong, "
            "however consistent the network is (consistency does not prove correctness)"
        )
    else:
        lines.append(
            f"warning: {len(shapes)} shape(s) look wrong against most others: their maps score "
            "well above the collection's, though none is above the threshold (consistency "
            "does not prove correctness)"
        )
    if shapes:
        listed = ", ".join(f"{names[s]} ({after.shape_score[s]:.2f})" for s in shapes[:max_listed])
        more = f" and {len(shapes) - max_listed} more" if len(shapes) > max_listed else ""
        lines.append(f"  shapes wrong against most others (median estimated error): {listed}{more}")
    worst = after.worst_edges(max_listed)
    if not worst:  # only outlier shapes flagged: the highest-scored map of the first one
        touching = [t for t, (i, j) in enumerate(after.edges.tolist()) if shapes[0] in (i, j)]
        worst = [tuple(after.edges[max(touching, key=lambda t: after.score[t])].tolist())]
    score = dict(zip(map(tuple, after.edges.tolist()), after.score, strict=True))
    lines.append(
        "  worst maps: "
        + ", ".join(f"{names[i]} -> {names[j]} ({score[(i, j)]:.2f})" for i, j in worst)
    )
    i, j = worst[0]
    lines.append(
        f"  look at them (czo show {result_path} {names[i]} {names[j]} --png FILE); if they are "
        "wrong, give 3-5 landmarks per shape (--landmarks DIR), at least on the shapes named "
        "(with --auto the shapes without a landmark file keep automatic maps)"
    )
    return lines


def validate_quality(
    score: np.ndarray, true_error: np.ndarray, threshold: float = FLAG_SCORE
) -> dict:
    """How well estimated errors ``score (P,)`` match true per-pair errors ``true_error (P,)``.

    Returns
    -------
    dict with ``spearman`` (rank correlation; NaN for fewer than 3 pairs or a constant
    input), ``n_pairs``, ``n_wrong`` / ``flagged_wrong`` (pairs with true error > 0.1 and how
    many of them are flagged), ``n_right`` / ``flagged_right`` (true error < 0.05), and
    ``n_flagged``.
    """
    from scipy.stats import spearmanr

    score = np.asarray(score, dtype=np.float64)
    err = np.asarray(true_error, dtype=np.float64)
    flagged = score > threshold
    wrong, right = err > 0.1, err < 0.05
    if len(err) >= 3 and np.ptp(err) > 0 and np.ptp(score) > 0:
        rho = float(spearmanr(score, err)[0])
    else:
        rho = float("nan")
    return {
        "spearman": rho,
        "n_pairs": int(len(err)),
        "n_wrong": int(wrong.sum()),
        "flagged_wrong": int((flagged & wrong).sum()),
        "n_right": int(right.sum()),
        "flagged_right": int((flagged & right).sum()),
        "n_flagged": int(flagged.sum()),
    }


PROBE_PROCESS_MIN = 20_000
"""Least number of vertices, over the shapes probed, for which :func:`network_probes`
(default executor) runs in worker processes: a worker takes about a second to start, a
probe about 0.35 s per 5000 vertices."""


def network_probes(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    shapes: Sequence[int],
    executor: Executor | Any | None = None,
) -> list[QualityProbe]:
    """:func:`quality_probe` of the given shapes (default settings), one task per shape
    (:func:`czo.parallel.runner_for`: an executor, a Dask client).  With the default
    executor or a thread pool, in as many worker processes as its threads
    (:func:`czo.parallel.iter_in_processes`, :func:`czo.parallel.process_count`) when the
    shapes have at least :data:`PROBE_PROCESS_MIN` vertices in all, else in the threads:
    the probe's Dijkstra solves and loops hold the GIL (8 FAUST_r shapes: 2.9-3.05 s on
    one thread, 2.65-2.96 s on two, 1.68 s in two processes)."""
    shapes = list(shapes)
    workers = process_count(executor, len(shapes))
    if workers and sum(meshes[s].n_vertices for s in shapes) >= PROBE_PROCESS_MIN:
        args = [(meshes[s], bases[s]) for s in shapes]
        return list(iter_in_processes(quality_probe, args, workers))
    with runner_for(executor) as run:
        return run.gather([run.submit(quality_probe, meshes[s], bases[s]) for s in shapes])


def benchmark_quality(
    meshes: Sequence[Mesh],
    bases: Sequence[Basis],
    results: Mapping[str, MapResult],
    errors: Mapping[str, Sequence[tuple[tuple[int, int], np.ndarray]]],
    *,
    executor: Executor | Any | None = None,
    n_jobs: int | None = None,
) -> dict[str, dict]:
    """The quality signal of every method's maps on the test pairs, against the truth.

    Parameters
    ----------
    meshes, bases : the collection's shapes and eigenbases.
    results : method name -> result (:class:`czo.maps.result.MapResult`); ``T_ij`` of
        every evaluated pair is measured at the probe points of ``S_i``.
    errors : method name -> ``((i, j), e)`` per evaluated pair, ``e`` the true errors of its
        ground-truth points (:attr:`czo.evaluation.evaluate.Evaluation.errors`).
    executor : where the probes run (one task per shape).
    n_jobs : threads of each nearest-neighbour search of an embedding result.

    Returns
    -------
    method name -> :func:`validate_quality` of the pairs' scores against their mean true
    errors, with the lists ``pairs``, ``pair_scores``, ``pair_measures`` (reversal,
    discrepancy and distortion of each pair) and ``pair_errors`` added.  With
    ``results["initial"]`` (the input maps), also ``"initial vs M"`` for every other method
    ``M``: the input maps scored against ``M``'s as :func:`input_map_quality` does (the
    references chosen from ``M``'s scores on the pairs), with ``pair_disagreements``
    (``None`` where ``M``'s map is no reference).
    """
    probes = _edge_probes(meshes, bases, [e for per in errors.values() for e, _ in per], executor)
    out = {}
    for m, per in errors.items():
        if not per:
            continue
        measures = np.array(
            [_measure(results[m], probes[i], probes[j], i, j, n_jobs) for (i, j), _ in per]
        ).reshape(-1, 3)
        score = score_from_measures(measures[:, 0], measures[:, 1], measures[:, 2])
        err = np.array([float(np.mean(e)) for _, e in per])
        out[m] = {
            **validate_quality(score, err),
            "pairs": [[int(i), int(j)] for (i, j), _ in per],
            "pair_scores": score.tolist(),
            "pair_measures": measures.tolist(),
            "pair_errors": err.tolist(),
        }
    if "initial" in out:
        base = out["initial"]
        pairs = [tuple(p) for p in base["pairs"]]
        for m in [m for m in out if m != "initial"]:
            if [tuple(p) for p in out[m]["pairs"]] != pairs:
                continue
            refs = _references(pairs, out[m]["pair_scores"], len(meshes), FLAG_SCORE)
            dis = _disagreements(results["initial"], results[m], probes, pairs, refs, n_jobs)
            score = np.where(np.isnan(dis), base["pair_scores"], dis)
            out[f"initial vs {m}"] = {
                **base,
                **validate_quality(score, np.array(base["pair_errors"])),
                "pair_scores": score.tolist(),
                "pair_disagreements": [None if np.isnan(v) else float(v) for v in dis],
            }
    return out


def quality_table(report: dict) -> list[str]:
    """Markdown lines validating the quality signal in a :mod:`czo.evaluation.benchmark`
    report: pooled over its collections, per method (empty without ground truth)."""
    pooled: dict[str, tuple[list[float], list[float]]] = {}
    for data in report["collections"].values():
        for m, q in data.get("quality", {}).items():
            scores, errs = pooled.setdefault(m, ([], []))
            scores += q["pair_scores"]
            errs += q["pair_errors"]
    if not pooled:
        return []
    lines = [
        "",
        f"Quality signal (estimated error, flagged above {FLAG_SCORE}) against the true "
        "per-pair error:",
        "",
        "| method | Spearman | pairs | error > 0.1 | flagged | error < 0.05 | flagged |",
        "|---|---|---|---|---|---|---|",
    ]
    for m, (scores, errs) in pooled.items():
        v = validate_quality(np.array(scores), np.array(errs))
        lines.append(
            f"| {m} | {v['spearman']:.2f} | {v['n_pairs']} | {v['n_wrong']} | "
            f"{v['flagged_wrong']} | {v['n_right']} | {v['flagged_right']} |"
        )
    return lines
