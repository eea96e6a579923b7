"""Per-shape pseudo-inverses of the sampled bases, used to encode maps by Eq. (1)."""

from __future__ import annotations

import numpy as np

from czo.geometry.shape import Shape
from czo.maps.convert import pinv_lstsq


def sample_pinv(shape: Shape, k: int) -> np.ndarray:
    """Least-squares pseudo-inverse of ``Phi[samples, :k]``, shape ``(k, n_samples)``.

    Raises
    ------
    MeshError
        When the samples do not determine the first ``k`` eigenfunctions
        (:func:`czo.maps.convert.pinv_lstsq`); the message names the shape.
    """
    return pinv_lstsq(shape.basis.evecs[shape.samples, :k], f"shape {shape.name!r}")
