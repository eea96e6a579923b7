"""consistent-zoomout: dense, accurate and cycle-consistent maps across mesh collections.

Map convention: ``p2p_ij`` is an int array of length ``n_i`` mapping ``S_i -> S_j``; its
functional map ``C_ji = Phi_i^+ Pi_ij Phi_j`` carries functions of ``S_j`` to ``S_i``
(see ``docs/conventions.md``).
"""

from importlib.metadata import PackageNotFoundError, version

from czo.errors import MeshError, NetworkError
from czo.geometry.mesh import Mesh, normalize_area
from czo.geometry.shape import Shape, prepare_shapes
from czo.geometry.spectral import Basis, compute_basis
from czo.io.meshes import load_mesh
from czo.maps.network import MapNetwork
from czo.sync.consistent import ConsistentZoomOut, CZOResult, pairwise_czo
from czo.sync.zoomout import zoomout

try:
    __version__ = version("consistent-zoomout")
except PackageNotFoundError:  # running from a source tree without installation
    __version__ = "0.0.0+unknown"


def load(path):
    """Load a result file written by ``czo sync`` (see :mod:`czo.io.results`)."""
    from czo.io.results import load_result

    return load_result(path)


__all__ = [
    "Basis",
    "ConsistentZoomOut",
    "CZOResult",
    "MapNetwork",
    "Mesh",
    "MeshError",
    "NetworkError",
    "Shape",
    "compute_basis",
    "load",
    "load_mesh",
    "normalize_area",
    "pairwise_czo",
    "prepare_shapes",
    "zoomout",
    "__version__",
]
