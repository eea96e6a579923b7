"""Hybrid baselines of the paper's Table 1: collection synchronisation, then ZoomOut per edge.

``FN + ZoomOut`` and ``ICSM + ZoomOut`` run :class:`FunctionalMapNetwork` or :class:`ICSM` at
their fixed ``k``, then :class:`ZoomOutNetwork` (``k_init -> k_final``) on every edge starting
from their output maps.  The result's ``seconds`` holds the stages of both steps (they add
up to the total), its ``params`` the parameters of both.
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor

from czo.baselines.common import EdgeMapsResult
from czo.baselines.functional_network import FunctionalMapNetwork
from czo.baselines.icsm import ICSM
from czo.baselines.zoomout_network import ZoomOutNetwork
from czo.geometry.shape import Shape
from czo.maps.network import MapNetwork

__all__ = ["FNZoomOut", "ICSMZoomOut"]


def _then_zoomout(
    first: EdgeMapsResult, zoom: ZoomOutNetwork, shapes: Sequence[Shape], params: dict
) -> EdgeMapsResult:
    network = MapNetwork(first.names, first.n_vertices, first.maps, require_connected=False)
    second = zoom.fit(shapes, network)
    return EdgeMapsResult(
        names=second.names,
        maps=second.maps,
        seconds={**first.seconds, **second.seconds},
        params=params,
        n_vertices=second.n_vertices,
    )


class FNZoomOut:
    """FN (:class:`FunctionalMapNetwork` at fixed ``k``), then ZoomOut on every edge.

    Parameters
    ----------
    k, latent_dim, n_irls : of :class:`FunctionalMapNetwork` (default ``k = 30``).
    k_init, k_final, step : ZoomOut schedule (default 20 -> 100 step 5).
    executor : a :class:`concurrent.futures.Executor` for the per-edge tasks of both steps.
    """

    def __init__(
        self,
        *,
        k: int = 30,
        latent_dim: int | None = None,
        n_irls: int = 3,
        k_init: int = 20,
        k_final: int = 100,
        step: int = 5,
        executor: Executor | None = None,
    ) -> None:
        self.fn = FunctionalMapNetwork(k=k, latent_dim=latent_dim, n_irls=n_irls, executor=executor)
        self.zoomout = ZoomOutNetwork(k_init=k_init, k_final=k_final, step=step, executor=executor)

    def get_params(self) -> dict:
        return {**self.fn.get_params(), **self.zoomout.get_params()}

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> EdgeMapsResult:
        """Dense ``{(i, j): p2p_ij}`` (``S_i -> S_j``, int ``(n_i,)``) on the edges of ``network``.

        Stages: ``"encode"``, ``"synchronize"``, ``"convert"`` (FN) and ``"zoomout"``.
        """
        return _then_zoomout(self.fn.fit(shapes, network), self.zoomout, shapes, self.get_params())


class ICSMZoomOut:
    """ICSM (:class:`ICSM` at fixed ``k``), then ZoomOut on every edge.

    Parameters
    ----------
    k, min_weight, max_cycles_per_edge, seed : of :class:`ICSM` (default ``k = 30``).
    k_init, k_final, step : ZoomOut schedule (default 20 -> 100 step 5).
    executor : a :class:`concurrent.futures.Executor` for the per-edge tasks of both steps.
    """

    def __init__(
        self,
        *,
        k: int = 30,
        min_weight: float | None = None,
        max_cycles_per_edge: int | None = 50,
        seed: int = 0,
        k_init: int = 20,
        k_final: int = 100,
        step: int = 5,
        executor: Executor | None = None,
    ) -> None:
        self.icsm = ICSM(
            k=k,
            min_weight=min_weight,
            max_cycles_per_edge=max_cycles_per_edge,
            seed=seed,
            executor=executor,
        )
        self.zoomout = ZoomOutNetwork(k_init=k_init, k_final=k_final, step=step, executor=executor)

    def get_params(self) -> dict:
        return {**self.icsm.get_params(), **self.zoomout.get_params()}

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> EdgeMapsResult:
        """Dense ``{(i, j): p2p_ij}`` (``S_i -> S_j``, int ``(n_i,)``) on the edges of ``network``.

        Stages: ``"encode"``, ``"voting"``, ``"paths"``, ``"convert"`` (ICSM) and ``"zoomout"``.
        """
        first = self.icsm.fit(shapes, network)
        return _then_zoomout(first, self.zoomout, shapes, self.get_params())
