"""Choosing one of several hypotheses per edge by the network: agreement around cycles.

Each directed edge ``e = (i, j)`` holds candidate maps ``T_ij^h : S_i -> S_j`` with a cost
``u_e(h)`` of its own (an estimate of the map's error, :mod:`czo.initial_maps.hypotheses`).
Where one edge alone cannot tell (a symmetric flip with weak orientation cues, a map that
looks plausible on its own), its neighbours can: around a 2-cycle ``i -> j -> i`` or a
3-cycle ``a -> b -> c -> a`` of right maps, every point comes back to itself, and a wrong
map on one edge sends it elsewhere.  :func:`choose_hypotheses` minimises

    ``E_e(h) = u_e(h) + weight * median_{cycles c through e} r_c(h, h_rest)``

edge by edge, with ``r_c`` the mean Euclidean distance between each sample point of the
cycle's first shape and where the maps of the cycle bring it back (units of ``sqrt(area)``,
like the costs) and ``h_rest`` the current choices on the cycle's other edges.  It starts
from each edge's own best hypothesis and visits the edges in turn, giving each the
hypothesis of lowest ``E_e`` with the others fixed (iterated conditional modes), until no edge
changes.  A cycle through one wrong map returns its points about as far as that map is
wrong, so ``r_c`` estimates the error of the edge when the cycle's other maps are right; the
median over the edge's cycles keeps that estimate when up to about half of them are not (a
mean would be pulled up by every wrong neighbour, and a symmetric flip on a neighbour
*cancels* a flip on this edge around the cycle, rewarding the wrong choice).

Cycles: every pair given in both directions, and the directed 3-cycles of
:func:`czo.sync.voting.three_cycles`, at most ``max_cycles_per_edge`` per edge (a seeded
sample), so the cost is ``O(|E| * max_cycles_per_edge * m^3 * n_samples)`` index look-ups for
``m`` hypotheses per edge.  A network without cycles keeps each edge's own choice.

What the network cannot decide: a choice that flips *every* map from and to one shape by
that shape's symmetry is as consistent as the right one (``M_jk o M_ij = T_ik`` for
mirrored maps ``M = sigma o T``); there only the edges' own costs (orientation) decide.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from czo.sync.voting import three_cycles

__all__ = ["choose_hypotheses"]

Edge = tuple[int, int]


def _cycle_costs(
    loop: Sequence[Edge],
    candidates: Mapping[Edge, Sequence[np.ndarray]],
    vertices: np.ndarray,
    samples: np.ndarray,
) -> np.ndarray:
    """Return distances ``(m_1, ..., m_L)`` of every hypothesis combination along ``loop``."""
    cur = samples  # (..., s): where each sample is after the edges so far
    for e in loop:
        hyp = np.stack(candidates[e])  # (m, n_source)
        cur = np.moveaxis(hyp[:, cur], 0, -2)  # (..., m, s)
    back = vertices[cur] - vertices[samples]
    return np.sqrt(np.einsum("...k,...k->...", back, back)).mean(axis=-1)


def choose_hypotheses(
    candidates: Mapping[Edge, Sequence[np.ndarray]],
    costs: Mapping[Edge, np.ndarray],
    vertices: Mapping[int, np.ndarray] | Sequence[np.ndarray],
    samples: Mapping[int, np.ndarray] | Sequence[np.ndarray],
    *,
    weight: float = 1.0,
    max_cycles_per_edge: int = 20,
    max_sweeps: int = 20,
    seed: int = 0,
) -> dict[Edge, int]:
    """One hypothesis per edge, by its own cost and its agreement around cycles.

    Parameters
    ----------
    candidates : ``(i, j)`` -> sequence of ``m_e`` maps ``p2p_ij`` ``(n_i,)`` int.
    costs : ``(i, j)`` -> ``(m_e,)`` cost of each hypothesis (lower is better).
    vertices : per shape ``(n_i, 3)`` coordinates (area-normalised shapes).
    samples : per shape ``(s_i,)`` vertex ids at which cycles are measured.
    weight : weight of the cycle term against the edges' own costs.
    max_cycles_per_edge : 3-cycles kept per edge (a seeded sample).
    max_sweeps : at most this many passes over the edges.
    seed : seed of the cycle sample.

    Returns
    -------
    dict mapping every edge to the index of its chosen hypothesis.
    """
    edges = sorted(candidates)
    edge_set = set(edges)
    loops: list[tuple[Edge, ...]] = [
        ((i, j), (j, i)) for i, j in edges if i < j and (j, i) in edge_set
    ]
    for a, b, c in three_cycles(edges, max_cycles_per_edge=max_cycles_per_edge, seed=seed):
        loops.append(((a, b), (b, c), (c, a)))
    if any(len(candidates[e]) > 1 for e in edges):
        tables = [
            _cycle_costs(lp, candidates, vertices[lp[0][0]], samples[lp[0][0]]) for lp in loops
        ]
    else:
        tables = []
    through: dict[Edge, list[tuple[int, int]]] = {e: [] for e in edges}
    for t, lp in enumerate(loops if tables else []):
        for pos, e in enumerate(lp):
            through[e].append((t, pos))
    choice = {e: int(np.argmin(costs[e])) for e in edges}
    for _ in range(max_sweeps):
        changed = False
        for e in edges:
            if len(candidates[e]) < 2 or not through[e]:
                continue
            rows = []
            for t, pos in through[e]:
                index: list[int | slice] = [choice[f] for f in loops[t]]
                index[pos] = slice(None)
                rows.append(tables[t][tuple(index)])
            energy = np.asarray(costs[e], dtype=np.float64) + weight * np.median(rows, axis=0)
            best = int(np.argmin(energy))
            if best != choice[e]:
                choice[e], changed = best, True
        if not changed:
            break
    return choice
