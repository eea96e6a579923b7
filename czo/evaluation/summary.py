"""Ground-truth-free consistency of a map network: bijectivity and 3-cycle errors on its
edges, the numbers of the ``czo sync`` summary."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from czo.baselines import EdgeMapsResult
from czo.evaluation.metrics import bijectivity_error, cycle_error
from czo.geometry.mesh import Mesh
from czo.sync.consistent import CZOResult
from czo.sync.voting import three_cycles

_MAX_CYCLES = 20  # 3-cycles evaluated by the summary


class CachedMaps:
    """``maps(i, j)``: the dense map ``S_i -> S_j`` of a result, computed once per pair.

    A CZO map costs a nearest-neighbour search over the embeddings, so the summary, the
    metrics and the exports share one cache.
    """

    def __init__(self, result: CZOResult | EdgeMapsResult, n_jobs: int | None = None) -> None:
        self.result, self.n_jobs, self.cache = result, n_jobs, {}

    def __call__(self, i: int, j: int) -> np.ndarray:
        if (i, j) not in self.cache:
            r = self.result
            self.cache[(i, j)] = (
                r.p2p(i, j, n_jobs=self.n_jobs) if isinstance(r, CZOResult) else r.p2p(i, j)
            )
        return self.cache[(i, j)]


def network_quality(
    meshes: Sequence[Mesh],
    edges: Sequence[tuple[int, int]],
    p2p: Callable[[int, int], np.ndarray],
    *,
    max_cycles: int = _MAX_CYCLES,
    seed: int = 0,
) -> dict[str, float | int]:
    """Mean bijectivity and 3-cycle errors of the maps on a network's edges.

    Parameters
    ----------
    meshes : the shapes (area-normalised, so errors are in units of ``sqrt(area)``).
    edges : directed edges ``(i, j)``; bijectivity is measured on pairs with both
        directions, 3-cycle consistency on up to ``max_cycles`` directed cycles
        ``a -> b -> c -> a`` of edges (a seeded sample).
    p2p : ``p2p(i, j)`` returns the map ``S_i -> S_j``, int ``(n_i,)``.

    Returns
    -------
    ``{"bijectivity", "n_pairs", "cycle", "n_cycles"}``; a mean is NaN when there is
    nothing to measure.
    """
    edge_set = set(edges)
    pairs = sorted((i, j) for i, j in edge_set if i < j and (j, i) in edge_set)
    bij = [bijectivity_error(meshes[i], p2p(i, j), p2p(j, i)).mean() for i, j in pairs]
    cycles = three_cycles(sorted(edge_set))
    if len(cycles) > max_cycles:
        pick = np.random.default_rng(seed).choice(len(cycles), max_cycles, replace=False)
        cycles = cycles[np.sort(pick)]
    cyc = [cycle_error(meshes[a], [p2p(a, b), p2p(b, c), p2p(c, a)]).mean() for a, b, c in cycles]
    return {
        "bijectivity": float(np.mean(bij)) if bij else float("nan"),
        "n_pairs": len(pairs),
        "cycle": float(np.mean(cyc)) if cyc else float("nan"),
        "n_cycles": len(cycles),
    }
