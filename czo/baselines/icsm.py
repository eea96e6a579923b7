"""ICSM [NBCW*11], functional-map version [OBSCS*12]: re-route inconsistent maps.

At a fixed ``k``:

1. every edge map ``p2p_ij`` is encoded as ``C_ji`` (Eq. 1, least squares on the samples);
2. consistency voting (:func:`czo.sync.voting.voting_weights`): the LP of [NBCW*11] over the
   3-cycle costs ``||C_ca C_bc C_ab - I||_F`` gives every edge a distance ``d``, returned as
   ``omega = exp(-d^2 / (2 sigma^2))`` with one global ``sigma``.  The edge length used here
   is ``l = sqrt(-2 log omega) = d / sigma``: the LP distance up to a common factor, which
   leaves every shortest path unchanged;
3. for each edge ``(i, j)`` the most consistent path ``i = v_0 -> v_1 -> ... -> v_L = j``
   (``L >= 1``, directed edges of the network) minimises the summed lengths (Dijkstra),
   with a tiny per-hop cost so that among equally consistent paths the one with fewer maps
   wins.  An edge that is its own best path keeps its own functional map; otherwise
   ``C_ji = C_{v_1 v_0} C_{v_2 v_1} ... C_{v_L v_{L-1}}``, the composition along the path.
   With ``min_weight`` set, only edges whose weight ``omega`` is below it are re-routed;
4. ``p2p_ij`` is read back from ``C_ji`` by Eq. (2) on all vertices, per edge (so kept edges
   are also projected onto the ``k``-dimensional functional space).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from czo.baselines.common import EdgeMapsResult, edge_maps_from_fmaps, encode_edges
from czo.geometry.shape import Shape
from czo.maps.network import MapNetwork, check_fit_inputs
from czo.sync.voting import voting_weights
from czo.timing import Stopwatch

__all__ = ["ICSM", "ICSMResult", "most_consistent_paths"]

# Per-hop cost added to the voting lengths (which are O(1)): a tie-breaker only.  It also
# keeps every length > 0, which csgraph needs (stored zeros would be read as no edge).
_HOP = 1e-6
# omega underflows to 0 for far outliers; clipping keeps their length finite (~37).
_OMEGA_MIN = 1e-300


@dataclass(eq=False)
class ICSMResult(EdgeMapsResult):
    """:class:`EdgeMapsResult` of :class:`ICSM`, with what the re-routing chose.

    Attributes
    ----------
    paths : ``{(i, j): [i, v_1, ..., j]}``, the path of edges each ``p2p_ij`` was read from
        (``[i, j]``: the edge kept its own map).
    weights : ``{(i, j): omega}``, the voting weight of the point-wise edge ``(i, j)``.
    """

    paths: dict[tuple[int, int], list[int]] = field(default_factory=dict)
    weights: dict[tuple[int, int], float] = field(default_factory=dict)


def most_consistent_paths(
    lengths: dict[tuple[int, int], float], n_shapes: int
) -> dict[tuple[int, int], list[int]]:
    """Shortest directed path ``[i, ..., j]`` for every edge ``(i, j)`` of ``lengths``.

    Parameters
    ----------
    lengths : ``{(i, j): l_ij >= 0}`` for the directed edges ``S_i -> S_j``.
    n_shapes : number of shapes.

    Returns
    -------
    ``{(i, j): [i, v_1, ..., j]}``; a path has at least one edge (it may be ``[i, j]``).
    """
    edges = sorted(lengths)
    rows, cols = zip(*edges, strict=True)
    vals = [lengths[e] + _HOP for e in edges]
    graph = sp.csr_matrix((vals, (rows, cols)), shape=(n_shapes, n_shapes))
    sources = sorted(set(rows))
    _, pred = dijkstra(graph, directed=True, indices=sources, return_predecessors=True)
    row_of = {s: t for t, s in enumerate(sources)}
    paths = {}
    for i, j in edges:
        p = pred[row_of[i]]
        nodes = [j]
        while nodes[-1] != i:
            nodes.append(int(p[nodes[-1]]))
        paths[(i, j)] = nodes[::-1]
    return paths


class ICSM:
    """ICSM [Nguyen, Ben-Chen, Welnicka, Ye, Guibas 2011] on functional maps at fixed ``k``.

    See the module docstring for the exact steps.

    Parameters
    ----------
    k : fixed spectral dimension (default 30, as for :class:`FunctionalMapNetwork`; the
        paper does not state ICSM's ``k``).
    min_weight : re-route only edges with voting weight ``omega < min_weight``; ``None``
        (default, as in [NBCW*11]) gives every edge its most consistent path, which for a
        consistent edge is the edge itself.
    max_cycles_per_edge : 3-cycles sampled per edge for the voting (``None``: all).
    seed : seed of the cycle sampling.
    executor : a :class:`concurrent.futures.Executor` for the per-edge conversions.
    """

    def __init__(
        self,
        *,
        k: int = 30,
        min_weight: float | None = None,
        max_cycles_per_edge: int | None = 50,
        seed: int = 0,
        executor: Executor | None = None,
    ) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if min_weight is not None and not 0 < min_weight <= 1:
            raise ValueError(f"min_weight must be in (0, 1] or None, got {min_weight}")
        self.k, self.min_weight = k, min_weight
        self.max_cycles_per_edge, self.seed = max_cycles_per_edge, seed
        self.executor = executor

    def get_params(self) -> dict:
        return {
            "k": self.k,
            "min_weight": self.min_weight,
            "max_cycles_per_edge": self.max_cycles_per_edge,
            "seed": self.seed,
        }

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> EdgeMapsResult:
        """Re-route inconsistent maps of ``network``; dense maps on its edges.

        Parameters
        ----------
        shapes : the ``n`` shapes, bases with at least ``k`` eigenpairs.
        network : maps ``{(i, j): p2p_ij}``, int ``(n_i,)``, ``S_i -> S_j``.

        Returns
        -------
        ICSMResult
            Dense ``p2p_ij`` on every edge, the path each was read from and the voting
            weights; stages ``"encode"``, ``"voting"``, ``"paths"``, ``"convert"``.
        """
        check_fit_inputs(shapes, network, self.k, "ICSM", "k")
        watch = Stopwatch()
        fmaps = encode_edges(shapes, network, self.k)
        watch.lap("encode")
        omega = voting_weights(fmaps, max_cycles_per_edge=self.max_cycles_per_edge, seed=self.seed)
        watch.lap("voting")
        # The point-wise edge (i, j) is encoded as the functional map (j, i).
        weight = {(i, j): omega[(j, i)] for (i, j) in network.edges}
        lengths = {e: float(np.sqrt(-2.0 * np.log(max(w, _OMEGA_MIN)))) for e, w in weight.items()}
        best = most_consistent_paths(lengths, network.n_shapes)
        paths, routed = {}, {}
        for (i, j), nodes in best.items():
            if self.min_weight is not None and weight[(i, j)] >= self.min_weight:
                nodes = [i, j]
            paths[(i, j)] = nodes
            C = fmaps[(nodes[1], nodes[0])]
            for s, t in zip(nodes[1:-1], nodes[2:], strict=True):
                C = C @ fmaps[(t, s)]
            routed[(j, i)] = C
        watch.lap("paths")
        maps = edge_maps_from_fmaps(shapes, routed, network.edges, self.executor)
        watch.lap("convert")
        return ICSMResult(
            names=list(network.names),
            maps=maps,
            seconds=watch.seconds,
            params=self.get_params(),
            n_vertices=tuple(int(n) for n in network.n_vertices),
            paths=paths,
            weights=weight,
        )
