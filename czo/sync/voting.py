"""Consistency voting weights for a functional map network (paper Sec. 5.3, after [NBCW11]).

For every directed 3-cycle ``a -> b -> c -> a`` whose three functional maps exist, the cost is
``||C_ca C_bc C_ab - I||_F``.  A linear program assigns each edge a distance-like value
``x_e >= 0`` explaining the cycle costs with as little total inconsistency as possible::

    min  sum_e x_e    s.t.  x_ab + x_bc + x_ca >= cost(abc)  for every cycle,  x >= 0

(solved with HiGHS).  Then ``d = x / median(x)`` and ``omega = exp(-d^2 / (2 sigma^2))``
with ``sigma`` the median of ``d^2`` (as written in the paper), which is 1 once ``d`` is
normalised by its median.  The LP's solutions are sparse: when more than half the edges get
``x = 0`` the median is 0, and ``d`` is normalised by the mean of ``x`` instead (zero-``x``
edges keep weight 1).

Cost bound: a complete network of ``n`` shapes has ``O(n^3)`` cycles.  With
``max_cycles_per_edge`` set, each edge keeps at most that many cycles (a seeded sample),
so the work is ``O(|E| * max_cycles_per_edge)`` products of ``k x k`` matrices.

Edges in no cycle get ``d = 1`` (the median edge), i.e. ``omega = exp(-1/2)``; when the
network has no cycle at all, every weight is 1.

Trusted edges (maps known to be right, e.g. landmark maps among automatic ones) are held at
``x = 0``, so weight 1, and the inconsistency of their cycles is explained by the other
edges; a cycle of trusted edges only is left out (nothing else could explain it), and the
scale of ``d`` is taken over the untrusted edges.  Measured on SHREC'07 human with landmarks
on 5 of 20 shapes: the landmarked pairs 94.4 → 33.1 × 10⁻³ after CZO-iso (docs/benchmarks.md,
"Landmarks on some shapes").
"""

from __future__ import annotations

from collections.abc import Collection, Mapping

import numpy as np
import scipy.sparse as sp
from scipy.optimize import linprog

from czo.errors import NetworkError

__all__ = ["three_cycles", "cycle_costs", "voting_weights"]


def three_cycles(
    edges: list[tuple[int, int]], *, max_cycles_per_edge: int | None = None, seed: int = 0
) -> np.ndarray:
    """Directed 3-cycles ``(a, b, c)`` meaning ``a -> b -> c -> a``, each listed once.

    Returns
    -------
    (n_cycles, 3) int64, rotated so that ``a`` is the smallest index.
    """
    out_nb: dict[int, set[int]] = {}
    for a, b in edges:
        out_nb.setdefault(a, set()).add(b)
    edge_set = set(edges)
    cycles = []
    for a, b in edges:
        if b < a:
            continue
        for c in out_nb.get(b, ()):
            if c > a and (c, a) in edge_set:
                cycles.append((a, b, c))
    cyc = np.array(sorted(cycles), dtype=np.int64).reshape(-1, 3)
    if max_cycles_per_edge is None or len(cyc) == 0:
        return cyc
    # Keep a cycle if it is among the first `max_cycles_per_edge` (in a seeded random order)
    # of any of its edges, so every edge in a cycle keeps at least one.
    rng = np.random.default_rng(seed)
    order = rng.permutation(len(cyc))
    used: dict[tuple[int, int], int] = {}
    keep = []
    for t in order:
        a, b, c = cyc[t]
        es = ((a, b), (b, c), (c, a))
        if any(used.get(e, 0) < max_cycles_per_edge for e in es):
            keep.append(t)
            for e in es:
                used[e] = used.get(e, 0) + 1
    return cyc[np.sort(keep)]


def _edge_index(edges: list[tuple[int, int]], cycles: np.ndarray) -> np.ndarray:
    """Position in ``edges`` of the edges ``a -> b``, ``b -> c``, ``c -> a`` of every cycle
    ``(a, b, c)``: ``(n_cycles, 3)`` int64 (a lookup table over the shapes, no Python loop)."""
    n = 1 + max(max(e) for e in edges)
    table = np.full((n, n), -1, dtype=np.int64)
    ends = np.array(edges, dtype=np.int64).reshape(-1, 2)
    table[ends[:, 0], ends[:, 1]] = np.arange(len(edges))
    a, b, c = cycles.T
    idx = np.stack([table[a, b], table[b, c], table[c, a]], axis=1)
    if (idx < 0).any():
        t = int(np.flatnonzero((idx < 0).any(axis=1))[0])
        raise KeyError(f"cycle {tuple(int(v) for v in cycles[t])}: an edge has no map")
    return idx


def cycle_costs(
    fmaps: Mapping[tuple[int, int], np.ndarray], cycles: np.ndarray, *, batch: int = 512
) -> np.ndarray:
    """``||C_ca C_bc C_ab - I||_F`` for every cycle ``(a, b, c)``, shape ``(n_cycles,)``.

    ``fmaps[(i, j)]`` is ``C_ij`` (functions of ``S_i`` to ``S_j``), all ``(k, k)``.
    """
    if len(cycles) == 0:
        return np.zeros(0)
    edges = sorted(fmaps)
    stacked = np.stack([fmaps[e] for e in edges])  # (n_edges, k, k), once
    idx = _edge_index(edges, cycles)
    eye = np.eye(stacked.shape[1])
    out = np.empty(len(cycles))
    for s in range(0, len(cycles), batch):
        ab, bc, ca = (stacked[idx[s : s + batch, t]] for t in range(3))
        prod = ca @ (bc @ ab) - eye
        out[s : s + batch] = np.sqrt(np.einsum("tij,tij->t", prod, prod))
    return out


def voting_weights(
    fmaps: Mapping[tuple[int, int], np.ndarray],
    *,
    max_cycles_per_edge: int | None = 50,
    seed: int = 0,
    cycles: np.ndarray | None = None,
    trusted: Collection[tuple[int, int]] = (),
) -> dict[tuple[int, int], float]:
    """Weight ``omega_ij`` in ``(0, 1]`` for every functional map ``C_ij`` of the network.

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, all ``(k, k)``.
    max_cycles_per_edge, seed : the cycles' sample (:func:`three_cycles`).
    cycles : ``(n_cycles, 3)``, :func:`three_cycles` of ``sorted(fmaps)`` with these
        settings, when the caller already has it (a refinement weighs the same edges at
        every dimension); computed here when ``None``.
    trusted : keys of ``fmaps`` whose maps are known to be right: weight 1, and their
        cycles' inconsistency goes to the other edges (module docstring).
    """
    edges = sorted(fmaps)
    trusted = {(int(i), int(j)) for i, j in trusted}
    if not trusted <= set(fmaps):
        raise NetworkError(f"trusted edges without a map: {sorted(trusted - set(fmaps))}")
    trust = np.array([e in trusted for e in edges], dtype=bool)
    if cycles is None:
        cycles = three_cycles(edges, max_cycles_per_edge=max_cycles_per_edge, seed=seed)
    if len(cycles) == 0:
        return dict.fromkeys(edges, 1.0)
    idx = _edge_index(edges, cycles)
    if trust.any():
        keep = ~trust[idx].all(axis=1)
        cycles, idx = cycles[keep], idx[keep]
        if len(cycles) == 0:
            return dict.fromkeys(edges, 1.0)
    costs = cycle_costs(fmaps, cycles)
    if not np.isfinite(costs).all():
        a, b, c = cycles[np.flatnonzero(~np.isfinite(costs))[0]]
        raise NetworkError(
            f"consistency voting: the cycle of shapes {a} -> {b} -> {c} has a non-finite "
            "cost (functional maps with non-finite entries)"
        )
    if costs.max() > 0:
        # The LP is homogeneous (x scales with the costs, d = x / scale does not): scale
        # the costs by a power of two (exact) so the LP's coefficients stay near 1.
        costs = np.ldexp(costs, -int(np.round(np.log2(costs.max()))))
    rows = np.repeat(np.arange(len(cycles)), 3)
    cols = idx.ravel()
    # linprog wants A_ub x <= b_ub, so the cycle constraints are negated.
    A = sp.csr_matrix((-np.ones(len(cols)), (rows, cols)), shape=(len(cycles), len(edges)))
    bounds = np.where(trust[:, None], [0.0, 0.0], [0.0, np.inf])
    res = linprog(np.ones(len(edges)), A_ub=A, b_ub=-costs, bounds=bounds, method="highs")
    if res.status != 0:
        raise RuntimeError(f"consistency voting LP failed: {res.message}")
    x = res.x
    in_cycle = np.zeros(len(edges), dtype=bool)
    in_cycle[cols] = True
    xc = x[in_cycle & ~trust]
    tiny = 1e-9 * max(float(costs.max()), 1e-300)
    scale = float(np.median(xc))
    if scale <= tiny:
        # The LP solution is sparse: when most edges explain no inconsistency the median is
        # 0; the mean then sets the scale, so the few inconsistent edges stand out.
        scale = float(xc.mean()) if xc.mean() > tiny else 1.0
    d = np.where(in_cycle, x / scale, 1.0)
    d[trust] = 0.0
    # With d normalised by its median, the paper's sigma (median of d^2) is 1.
    w = np.exp(-(d**2) / 2.0)
    return {e: float(w[t]) for t, e in enumerate(edges)}
