"""Baselines of the paper (Sec. 6 "Baselines", Table 1), all with one estimator interface.

Every class takes validated keyword parameters and has ``fit(shapes, network)``
(:class:`czo.geometry.shape.Shape` list and :class:`czo.maps.network.MapNetwork` of ``p2p_ij``,
``S_i -> S_j``) returning an :class:`EdgeMapsResult`: dense refined maps on the network's
edges, ``.p2p(i, j)`` for any pair (composition along a shortest path of edges elsewhere),
``.seconds`` per stage and ``.params``.

* :class:`ZoomOutNetwork` -- ZoomOut [MRR*19] on each edge independently;
* :class:`SpectralICP` -- functional-map ICP [OBSCS*12] at a fixed ``k``, per edge;
* :class:`FunctionalMapNetwork` -- FN [HWG14]: consistent latent bases at a fixed ``k``;
* :class:`ICSM` -- [NBCW*11] on functional maps: re-routing along consistent paths;
* :class:`FNZoomOut`, :class:`ICSMZoomOut` -- the Table 1 hybrids, then ZoomOut per edge.
"""

from czo.baselines.common import EdgeMapsResult
from czo.baselines.functional_network import FNResult, FunctionalMapNetwork
from czo.baselines.hybrid import FNZoomOut, ICSMZoomOut
from czo.baselines.icp import SpectralICP
from czo.baselines.icsm import ICSM, ICSMResult
from czo.baselines.zoomout_network import ZoomOutNetwork

__all__ = [
    "EdgeMapsResult",
    "FNResult",
    "FNZoomOut",
    "FunctionalMapNetwork",
    "ICSM",
    "ICSMResult",
    "ICSMZoomOut",
    "SpectralICP",
    "ZoomOutNetwork",
]
