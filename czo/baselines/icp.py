"""Spectral ICP [OBSCS*12]: functional-map refinement at a fixed dimension ``k``.

For an edge map ``T_ij : S_i -> S_j`` the functional map ``C_ji`` (``(k, k)``, functions of
``S_j`` to ``S_i``) aligns the spectral embeddings: ``Phi_i C_ji ~ Pi_ij Phi_j``.  ICP
alternates, on the shapes' farthest-point samples,

(b) ``C_ji = argmin_{C^T C = I} ||Phi_i C - Pi_ij Phi_j||_F = U V^T`` with
    ``Phi_i^T Pi_ij Phi_j = U S V^T`` (orthogonal Procrustes: near-isometries have
    near-orthogonal functional maps);
(a) ``T_ij(p) = argmin_q ||Phi_j(q) C_ji^T - Phi_i(p)||`` (Eq. 2, nearest neighbours);

starting with (b) on the input map and stopping after ``n_iter`` rounds or when the sample
map stops changing.  The dense map is (a) on all vertices with the last ``C_ji``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from concurrent.futures import Executor

import numpy as np

from czo.baselines.common import EdgeMapsResult
from czo.geometry.shape import Shape, mesh_patches
from czo.maps.convert import p2p_from_fmap
from czo.maps.network import MapNetwork, check_fit_inputs
from czo.parallel import run_tasks

__all__ = ["SpectralICP", "orthogonal_procrustes"]


def orthogonal_procrustes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``argmin_{C^T C = I} ||a C - b||_F``.

    Parameters
    ----------
    a, b : (n, k)
        Corresponding rows, e.g. ``Phi_i`` and ``Pi_ij Phi_j``.

    Returns
    -------
    C : (k, k) orthogonal.
    """
    u, _, vt = np.linalg.svd(a.T @ b)
    return u @ vt


class _EdgeICP:
    """Per-edge task (picklable): ICP-refine ``p2p_ij`` at dimension ``k``."""

    def __init__(self, shapes: Sequence[Shape], maps: dict, k: int, n_iter: int):
        self.shapes, self.maps, self.k, self.n_iter = shapes, maps, k, n_iter
        self.patches = [mesh_patches(s.mesh) for s in shapes]  # the exact dense map, pruned

    def __call__(self, edge: tuple[int, int]) -> np.ndarray:
        i, j = edge
        si, sj, k = self.shapes[i], self.shapes[j], self.k
        phi_i = si.basis.evecs[si.samples, :k]
        phi_j = sj.basis.evecs[sj.samples, :k]
        fmap_ji = orthogonal_procrustes(phi_i, sj.basis.evecs[self.maps[edge][si.samples], :k])
        sub = None
        for _ in range(self.n_iter):
            new = p2p_from_fmap(fmap_ji, phi_j, phi_i, n_jobs=1)  # Eq. (2) on the samples
            if sub is not None and np.array_equal(new, sub):
                break
            sub = new
            fmap_ji = orthogonal_procrustes(phi_i, phi_j[sub])
        return p2p_from_fmap(
            fmap_ji,
            sj.basis.evecs,
            si.basis.evecs,
            n_jobs=1,
            patches_i=self.patches[j],
            patches_j=self.patches[i],
        )


class SpectralICP:
    """Functional-map ICP [Ovsjanikov et al. 2012] on every edge, independently.

    Parameters
    ----------
    k : fixed spectral dimension.  Default 100, the final dimension of the paper's
        near-isometric ZoomOut schedule, so ICP and ZoomOut end at the same resolution
        (functional-map ICP is run at the size of the functional map it refines).
    n_iter : rounds of (nearest neighbours, Procrustes) after the first alignment
        (default 10).
    executor : a :class:`concurrent.futures.Executor` for the per-edge tasks (default: a
        thread pool over the cores).
    """

    def __init__(self, *, k: int = 100, n_iter: int = 10, executor: Executor | None = None):
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if n_iter < 0:
            raise ValueError(f"n_iter must be >= 0, got {n_iter}")
        self.k, self.n_iter, self.executor = k, n_iter, executor

    def get_params(self) -> dict:
        return {"k": self.k, "n_iter": self.n_iter}

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> EdgeMapsResult:
        """Refine every edge map of ``network``.

        Parameters
        ----------
        shapes : the ``n`` shapes, bases with at least ``k`` eigenpairs.
        network : maps ``{(i, j): p2p_ij}``, int ``(n_i,)``, ``S_i -> S_j``.

        Returns
        -------
        EdgeMapsResult
            Dense refined ``p2p_ij`` on the same edges; ``seconds = {"icp": ...}``.
        """
        check_fit_inputs(shapes, network, self.k, "SpectralICP", "k")
        t0 = time.perf_counter()
        edges = network.edges
        task = _EdgeICP(shapes, network.maps, self.k, self.n_iter)
        maps = dict(zip(edges, run_tasks(task, edges, self.executor), strict=True))
        return EdgeMapsResult(
            names=list(network.names),
            maps=maps,
            seconds={"icp": time.perf_counter() - t0},
            params=self.get_params(),
            n_vertices=tuple(int(n) for n in network.n_vertices),
        )
