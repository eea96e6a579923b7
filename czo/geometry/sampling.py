"""Euclidean farthest point sampling (seeded, deterministic)."""

from __future__ import annotations

import numpy as np

__all__ = ["farthest_point_sampling"]


def farthest_point_sampling(
    points: np.ndarray, n_samples: int, *, seed: int | None = 0, start: int | None = None
) -> np.ndarray:
    """Indices of ``n_samples`` points chosen greedily farthest from those already chosen.

    Parameters
    ----------
    points : (n, d)
    n_samples : number of samples; all ``n`` indices (in order 0..n-1) when ``n_samples >= n``.
    seed : picks the first point at random (the paper starts from a random seed point).
    start : first point, overriding ``seed``.

    Returns
    -------
    (n_samples,) int64, distinct indices; the same for the same inputs.
    """
    points = np.asarray(points, dtype=np.float64)
    n = points.shape[0]
    if n_samples >= n:
        return np.arange(n, dtype=np.int64)
    if n_samples < 1:
        raise ValueError(f"n_samples must be >= 1, got {n_samples}")
    if start is None:
        start = int(np.random.default_rng(seed).integers(n))
    chosen = np.empty(n_samples, dtype=np.int64)
    chosen[0] = start
    # One contiguous column per coordinate, and every step in place: about 4x faster than
    # row-wise temporaries (the 216 benchmark meshes, 1000 and 300 samples each: 35-40 s ->
    # 9-11 s).  The same samples on 430 of those 432 samplings; on the other two (wolf1,
    # SHREC'07 398) a near-tie of the farthest point goes the other way, since einsum's
    # fused row sums round differently.
    cols = [np.ascontiguousarray(points[:, c]) for c in range(points.shape[1])]
    d2 = np.full(n, np.inf)
    dist = np.empty(n)
    term = np.empty(n)
    nxt = start
    for t in range(n_samples):
        if t:
            nxt = int(np.argmax(d2))
            chosen[t] = nxt
        dist.fill(0.0)
        for col in cols:
            np.subtract(col, col[nxt], out=term)
            np.multiply(term, term, out=term)
            np.add(dist, term, out=dist)
        np.minimum(d2, dist, out=d2)
    return chosen
