"""FN: functional map network synchronisation at a fixed dimension [HWG14, after WHG13].

At a fixed ``k``:

1. every edge map ``p2p_ij`` is encoded as ``C_ji`` (Eq. 1, least squares on the samples);
2. consistent latent bases ``Y_i`` (``(k, m)``) solve Eq. (6),
   ``min sum w_ij ||C_ij Y_i - Y_j||_F^2`` s.t. ``Y^T Y = n I``
   (:func:`czo.sync.latent.latent_bases`: the spectral solution, not HWG14's full low-rank
   recovery), first with uniform weights, then re-solved ``n_irls`` times with iteratively
   reweighted least squares ``w_ij = 1 / max(r_ij, eps * median r)`` on the residuals
   ``r_ij = ||C_ij Y_i - Y_j||_F``.  This minimises the robust sum of (unsquared) residual
   norms, so a few badly wrong maps lose their pull on the latent bases;
3. every map is replaced by its consistent version ``C_ji = Y_i Y_j^+``;
4. ``p2p_ij`` is read back from ``C_ji`` by Eq. (2) on all vertices, per edge.

The result is consistent as functional maps; the point-wise maps are only as sharp as a
``k``-dimensional functional map allows (the paper's point, Sec. 6.3).
"""

from __future__ import annotations

from collections.abc import Sequence
from concurrent.futures import Executor
from dataclasses import dataclass, field

import numpy as np

from czo.baselines.common import EdgeMapsResult, edge_maps_from_fmaps, encode_edges
from czo.geometry.shape import Shape
from czo.maps.network import MapNetwork, check_fit_inputs
from czo.sync.latent import latent_bases
from czo.timing import Stopwatch

__all__ = ["FunctionalMapNetwork", "FNResult", "irls_latent_bases"]

# Residuals below this fraction of the median get the same (largest) weight, so an edge
# that happens to fit exactly cannot take all the weight.
_IRLS_EPS = 1e-2


@dataclass(eq=False)
class FNResult(EdgeMapsResult):
    """:class:`EdgeMapsResult` of :class:`FunctionalMapNetwork`, with its latent bases.

    Attributes
    ----------
    latent : per shape ``(k, m)`` latent basis ``Y_i``; ``C_ij = Y_j Y_i^+``.
    weights : ``{(i, j): w}``, the last IRLS weight of the point-wise edge ``(i, j)``.
    """

    latent: list[np.ndarray] = field(default_factory=list)
    weights: dict[tuple[int, int], float] = field(default_factory=dict)


def irls_latent_bases(
    fmaps: dict[tuple[int, int], np.ndarray],
    n_shapes: int,
    k: int,
    m: int | None = None,
    *,
    n_irls: int = 3,
    dense_max: int = 2000,
) -> tuple[list[np.ndarray], dict[tuple[int, int], float]]:
    """Eq. (6) with iteratively reweighted edges.

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``, carrying functions of ``S_i`` to ``S_j``.
    n_shapes, k : number of shapes and map size.
    m : latent dimension (default ``k``).
    n_irls : reweighting rounds after the uniform-weight solve.
    dense_max : largest ``n k`` solved with a dense eigensolver.

    Returns
    -------
    Ys : per shape ``(k, m)`` latent basis, ``sum_i Y_i^T Y_i = n I``.
    weights : ``{(i, j): w_ij}`` of the last solve, largest 1.
    """
    weights = dict.fromkeys(fmaps, 1.0)
    Ys = latent_bases(fmaps, weights, n_shapes, k, m, dense_max=dense_max)
    for _ in range(n_irls):
        res = {(i, j): float(np.linalg.norm(C @ Ys[i] - Ys[j])) for (i, j), C in fmaps.items()}
        floor = _IRLS_EPS * float(np.median(list(res.values()))) or 1e-12
        inv = {e: 1.0 / max(r, floor) for e, r in res.items()}
        top = max(inv.values())
        weights = {e: v / top for e, v in inv.items()}
        Ys = latent_bases(fmaps, weights, n_shapes, k, m, dense_max=dense_max)
    return Ys, weights


class FunctionalMapNetwork:
    """FN [Huang, Wang, Guibas 2014]: synchronise the edge maps as functional maps at fixed ``k``.

    See the module docstring for the exact steps.

    Parameters
    ----------
    k : fixed spectral dimension (default 30: FN works at one low-frequency scale; 30 is the
        start of the paper's heterogeneous schedule, the paper does not state FN's ``k``).
    latent_dim : columns ``m`` of each latent basis (default ``k``: a consistent network of
        invertible maps has exactly ``k`` latent functions).
    n_irls : reweighting rounds (default 3).
    dense_max : largest ``n k`` solved with a dense eigensolver.
    executor : a :class:`concurrent.futures.Executor` for the per-edge conversions.
    """

    def __init__(
        self,
        *,
        k: int = 30,
        latent_dim: int | None = None,
        n_irls: int = 3,
        dense_max: int = 2000,
        executor: Executor | None = None,
    ) -> None:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if latent_dim is not None and not 1 <= latent_dim <= k:
            raise ValueError(f"latent_dim must be in [1, k={k}], got {latent_dim}")
        if n_irls < 0:
            raise ValueError(f"n_irls must be >= 0, got {n_irls}")
        self.k, self.latent_dim, self.n_irls = k, latent_dim, n_irls
        self.dense_max = dense_max
        self.executor = executor

    def get_params(self) -> dict:
        return {"k": self.k, "latent_dim": self.latent_dim, "n_irls": self.n_irls}

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> EdgeMapsResult:
        """Synchronise ``network`` and return dense maps on its edges.

        Parameters
        ----------
        shapes : the ``n`` shapes, bases with at least ``k`` eigenpairs.
        network : maps ``{(i, j): p2p_ij}``, int ``(n_i,)``, ``S_i -> S_j``.

        Returns
        -------
        FNResult
            ``p2p_ij`` from ``C_ji = Y_i Y_j^+`` on every edge, the latent bases and the
            edge weights; stages ``"encode"``, ``"synchronize"``, ``"convert"``.
        """
        check_fit_inputs(shapes, network, self.k, "FunctionalMapNetwork", "k", connected=True)
        watch = Stopwatch()
        fmaps = encode_edges(shapes, network, self.k)
        watch.lap("encode")
        Ys, fweights = irls_latent_bases(
            fmaps,
            network.n_shapes,
            self.k,
            self.latent_dim,
            n_irls=self.n_irls,
            dense_max=self.dense_max,
        )
        pinvs = [np.linalg.pinv(Y) for Y in Ys]
        synced = {(j, i): Ys[i] @ pinvs[j] for (j, i) in fmaps}
        watch.lap("synchronize")
        maps = edge_maps_from_fmaps(shapes, synced, network.edges, self.executor)
        watch.lap("convert")
        return FNResult(
            names=list(network.names),
            maps=maps,
            seconds=watch.seconds,
            params=self.get_params(),
            n_vertices=tuple(int(n) for n in network.n_vertices),
            latent=Ys,
            weights={(i, j): fweights[(j, i)] for (i, j) in network.edges},
        )
