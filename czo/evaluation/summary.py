"""Ground-truth-free consistency of a map network: bijectivity and 3-cycle errors on its
edges, the numbers of the ``czo sync`` summary, measured by
:func:`czo.evaluation.evaluate.evaluate` on a seeded subset of vertices per shape."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from czo.evaluation.evaluate import evaluate
from czo.geometry.mesh import Mesh
from czo.maps.result import MapResult
from czo.sync.voting import three_cycles

__all__ = ["CachedMaps", "network_consistency", "SUMMARY_VERTICES"]

_MAX_CYCLES = 20  # 3-cycles evaluated by the summary
SUMMARY_VERTICES = 2000  # vertices per shape the summary evaluates (seeded subset)


class CachedMaps:
    """``maps(i, j)``: the dense map ``S_i -> S_j`` of a result, computed once per pair.

    A CZO map costs a nearest-neighbour search over the embeddings, so callers that ask for
    the same dense map several times share one cache.
    """

    def __init__(self, result: MapResult, n_jobs: int | None = None) -> None:
        self.result, self.n_jobs, self.cache = result, n_jobs, {}

    def __call__(self, i: int, j: int) -> np.ndarray:
        if (i, j) not in self.cache:
            self.cache[(i, j)] = self.result.p2p(i, j, n_jobs=self.n_jobs)
        return self.cache[(i, j)]


def network_consistency(
    results: Mapping[str, MapResult],
    meshes: Sequence[Mesh],
    edges: Sequence[tuple[int, int]],
    *,
    max_cycles: int = _MAX_CYCLES,
    max_vertices: int | None = SUMMARY_VERTICES,
    seed: int = 0,
    n_jobs: int | None = None,
) -> dict[str, dict[str, float | int]]:
    """Mean bijectivity and 3-cycle errors of each result's maps on a network's edges.

    Parameters
    ----------
    results : label -> result (e.g. the input maps as
        :class:`~czo.maps.result.InputMaps` and the refined result).
    meshes : the shapes (area-normalised, so errors are in units of ``sqrt(area)``).
    edges : directed edges ``(i, j)``; bijectivity is measured on pairs with both
        directions, 3-cycle consistency on up to ``max_cycles`` directed cycles
        ``a -> b -> c -> a`` of edges (a seeded sample).
    max_vertices : vertices per shape evaluated (a seeded subset, exact per-vertex errors;
        ``None``: all).
    seed : seed of the cycle sample and of the vertex subset.
    n_jobs : threads of each nearest-neighbour search.

    Returns
    -------
    Per label ``{"bijectivity", "n_pairs", "cycle", "n_cycles"}``; a mean is NaN when there
    is nothing to measure.
    """
    edge_set = set(edges)
    pairs = sorted((i, j) for i, j in edge_set if i < j and (j, i) in edge_set)
    cycles = three_cycles(sorted(edge_set))
    if len(cycles) > max_cycles:
        pick = np.random.default_rng(seed).choice(len(cycles), max_cycles, replace=False)
        cycles = cycles[np.sort(pick)]
    cycle_list = [tuple(int(v) for v in c) for c in cycles]
    evals = evaluate(
        results,
        meshes,
        pairs,
        cycles=cycle_list,
        max_vertices=max_vertices,
        seed=seed,
        n_jobs=n_jobs,
    )
    nan = float("nan")
    return {
        label: {
            "bijectivity": nan if ev.mean_bijectivity is None else ev.mean_bijectivity,
            "n_pairs": len(pairs),
            "cycle": nan if ev.mean_cycle is None else ev.mean_cycle,
            "n_cycles": len(cycle_list),
        }
        for label, ev in evals.items()
    }
