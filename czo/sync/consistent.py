"""Consistent ZoomOut and CZO-iso (the paper's Algorithm 1), and pairwise CZO (Sec. 5.4).

One iteration at dimension ``k``, for a network of point-wise maps ``T_ij`` on edges
``(i, j)`` kept on farthest-point samples:

0. encode every ``T_ij`` as ``C_ji = Phi_i^+ Pi_ij Phi_j`` (``k x k``, least squares on the
   samples; per-shape pseudo-inverses once per ``k``, from leading blocks of one
   factorisation per shape and fit, :func:`czo.sync.encode.sample_factor`);
1. CZO-iso only: for each pair, keep the map closer to the identity and set the other to
   its transpose (``C_ji = C_ij^T`` if ``||C_ij - I|| <= ||C_ji - I||``).  An edge given in
   one direction only gets its reverse as the transpose, so CZO-iso refines and outputs
   maps in both directions;
2. consistency-voting weights ``omega`` (:mod:`czo.sync.voting`);
3. CCLB ``Y_i`` (:mod:`czo.sync.latent`), first ``floor(0.9 k)`` columns; CZO-iso by default
   then replaces each ``Y_i`` by its polar factor, the nearest ``Q_i`` with
   ``Q_i^T Q_i = I`` (see below);
4. ``Psi_i = Phi_i^k Y_i`` and ``T_ij = NN(Psi_i, Psi_j)`` (Eq. 5) on the samples; by
   default (``sample_maps="sinkhorn"``) a soft map instead, each sample spread over its
   nearest samples with Sinkhorn-balanced weights (:mod:`czo.maps.soft`), which step 0
   encodes as ``Phi_i^+ P_ij Phi_j``;
5. next ``k``.

Orthonormalisation (``orthonormalize``, default on for CZO-iso only).  Theorem 5.1 makes
Eq. (5) the optimum of problem (P_single) under the CZO-iso restriction, where its proof
shows ``Y_i^T Y_i = I`` for every shape.  The computed CCLB satisfies this only
approximately (only the sum ``sum_i Y_i^T Y_i = n I`` is imposed), and shapes whose ``Y_i``
has unequal singular values get a stretched embedding, which biases the nearest-neighbour
step.  Projecting each ``Y_i`` on the constraint (the polar factor, equivariant under a common
rotation, so independent of the canonicalisation) keeps ``sum_i Q_i^T Q_i = n I``.
``orthonormalize=False`` is Algorithm 1 as printed (method ``"czo-iso-literal"`` of
:mod:`czo.methods`); measured effect: docs/benchmarks.md.

After the last ``k`` the result keeps the dense embeddings ``Psi_i`` (``n_i x m``), from
which the map between ANY two shapes follows by Eq. (5) (:meth:`CZOResult.p2p`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from czo.geometry.shape import Shape, mesh_patches
from czo.maps.knn import Patches, mutual_nearest_neighbors, mutual_nearest_neighbors_pruned
from czo.maps.network import MapNetwork, check_fit_inputs
from czo.maps.soft import sinkhorn_soft_maps
from czo.memory import keep_freed_memory
from czo.parallel import Runner, blas_threads, pool_threads, run_tasks, runner_for
from czo.sync.encode import (
    SampledBasis,
    SampleFactor,
    basis_pinv_mass,
    embed,
    embed_samples,
    encode_edge,
    encode_on_samples,
    factor_pinv,
    sample_factor,
)
from czo.sync.latent import (
    DEFAULT_TOL,
    LatentEigenvectors,
    canonicalize,
    latent_eigenvectors,
    orthonormalize_columns,
    solved_densely,
)
from czo.sync.result import CZOResult, IterationRecord
from czo.sync.voting import three_cycles, voting_weights
from czo.sync.zoomout import dimension_schedule
from czo.timing import Stopwatch

SYMMETRIZE_BY = ("orthogonality", "identity")
"""Rules of :func:`symmetrize` for the map a pair keeps."""

LATENT_TRUNCATIONS = ("select", "hybrid", "consistent", "canonical")
"""Readings of Appendix D's ``floor(0.9 k)`` latent functions (``ConsistentZoomOut``)."""

SAMPLE_MAPS = ("sinkhorn", "nearest")
"""Maps between the samples that an iteration encodes (``ConsistentZoomOut.sample_maps``)."""

_SELECT_BETWEEN = ("hybrid", "consistent")
"""The truncations ``latent_truncation="select"`` runs side by side."""

CONSISTENT_LAST = 2
"""With ``latent_truncation="hybrid"``, the last iterations truncated by consistency (with
``final_iterations``, those at ``k_final``).  Measured without final iterations (20 -> 100
step 5, docs/benchmarks.md): FAUST_r the last 2 of 17 dimensions 18.81,
the last 11 19.70, all 21.14, none 18.90; TOSCA_r the last 2 27.9, the last one 28.0, the
last 11 27.8, all 27.2, none 28.4."""


TIGHT_LAST = 2
"""Iterations at the end solved to ``latent_tol`` (the earlier ones to ``latent_tol_early``):
the last one, whose bases give the output maps, and the one whose maps it encodes."""

EARLY_TOL = 3e-4
"""Default ``latent_tol_early``.  Against ``1e-4`` everywhere (docs/benchmarks.md): FAUST_r
from landmarks 17.97 -> 17.97, automatic 18.34 -> 18.38, TOSCA_r (iterative solver forced)
26.89 -> 26.93 (exact 26.91); 1000 generated shapes, latent step 434 -> 346 s.  ``1e-3``
halves the iterations but left one FAUST_r shape partly wrong (17.97 -> 18.53)."""


FLOAT32_MIN_SIZE = 50_000
"""Smallest ``n k`` at which ``latent_dtype="auto"`` solves every latent step in float32, the
last :data:`TIGHT_LAST` too (500 shapes at ``k = 100``).  At 1000 generated shapes (``n k =
10^5``) the latent step took 213 s with it, 346 s in float64 (before the products with ``W``
left the GIL), error 7.07 -> 7.12 x 10^-3; on FAUST_r (``10^4``) it moved one borderline
shape, 17.97 -> 18.40 (docs/benchmarks.md)."""


FLOAT32_MIN_TOL = 1e-5
"""Smallest tolerance of the early solves that ``latent_dtype="auto"`` takes in float32: on
FAUST_r (``n k = 9500``) float32 took the iterations of float64 down to ``3e-6`` (25) and
stalled at ``1e-6`` (94 against 27)."""


def _positive(value: object) -> bool:
    return (
        isinstance(value, float | int | np.floating | np.integer)
        and not isinstance(value, bool)
        and float(value) > 0
    )


class ConsistentZoomOut:
    """Consistent ZoomOut refinement of a map network.

    Parameters
    ----------
    k_init, k_final, step : spectral dimension schedule (paper: 20 -> 100 step 5 for
        near-isometric collections, 30 -> 80 step 2 for heterogeneous ones).
    iso : CZO-iso (step 1 of Algorithm 1) when True, plain CZO when False.
    symmetrize_by : which map of a pair CZO-iso keeps (:func:`symmetrize`):
        ``"identity"`` (default) the one closer to the identity, ``||C - I||_F``, as
        Algorithm 1 is printed; ``"orthogonality"`` the one with the smaller
        ``||C^T C - I||_F``, as pyFM 1.3.1 does (better bijectivity on camel_gallop, but a
        partly flipped TOSCA_r centaur: docs/benchmarks.md).
    latent_fraction : fraction of the CCLB kept (paper: 0.9).
    latent_truncation : which ``floor(0.9 k)`` latent functions (Appendix D's "first
        ``floor(0.9 k)`` canonical consistent latent basis"): ``"consistent"``: the CCLB of
        the most consistent latent directions (smallest eigenvalues of ``W``);
        ``"canonical"``: the first columns of the CCLB of all ``k`` (lowest limit-shape
        frequency); ``"hybrid"``: canonical while the dimension grows, consistent at the
        last :data:`CONSISTENT_LAST` iterations, which give the output maps; ``"select"``
        (default): ``"hybrid"`` and ``"consistent"`` side by side on the samples, then the
        one whose maps between the samples are the more bijective (no ground truth needed)
        goes on to the iterations on every vertex, the other is dropped (recorded in the
        result's ``params["selected_truncation"]`` and ``params["selection_bijectivity"]``).
        Neither reading wins everywhere (docs/benchmarks.md): hybrid on FAUST_r and
        camel_gallop, consistent on TOSCA_r's animals, and the more bijective one was the
        more accurate on each.  Costs a second refinement on the samples, run side by
        side with the first on two threads where the latent solve is iterative (each
        solve on half the cores; the maps are those of the chosen reading run alone, to
        the bit): on FAUST_r the two readings' 11 iterations of ``k = 20 -> 70`` took 45 s
        instead of 54.5 s one after the other (docs/benchmarks.md).  The history's
        ``select`` stage is the wall time the second reading added.  Networks of more than
        ``select_max_shapes`` shapes run the hybrid alone (``selection_bijectivity`` then
        empty).
    dense_last : encode the iterations at ``k_final`` from dense maps (Eq. 5 on every vertex
        at the previous iteration) instead of sample maps, as pyFM 1.3.1 does for the last;
        costs one dense nearest-neighbour search per pair of shapes with an edge and
        iteration.
    select_max_shapes : largest network for which ``latent_truncation="select"`` runs
        both readings (``None``: any size).  Measured on bench-scale's generated 100-shape
        network (``n k = 10^4``, iterative latent solver): the second reading made the
        refinement 1.9x slower (docs/benchmarks.md).
    final_iterations : iterations at ``k_final`` after the schedule (each from the maps of
        the one before, on every vertex with ``dense_last``): the fixed point of the last
        dimension that the schedule stops short of.  Measured (docs/benchmarks.md).
    orthonormalize : replace each ``Y_i`` by its polar factor (``Y_i^T Y_i = I``, as in
        the proof of Theorem 5.1) before the nearest-neighbour step.  ``None`` (default):
        on for CZO-iso, off for CZO.  ``False`` with ``iso=True`` is Algorithm 1 as printed.
    weighting : ``"voting"`` (paper; the network's ``trusted`` edges keep weight 1,
        :func:`czo.sync.voting.voting_weights`) or ``"uniform"`` (all weights 1).
    max_cycles_per_edge : bound on the 3-cycles sampled per edge for voting (``None``: all).
    dense_max : largest ``n k`` for the exact (dense) eigensolver in the latent basis step;
        larger networks use the iterative solver of :mod:`czo.sync.latent`, warm-started from
        the previous dimension.
    latent_tol : residual tolerance of that iterative solver at the last
        :data:`TIGHT_LAST` iterations, whose bases give the output maps
        (:data:`czo.sync.latent.DEFAULT_TOL`, calibrated on the maps).
    latent_tol_early : its tolerance at the iterations before, whose bases only start the
        next iteration (:data:`EARLY_TOL`; ``None``: ``latent_tol`` everywhere).  Those
        solves converge only the first ``floor(latent_fraction k)`` eigenpairs, as many as
        an iteration keeps; with the canonical reading (``"hybrid"`` before its last
        iterations) the other ``k - m`` wanted columns, next to the cluster of eigenvalues
        at the cut, are taken as they stand: at 1000 shapes they took the last 6-7 of
        20-22 iterations, and on FAUST_r the maps moved by +0.02 x 10^-3
        (docs/benchmarks.md, "Latent solver, session 19").
    latent_dtype : ``"auto"`` (default), ``"float32"`` or ``"float64"``: precision of that
        iterative solver's data (blocks of ``W``, preconditioner, workspaces; its sums and
        small dense problems stay float64, :func:`czo.sync.latent.latent_eigenvectors`).
        float32 halves its memory and about halves its time, but like any change of the
        solves it moves the shapes that sit between two basins (FAUST_r from landmarks,
        every solve in float32: 17.97 -> 18.40, one shape's five pairs).  ``"auto"`` takes
        float32 for the solves before the last :data:`TIGHT_LAST`, whose bases only start
        the next iteration, at tolerances of at least :data:`FLOAT32_MIN_TOL` (FAUST_r:
        latent step 79 -> 66 s, error from automatic maps 18.38 -> 18.32, from landmarks
        18.14 -> 18.06), and every solve from ``n k >=`` :data:`FLOAT32_MIN_SIZE`, where
        the latent step is the largest stage; the last ones below it in float64
        (docs/benchmarks.md).  The dense solver of small networks (``n k <=
        dense_max``) takes the same precision: each of its early solves in float32 takes
        about half the time (docs/benchmarks.md, "Latent solver, session 22").
    sample_maps : how the iterations on the samples map them, for the next encoding:
        ``"sinkhorn"`` (default) soft maps, each sample spread over its nearest samples of
        the other shape with Sinkhorn-balanced weights (:func:`czo.maps.soft.sinkhorn_soft_maps`);
        ``"nearest"`` the hard nearest-neighbour maps of Eq. (5), as the paper prints
        it.  The soft maps slide less in the low dimensions: FAUST_r from automatic maps
        18.4 -> 17.6, with better bijectivity and 3-cycle error (docs/benchmarks.md, "Soft
        maps between the samples").  The iterations on every vertex and the output maps
        are hard maps either way.
    seed : seed of cycle sampling.
    executor : where the per-shape and per-edge work runs: a
        :class:`concurrent.futures.Executor` (default: a thread pool over the cores, BLAS at
        one thread per task) or a ``dask.distributed.Client`` (each shape's basis is sent to
        the cluster once; :mod:`czo.cluster`).  The maps do not depend on it.
    progress : optional wrapper ``progress(iterable)`` (e.g. ``tqdm``) over the dimensions.

    Notes
    -----
    While :meth:`fit` runs, memory it frees stays in the process for its next iterations
    (:func:`czo.memory.keep_freed_memory`, glibc only; ``CZO_KEEP_FREED_MEMORY=0`` turns it
    off): the resident memory stays at its peak until the fit returns.

    Examples
    --------
    >>> from czo.datasets.synthetic import make_collection  # doctest: +SKIP
    >>> result = ConsistentZoomOut().fit(shapes, network)  # doctest: +SKIP
    >>> p2p_01 = result.p2p(0, 1)  # doctest: +SKIP
    """

    def __init__(
        self,
        *,
        k_init: int = 20,
        k_final: int = 100,
        step: int = 5,
        iso: bool = True,
        symmetrize_by: str = "identity",
        latent_fraction: float = 0.9,
        latent_truncation: str = "select",
        dense_last: bool = True,
        final_iterations: int = 3,
        select_max_shapes: int | None = 200,
        orthonormalize: bool | None = None,
        weighting: str = "voting",
        max_cycles_per_edge: int | None = 50,
        dense_max: int = 2000,
        latent_tol: float = DEFAULT_TOL,
        latent_tol_early: float | None = EARLY_TOL,
        latent_dtype: str = "auto",
        sample_maps: str = "sinkhorn",
        seed: int = 0,
        executor: Executor | None = None,
        progress: Callable[[Iterable], Iterable] | None = None,
    ) -> None:
        self.ks = dimension_schedule(k_init, k_final, step)
        if not 0 < latent_fraction <= 1:
            raise ValueError(f"latent_fraction must be in (0, 1], got {latent_fraction}")
        if latent_truncation not in LATENT_TRUNCATIONS:
            raise ValueError(
                f"latent_truncation must be one of {', '.join(map(repr, LATENT_TRUNCATIONS))}, "
                f"got {latent_truncation!r}"
            )
        if (
            isinstance(final_iterations, bool)
            or not isinstance(final_iterations, int | np.integer)
            or final_iterations < 0
        ):
            raise ValueError(f"final_iterations must be an integer >= 0, got {final_iterations!r}")
        if symmetrize_by not in SYMMETRIZE_BY:
            raise ValueError(
                f"symmetrize_by must be one of {', '.join(map(repr, SYMMETRIZE_BY))}, "
                f"got {symmetrize_by!r}"
            )
        if weighting not in ("voting", "uniform"):
            raise ValueError(f"weighting must be 'voting' or 'uniform', got {weighting!r}")
        self.k_init, self.k_final, self.step = k_init, k_final, step
        self.iso = iso
        self.symmetrize_by = symmetrize_by
        self.latent_fraction = latent_fraction
        self.latent_truncation = latent_truncation
        self.dense_last = bool(dense_last)
        self.final_iterations = int(final_iterations)
        if select_max_shapes is not None and (
            isinstance(select_max_shapes, bool)
            or not isinstance(select_max_shapes, int | np.integer)
            or select_max_shapes < 2
        ):
            raise ValueError(
                f"select_max_shapes must be an integer >= 2 or None, got {select_max_shapes!r}"
            )
        self.select_max_shapes = select_max_shapes
        self.orthonormalize = iso if orthonormalize is None else bool(orthonormalize)
        self.weighting = weighting
        self.max_cycles_per_edge = max_cycles_per_edge
        self.dense_max = dense_max
        if not _positive(latent_tol):
            raise ValueError(f"latent_tol must be a positive number, got {latent_tol!r}")
        if latent_tol_early is not None and not _positive(latent_tol_early):
            raise ValueError(
                f"latent_tol_early must be a positive number or None, got {latent_tol_early!r}"
            )
        self.latent_tol = latent_tol
        self.latent_tol_early = latent_tol_early
        if latent_dtype not in ("auto", "float32", "float64"):
            raise ValueError(
                f"latent_dtype must be 'auto', 'float32' or 'float64', got {latent_dtype!r}"
            )
        self.latent_dtype = latent_dtype
        if sample_maps not in SAMPLE_MAPS:
            raise ValueError(
                f"sample_maps must be one of {', '.join(map(repr, SAMPLE_MAPS))}, "
                f"got {sample_maps!r}"
            )
        self.sample_maps = sample_maps
        self.seed = seed
        self.executor = executor
        self.progress = progress

    def get_params(self) -> dict:
        return {
            "k_init": self.k_init,
            "k_final": self.k_final,
            "step": self.step,
            "iso": self.iso,
            "symmetrize_by": self.symmetrize_by,
            "latent_fraction": self.latent_fraction,
            "latent_truncation": self.latent_truncation,
            "dense_last": self.dense_last,
            "final_iterations": self.final_iterations,
            "select_max_shapes": self.select_max_shapes,
            "orthonormalize": self.orthonormalize,
            "weighting": self.weighting,
            "max_cycles_per_edge": self.max_cycles_per_edge,
            "dense_max": self.dense_max,
            "latent_tol": self.latent_tol,
            "latent_tol_early": self.latent_tol_early,
            "latent_dtype": self.latent_dtype,
            "sample_maps": self.sample_maps,
            "seed": self.seed,
        }

    def fit(self, shapes: Sequence[Shape], network: MapNetwork) -> CZOResult:
        """Refine ``network`` (maps ``T_ij`` on the shapes' vertices) into a :class:`CZOResult`."""
        # Every step is many small products: one BLAS thread, parallelism across tasks
        # (measured: multi-threaded OpenBLAS made the small GEMMs and the eigh 10x slower).
        # Each iteration frees and reallocates arrays of 100 MB and more: kept (czo.memory).
        with blas_threads(1), keep_freed_memory():
            return self._fit(shapes, network)

    def _fit(self, shapes: Sequence[Shape], network: MapNetwork) -> CZOResult:
        check_fit_inputs(shapes, network, self.k_final, type(self).__name__, connected=True)
        with runner_for(self.executor) as run:
            return self._iterate(shapes, network, run)

    @property
    def iterations(self) -> list[int]:
        """Dimension of every iteration: the schedule, then :attr:`final_iterations` more at
        ``k_final``."""
        return self.ks + [self.ks[-1]] * self.final_iterations

    def _iterate(self, shapes: Sequence[Shape], network: MapNetwork, run: Runner) -> CZOResult:
        """Algorithm 1.  Per-shape and per-edge work runs in ``run``, where each shape's
        basis is put once; only functional maps come back and latent bases go out."""
        edges = network.edges
        if self.iso:
            edges = sorted(set(edges) | {(j, i) for i, j in edges})
        pairs = sorted({(min(i, j), max(i, j)) for i, j in edges})
        data = run.put([SampledBasis.of(s, self.k_final) for s in shapes])
        # The samples' basis rows and least-squares factor, once per shape for every k.
        factors = [run.submit(sample_factor, d) for d in data]
        ks = self.iterations
        # Iterations from this one on are encoded from maps on every vertex (dense_last).
        first_dense = len(self.ks) - 1 if self.dense_last else len(ks)
        truncations = (self.latent_truncation,)
        if self.latent_truncation == "select":
            small = self.select_max_shapes is None or len(shapes) <= self.select_max_shapes
            # Beyond select_max_shapes the second reading would double the latent solves of
            # a network where they dominate: the hybrid, the smaller worst case, runs alone.
            truncations = _SELECT_BETWEEN if small else ("hybrid",)
        runs = [_Run(t) for t in truncations]
        # Surface patches prune the searches on every vertex and the result's dense maps (by
        # the runner, once per shape; None for shapes where the full search is faster:
        # mesh_patches).
        patches = [run.submit(mesh_patches, s.mesh) for s in shapes]
        # Both runs of "select" compare before the searches on every vertex, their main cost.
        compare_at = min(max(first_dense - 1, 0), len(ks) - 1)
        selection: dict[str, float] = {}
        # The functional edges (j, i) are the same at every dimension: their 3-cycles once.
        cycles = (
            self._cycles(sorted((j, i) for i, j in edges)) if self.weighting == "voting" else None
        )
        # Where the latent solve is iterative, two readings run side by side, one thread
        # each: such a solve gains little from a second thread at these sizes (FAUST_r, n k =
        # 9500, float32: 2.6 s on one, 2.9 s on two), so each takes its share of the cores;
        # their per-edge tasks share the runner.  The dense solver holds the GIL: there the
        # readings run in turn (side by side, camel_gallop took 5-8 % longer).  The maps are
        # the same either way (latent_eigenvectors' n_threads).  The threads are the
        # executor's (--jobs N), so that a smaller pool also bounds the latent step.
        budget = pool_threads(self.executor)
        latent_threads = max(1, budget // len(runs))
        both_wall = 0.0  # wall time of the iterations with both readings

        def advance(r: _Run, t: int, maps: bool, threads: int | None) -> None:
            """Steps 0-3 of iteration ``t`` of run ``r``, and step 4 if ``maps``."""
            self._refine(r, t, ks[t], shapes, network, edges, data, factors, cycles, run, threads)
            if maps:
                self._next_maps(r, t + 1 >= first_dense, data, factors, patches, pairs, run)

        steps = iter(self.progress(self.ks)) if self.progress is not None else None
        with ThreadPoolExecutor(len(runs)) as sides:
            for t, k in enumerate(ks):
                if steps is not None and t < len(self.ks):
                    next(steps)
                n = len(runs)
                compare = n > 1 and t == compare_at
                maps = t + 1 < len(ks) and not compare
                started = time.perf_counter()
                if 1 < n <= budget and not solved_densely(len(shapes), k, self.dense_max):
                    list(sides.map(advance, runs, [t] * n, [maps] * n, [latent_threads] * n))
                else:
                    for r in runs:
                        advance(r, t, maps, budget)
                if n > 1:
                    both_wall += time.perf_counter() - started
                if compare:
                    watch = Stopwatch()
                    selection = self._compare(runs, shapes, factors, pairs, run)
                    best = min(runs, key=lambda r: selection[r.truncation])
                    # "select": the wall time the second reading added, and the comparison.
                    extra = max(both_wall - best.seconds, 0.0)
                    best.watch.seconds["select"] = extra + watch.lap("select")
                    runs = [best]
                    if t + 1 < len(ks):
                        on_vertices = t + 1 >= first_dense
                        self._next_maps(best, on_vertices, data, factors, patches, pairs, run)
                for r in runs:
                    r.history.append(
                        IterationRecord(k, r.weights, r.watch.seconds, r.latent.iterations)
                    )
        if steps is not None:
            next(steps, None)
        (r,) = runs
        full = partial(embed, dense=True)
        dense = [run.submit(full, d, Y) for d, Y in zip(data, r.Ys, strict=True)]
        params = self.get_params()
        if self.latent_truncation == "select":
            params["selected_truncation"] = r.truncation
            params["selection_bijectivity"] = selection
        return CZOResult(
            names=[s.name for s in shapes],
            embeddings=run.gather(dense),
            cclb=r.Ys,
            history=r.history,
            params=params,
            patches=run.gather(patches),
        )

    def _refine(
        self,
        r: _Run,
        t: int,
        k: int,
        shapes: Sequence[Shape],
        network: MapNetwork,
        edges: list[tuple[int, int]],
        data: list,
        factors: list,
        cycles: np.ndarray | None,
        run: Runner,
        latent_threads: int | None,
    ) -> None:
        """Steps 0-3 of iteration ``t`` at dimension ``k`` of run ``r``: encode its maps,
        symmetrize, weigh (by ``cycles``, :meth:`_cycles`), and its latent bases ``r.Ys``
        (iterative solves on ``latent_threads`` threads, ``None``: the cores)."""
        r.watch = watch = Stopwatch()
        # Eq. (1): C_ji from T_ij, stored under the functional direction (j, i).  On every
        # vertex with the mass-weighted pseudo-inverse: a start that depended on the
        # farthest-point samples made some collections converge to a partly flipped
        # shape for some sample seeds (docs/benchmarks.md).
        # Every vertex: each edge task forms its source's pseudo-inverse (k x n_i)
        # itself: held for all shapes at once it was the largest array of the run.
        if r.on_vertices:
            sources = data
        else:
            sources = [run.submit(factor_pinv, f, k) for f in factors]
        if t == 0:
            keys = network.edges
            tasks = [
                run.submit(_encode_given, sources[i], data[j], network.maps[(i, j)], k)
                for i, j in keys
            ]
        else:
            keys = edges
            tasks = [
                run.submit(
                    _encode_from_pair,
                    sources[i],
                    data[j] if r.on_vertices else factors[j],
                    r.nn[(min(i, j), max(i, j))],
                    int(i > j),
                    k,
                )
                for i, j in keys
            ]
        fmaps = {(j, i): C for (i, j), C in zip(keys, run.gather(tasks), strict=True)}
        del sources, tasks
        watch.lap("encode")
        if self.iso:
            fmaps = symmetrize(fmaps, self.symmetrize_by)
        watch.lap("symmetrize")
        if cycles is not None:
            # A trusted point-wise edge T_ij is the functional edge (j, i).
            trusted = [(j, i) for i, j in network.trusted if (j, i) in fmaps]
            weights = voting_weights(
                fmaps,
                max_cycles_per_edge=self.max_cycles_per_edge,
                seed=self.seed,
                cycles=cycles,
                trusted=trusted,
            )
        else:
            weights = dict.fromkeys(fmaps, 1.0)
        watch.lap("voting")
        consistent = r.truncation == "consistent" or (
            r.truncation == "hybrid" and t + CONSISTENT_LAST >= len(self.iterations)
        )
        # Only the last iterations' bases make the output maps; the earlier ones only start
        # the next iteration, which corrects them (docs/benchmarks.md, "Latent solver, session 6").
        final = t + TIGHT_LAST >= len(self.iterations)
        tol = self.latent_tol if final or self.latent_tol_early is None else self.latent_tol_early
        r.Ys, r.latent = self._latent_bases(
            fmaps,
            weights,
            shapes,
            k,
            r.latent,
            consistent,
            tol,
            early=not final,
            threads=latent_threads,
        )
        del fmaps
        if self.orthonormalize:
            # On the threads: one polar factor per shape, 1.1 s per iteration on one thread at
            # 1000 shapes and k = 100.
            r.Ys = run_tasks(orthonormalize_columns, r.Ys)
        watch.lap("cclb")
        # Weights are computed on the functional edges (j, i); recorded point-wise.
        r.weights = {(i, j): w for (j, i), w in weights.items()}

    def _next_maps(
        self,
        r: _Run,
        on_vertices: bool,
        data: list,
        factors: list,
        patches: list,
        pairs: list[tuple[int, int]],
        run: Runner,
    ) -> None:
        """Step 4 of run ``r``: the maps of each pair by Eq. (5), on the samples or on every
        vertex (pruned by the shapes' ``patches``), for the next iteration's encoding."""
        r.on_vertices = on_vertices
        r.watch.restart()
        if on_vertices:
            full = partial(embed, dense=True)
            emb = [run.submit(full, d, Y) for d, Y in zip(data, r.Ys, strict=True)]
            r.nn = {
                (i, j): run.submit(_pair_maps_dense, emb[i], emb[j], patches[i], patches[j])
                for i, j in pairs
            }
        else:
            emb = [run.submit(embed_samples, f, Y) for f, Y in zip(factors, r.Ys, strict=True)]
            pair_maps = sinkhorn_soft_maps if self.sample_maps == "sinkhorn" else _pair_maps_samples
            r.nn = {(i, j): run.submit(pair_maps, emb[i], emb[j]) for i, j in pairs}
        # Wait, so that the stage is timed; the maps stay where they were computed.
        run.wait(list(r.nn.values()))
        r.watch.lap("p2p")

    def _compare(
        self,
        runs: list[_Run],
        shapes: Sequence[Shape],
        factors: list,
        pairs: list[tuple[int, int]],
        run: Runner,
    ) -> dict[str, float]:
        """``latent_truncation="select"``: each run's mean bijectivity defect between the
        samples of every pair (:func:`_sample_bijectivity`), by its truncation."""
        points = [s.mesh.vertices[s.samples] / np.sqrt(s.mesh.area) for s in shapes]
        scores = {}
        for r in runs:
            emb = [run.submit(embed_samples, f, Y) for f, Y in zip(factors, r.Ys, strict=True)]
            defects = [
                run.submit(_sample_bijectivity, emb[a], emb[b], points[a], points[b])
                for a, b in pairs
            ]
            scores[r.truncation] = float(np.mean(run.gather(defects)))
        return scores

    def _cycles(self, edges: list[tuple[int, int]]) -> np.ndarray:
        """The 3-cycles that voting weighs the functional ``edges`` by (:func:`three_cycles`)."""
        return three_cycles(edges, max_cycles_per_edge=self.max_cycles_per_edge, seed=self.seed)

    def _latent_dtype(self, size: int, early: bool, tol: float) -> type:
        """Precision of the iterative latent solver for ``n k = size`` and tolerance ``tol``
        (``latent_dtype``); ``early``: a solve before the last :data:`TIGHT_LAST`."""
        if self.latent_dtype == "auto":
            loose_early = early and tol >= FLOAT32_MIN_TOL
            return np.float32 if loose_early or size >= FLOAT32_MIN_SIZE else np.float64
        return np.dtype(self.latent_dtype).type

    def _latent_bases(
        self,
        fmaps: Mapping[tuple[int, int], np.ndarray],
        weights: Mapping[tuple[int, int], float],
        shapes: Sequence[Shape],
        k: int,
        start: LatentEigenvectors | None,
        consistent: bool,
        tol: float,
        early: bool,
        threads: int | None = None,
    ) -> tuple[list[np.ndarray], LatentEigenvectors]:
        """:func:`czo.sync.latent.cclb` warm-started from ``start`` (the previous dimension's
        eigenvectors, extra ones included): per shape ``(k, floor(fraction k))``, the most
        consistent directions when ``consistent``, else the first canonical ones; and the
        eigenvectors for the next dimension.  ``threads``: of the iterative solver."""
        m = max(1, int(np.floor(self.latent_fraction * k)))
        latent = latent_eigenvectors(
            fmaps,
            weights,
            len(shapes),
            k,
            m if consistent else k,
            dense_max=self.dense_max,
            tol=tol,
            start=start,
            n_threads=threads,
            dtype=self._latent_dtype(len(shapes) * k, early, tol),
            # An early solve converges the m pairs an iteration keeps; with the canonical
            # reading the other k - m are taken as they stand (latent_tol_early).
            converge=m if early and self.latent_tol_early is not None else None,
        )
        Ys = canonicalize(latent.bases(), [s.basis.evals[:k] for s in shapes])
        return (Ys if consistent else [Y[:, :m] for Y in Ys]), latent


@dataclass(eq=False)
class _Run:
    """Where one refinement of the network stands (``latent_truncation="select"`` keeps two).

    Attributes
    ----------
    truncation : its latent truncation (:data:`LATENT_TRUNCATIONS`, not ``"select"``).
    nn : ``{(a, b): handle}`` of the maps of each pair ``a < b`` for the next encoding.
    on_vertices : whether those maps (or the given ones, at first) are on every vertex.
    Ys : per shape ``(k, m)`` latent basis of the last iteration.
    latent : its eigenvectors, the warm start of the next.
    weights : ``{(i, j): omega}`` of the last iteration, by point-wise edge.
    watch : stage times of the current iteration.
    history : one :class:`IterationRecord` per finished iteration.
    """

    truncation: str
    nn: dict[tuple[int, int], Any] = field(default_factory=dict)
    on_vertices: bool = True
    Ys: list[np.ndarray] = field(default_factory=list)
    latent: LatentEigenvectors | None = None
    weights: dict[tuple[int, int], float] = field(default_factory=dict)
    watch: Stopwatch = field(default_factory=Stopwatch)
    history: list[IterationRecord] = field(default_factory=list)

    @property
    def seconds(self) -> float:
        """Time spent so far: the finished iterations and the current one."""
        done = sum(sum(h.seconds.values()) for h in self.history)
        return done + sum(self.watch.seconds.values())


def _sample_bijectivity(
    emb_a: np.ndarray, emb_b: np.ndarray, points_a: np.ndarray, points_b: np.ndarray
) -> float:
    """Mean bijectivity defect of Eq. (5) between the samples of a pair, both ways:
    ``||x - T_ba(T_ab(x))||`` over the samples ``x`` of each shape, with ``points`` the
    samples' positions ``(n_samples, 3)`` scaled to unit area and ``emb`` their embeddings
    ``(n_samples, m)``.  Needs no ground truth (``latent_truncation="select"``)."""
    ab, ba = mutual_nearest_neighbors(emb_a, emb_b)
    there = np.linalg.norm(points_a - points_a[ba[ab]], axis=1).mean()
    back = np.linalg.norm(points_b - points_b[ab[ba]], axis=1).mean()
    return float(there + back) / 2


def _pair_maps_samples(emb_a: np.ndarray, emb_b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (5) both ways between the samples of a pair (``sample_maps="nearest"``), from
    one float64 score matrix (:func:`mutual_nearest_neighbors`; float32 there moved
    camel_gallop's bijectivity and 3-cycle error by 0.5e-3: docs/benchmarks.md)."""
    return mutual_nearest_neighbors(emb_a, emb_b, dtype=np.float64)


def _pair_maps_dense(
    emb_a: np.ndarray, emb_b: np.ndarray, patches_a: Patches | None, patches_b: Patches | None
) -> tuple[np.ndarray, np.ndarray]:
    """Eq. (5) both ways on every vertex in float32 (twice as fast as float64; maps and
    metrics unchanged within 0.005e-3 on camel_gallop and TOSCA_r horse:
    docs/benchmarks.md), pruned where both shapes have surface patches
    (:func:`mesh_patches`, :func:`mutual_nearest_neighbors_pruned`)."""
    return mutual_nearest_neighbors_pruned(emb_a, emb_b, patches_a, patches_b)


def _encode_given(
    source: SampledBasis, target: SampledBasis, images: np.ndarray, k: int
) -> np.ndarray:
    """Eq. (1) on every vertex (:func:`encode_edge`) of the given map ``images`` ``(n_i,)``
    with the source's mass-weighted pseudo-inverse (:func:`basis_pinv_mass`)."""
    return encode_edge(basis_pinv_mass(source, k), target, images, k)


def _encode_from_pair(
    source: np.ndarray | SampledBasis,
    target: SampledBasis | SampleFactor,
    pair_maps: tuple,
    side: int,
    k: int,
) -> np.ndarray:
    """Eq. (1) with the images given by the maps of the pair ``(a, b)``, ``a < b``
    (:func:`mutual_nearest_neighbors`, or soft maps between the samples,
    :func:`sinkhorn_soft_maps`; ``side`` 0 for ``a -> b``, 1 for ``b -> a``):
    between all vertices (:func:`encode_edge`, ``source`` and ``target`` a
    :class:`SampledBasis`, the source's :func:`basis_pinv_mass` formed here) or between
    the samples (:func:`encode_on_samples`, ``source`` the ``(k, n_samples)``
    :func:`factor_pinv` of the source, ``target`` a :class:`SampleFactor`)."""
    if isinstance(target, SampleFactor):
        return encode_on_samples(source, target, pair_maps[side], k)
    return encode_edge(basis_pinv_mass(source, k), target, pair_maps[side], k)


def symmetrize(
    fmaps: Mapping[tuple[int, int], np.ndarray], by: str = "identity"
) -> dict[tuple[int, int], np.ndarray]:
    """Step (1) of Algorithm 1: restrict each pair to ``C_ij = C_ji^T``.

    For a pair with both maps one is kept and the other becomes its transpose; a map without
    its reverse gets the transpose as reverse.

    Parameters
    ----------
    fmaps : ``{(i, j): C_ij}``, each ``(k, k)``.
    by : ``"identity"``: keep the map with the smaller ``||C - I||_F`` (Algorithm 1 as
        printed); ``"orthogonality"``: the one with the smaller ``||C^T C - I||_F`` (pyFM
        1.3.1).  The orthogonality defect does not depend on the arbitrary signs of the
        eigenfunctions (``C -> S_j C S_i`` for sign matrices ``S``), the distance to the
        identity does.  Measured (× 10⁻³, docs/benchmarks.md): with ``"orthogonality"``
        camel_gallop's bijectivity 7.62 -> 6.86 and 3-cycle 10.85 -> 10.05, TOSCA_r horse
        13.0 -> 13.0, but TOSCA_r centaur 15.6 -> 44.8 (partly flipped, as pyFM's 40.3 on
        the same input): the default stays ``"identity"``.
    """
    if by not in SYMMETRIZE_BY:
        raise ValueError(f"symmetrize: by must be one of {SYMMETRIZE_BY}, got {by!r}")
    out = dict(fmaps)
    for i, j in fmaps:
        if (j, i) not in fmaps:
            out[(j, i)] = fmaps[(i, j)].T.copy()
        elif i < j:
            C_ij, C_ji = fmaps[(i, j)], fmaps[(j, i)]
            if _defect(C_ij, by) <= _defect(C_ji, by):
                out[(j, i)] = C_ij.T.copy()
            else:
                out[(i, j)] = C_ji.T.copy()
    return out


def _defect(C: np.ndarray, by: str) -> float:
    eye = np.eye(C.shape[1])
    return float(np.linalg.norm(C.T @ C - eye if by == "orthogonality" else C - eye))


def pairwise_czo(
    shape_1: Shape,
    shape_2: Shape,
    p2p_12: np.ndarray,
    p2p_21: np.ndarray,
    **params,
) -> tuple[np.ndarray, np.ndarray, CZOResult]:
    """Pairwise Consistent ZoomOut (Sec. 5.4): both directions refined jointly.

    Returns ``(p2p_12 (n_1,), p2p_21 (n_2,), result)``; ``params`` go to
    :class:`ConsistentZoomOut`.
    """
    net = MapNetwork.from_shapes([shape_1, shape_2], {(0, 1): p2p_12, (1, 0): p2p_21})
    res = ConsistentZoomOut(**params).fit([shape_1, shape_2], net)
    p2p_01, p2p_10 = res.p2p_pair(0, 1)
    return p2p_01, p2p_10, res
