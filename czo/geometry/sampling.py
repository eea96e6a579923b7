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
    d2 = np.einsum("ij,ij->i", points - points[start], points - points[start])
    for t in range(1, n_samples):
        nxt = int(np.argmax(d2))
        chosen[t] = nxt
        diff = points - points[nxt]
        np.minimum(d2, np.einsum("ij,ij->i", diff, diff), out=d2)
    return chosen
