"""The errors czo raises on bad input; each message names the file, shape, edge or option.

All derive from :class:`CZOError` (a ``ValueError``), so a caller can catch every input
problem at once; the command line prints them as one ``czo: error: ...`` line.
"""

from __future__ import annotations

__all__ = [
    "CZOError",
    "MeshError",
    "MapError",
    "NetworkError",
    "ResultError",
    "DatasetError",
    "InputError",
]


class CZOError(ValueError):
    """Base class of czo's input errors."""


class MeshError(CZOError):
    """A mesh that cannot be used; the message names the file or shape."""


class MapError(CZOError):
    """A map or index array (vertex ids, landmarks, ground truth) that does not fit its
    shapes; names the edge, array or file (:func:`czo.validation.check_indices`)."""


class NetworkError(CZOError):
    """A map network that cannot be refined; the message names the edge or shape."""


class ResultError(CZOError):
    """A file that is not a readable czo result; the message names the file."""


class DatasetError(CZOError):
    """A ``dataset.toml`` or dataset file that cannot be used; names the file and key."""


class InputError(CZOError):
    """A missing or malformed input folder or file (meshes, maps, landmarks, pairs)."""
