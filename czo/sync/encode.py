"""Per-shape pseudo-inverses of the sampled bases, used to encode maps by Eq. (1)."""

from __future__ import annotations

import numpy as np

from czo.geometry.shape import Shape


def sample_pinv(shape: Shape, k: int) -> np.ndarray:
    """Least-squares pseudo-inverse of ``Phi[samples, :k]``, shape ``(k, n_samples)``.

    Uses the Cholesky factor of the ``k x k`` Gram matrix (FPS samples keep it well
    conditioned); falls back to the SVD pseudo-inverse if it is not positive definite.
    """
    phi = shape.basis.evecs[shape.samples, :k]
    try:
        c = np.linalg.cholesky(phi.T @ phi)
        return np.linalg.solve(c.T, np.linalg.solve(c, phi.T))
    except np.linalg.LinAlgError:
        return np.linalg.pinv(phi)
