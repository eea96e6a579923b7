"""The pairwise baseline: ZoomOut [MRR*19] on every edge of a network, independently."""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import Executor

import numpy as np

from czo.baselines.common import EdgeMapsResult
from czo.geometry.shape import Shape, mesh_patches
from czo.maps.network import MapNetwork, check_fit_inputs
from czo.parallel import run_tasks
from czo.sync.zoomout import dimension_schedule, zoomout

__all__ = ["ZoomOutNetwork"]


class _EdgeZoomOut:
    """Per-edge task (picklable): refine ``p2p_ij`` by :func:`czo.sync.zoomout.zoomout`."""

    def __init__(self, shapes: Sequence[Shape], maps: dict, k_init: int, k_final: int, step: int):
        self.shapes, self.maps = shapes, maps
        self.k_init, self.k_final, self.step = k_init, k_final, step
        # Once per shape for all its edges (about 6 ms per 5k-vertex shape).
        self.patches = [mesh_patches(s.mesh) for s in shapes]

    def __call__(self, edge: tuple[int, int]) -> np.ndarray:
        i, j = edge
        si, sj = self.shapes[i], self.shapes[j]
        return zoomout(
            self.maps[edge],
            si.basis,
            sj.basis,
            k_init=self.k_init,
            k_final=self.k_final,
            step=self.step,
            samples_i=si.samples,
            samples_j=sj.samples,
            patches_i=self.patches[i],
            patches_j=self.patches[j],
            n_jobs=1,
        ).p2p_ij


class ZoomOutNetwork:
    """ZoomOut on each edge ``(i, j)`` of a network: ``p2p_ij`` refined on its own.

    Each map ``T_ij : S_i -> S_j`` is refined by :func:`czo.sync.zoomout.zoomout` with the
    dimension schedule ``k_init, k_init + step, ..., k_final`` on the shapes' samples
    (:attr:`czo.geometry.shape.Shape.samples`), and the dense map is recovered at ``k_final``
    (a search pruned by the shapes' patches, :func:`czo.geometry.shape.mesh_patches`).
    Edges are independent: ``T_ij`` and ``T_ji`` do not see each other.

    Parameters
    ----------
    k_init, k_final, step : spectral dimension schedule (paper, near-isometric: 20 -> 100
        step 5).
    executor : a :class:`concurrent.futures.Executor` for the per-edge tasks (default: a
        thread pool over the cores, BLAS at one thread per task).
    """

    def __init__(
        self,
        *,
        k_init: int = 20,
        k_final: int = 100,
        step: int = 5,
        executor: Executor | None = None,
    ) -> None:
        dimension_schedule(k_init, k_final, step)  # validates
        self.k_init, self.k_final, self.step = k_init, k_final, step
        self.executor = executor

    def get_params(self) -> dict:
        return {"k_init": self.k_init, "k_final": self.k_final, "step": self.step}

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> EdgeMapsResult:
        """Refine every edge map of ``network``.

        Parameters
        ----------
        shapes : the ``n`` shapes, bases with at least ``k_final`` eigenpairs.
        network : maps ``{(i, j): p2p_ij}``, int ``(n_i,)``, ``S_i -> S_j``.

        Returns
        -------
        EdgeMapsResult
            Dense refined ``p2p_ij`` on the same edges; ``seconds = {"zoomout": ...}``.
        """
        check_fit_inputs(shapes, network, self.k_final, "ZoomOutNetwork")
        t0 = time.perf_counter()
        edges = network.edges
        task = _EdgeZoomOut(shapes, network.maps, self.k_init, self.k_final, self.step)
        maps = dict(zip(edges, run_tasks(task, edges, self.executor), strict=True))
        return EdgeMapsResult(
            names=list(network.names),
            maps=maps,
            seconds={"zoomout": time.perf_counter() - t0},
            params=self.get_params(),
            n_vertices=tuple(int(n) for n in network.n_vertices),
        )
