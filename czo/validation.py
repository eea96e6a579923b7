"""The one check of index arrays (maps, vertex ids, landmarks, ground truth) used by every stage.

Every failure is a :class:`~czo.errors.MapError` whose message starts with ``where``, the
caller's name for the array (``"map cat0 -> cat1"``, ``"cat0: landmark ids"``, a file), so
that a bad array is reported the same way wherever it enters.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from czo.errors import MapError

__all__ = ["check_indices"]


def check_indices(
    ids: ArrayLike,
    n: int | None,
    where: str,
    *,
    length: int | None = None,
    length_of: str = "",
) -> np.ndarray:
    """Check an index array and return it as int64.

    Parameters
    ----------
    ids : array-like, shape (p,)
        Indices into ``n`` items (e.g. the vertices of the shape a map lands on).
    n : number of items; values must lie in ``[0, n)``.  ``None`` skips the range check.
    where : what the array is; every message starts with it.
    length : required number of entries ``p`` (e.g. ``n_i`` for a map ``S_i -> S_j``).
    length_of : what the entries are one per, for the message (``"one per vertex of cat0"``).

    Returns
    -------
    ids : ndarray, shape (p,), int64
        No copy when ``ids`` already is an int64 array.

    Raises
    ------
    MapError
        Not 1-D, not integers (an empty array of any type passes), the wrong length, or a
        value out of range; the message names ``where``, the expected and the found values.
    """
    a = np.asarray(ids)
    if a.ndim != 1:
        raise MapError(f"{where}: expected a 1-D index array, got shape {a.shape}")
    if a.size and not np.issubdtype(a.dtype, np.integer):
        raise MapError(f"{where}: expected integer indices, got dtype {a.dtype}")
    if length is not None and a.shape[0] != length:
        of = f" ({length_of})" if length_of else ""
        raise MapError(f"{where}: has {a.shape[0]} entries, expected {length}{of}")
    if n is not None and a.size and (a.min() < 0 or a.max() >= n):
        raise MapError(f"{where}: values out of range [0, {n - 1}] (min {a.min()}, max {a.max()})")
    return a.astype(np.int64, copy=False)
