"""Compute floors of the stages of ``ConsistentZoomOut.fit`` and of the dense output maps.

The floor of a stage is the larger of its arithmetic at the machine's GEMM peak and its
unavoidable memory traffic at the machine's bandwidth::

    floor = max(flops / peak_flops, bytes / bandwidth)

counted for the work the algorithm has to do at each dimension ``k`` of the schedule (not
for what the implementation happens to do).  Per iteration at dimension ``k``, with
``m = floor(0.9 k)`` latent functions, ``n`` shapes, ``s`` samples per shape, ``N_i``
vertices, ``E`` directed edges refined (both directions of every pair for CZO-iso) and
``P`` unordered pairs:

* ``encode``: on the samples, per shape the least-squares pseudo-inverse (Gram ``2 s k^2``,
  two triangular solves ``2 s k^2``) and per edge ``C = Phi^+ Phi[T]`` (``2 s k^2``); from
  dense maps (the first dimension, and those at ``k_final`` with ``dense_last``)
  ``2 N k^2`` per map, reading the gathered rows ``N k`` floats;
* ``symmetrize``: two Frobenius norms and one transpose per pair (``3 k^2`` floats each);
* ``voting``: two ``k x k`` products per 3-cycle (``4 k^3``); the LP is not counted;
* ``cclb``: ``W`` (``2 k^3`` per edge), the dense symmetric eigensolver of ``N = n k`` for
  the ``m`` smallest pairs (tridiagonal reduction ``4/3 N^3``, back-transformation
  ``2 N^2 m``), the canonicalisation (``4 k m^2`` per shape, ``9 m^3``) and the polar
  factors (thin SVD ``6 k m^2 + 20 m^3`` and ``2 k m^2`` per shape);
* ``p2p``: the sample embeddings (``2 s k m`` per shape) and one score matrix per pair
  (``2 s^2 m``, reading both embeddings, ``2 s m`` floats: a tiled search keeps the scores
  in cache, so they cost no memory traffic); before each iteration at ``k_final`` (the
  last of the schedule and the ``final_iterations``) with ``dense_last`` the same on every
  vertex;
* ``select`` (``latent_truncation="select"``): the second reading's iterations on the
  samples (every stage above up to the first dense search, once more) and one score
  matrix per pair on the samples to compare the two.  The two readings run side by side,
  so the measured ``select`` is the wall time the second one added, and the other stages'
  seconds until the comparison include the time they shared the cores with it;
* ``dense maps``: the output maps of the given edges from the final embeddings,
  ``2 N_i N_j (m + 1)`` per pair, both directions from one score matrix (tiled scores stay
  in cache: no memory floor), plus the embeddings ``Phi_i Y_i`` (``2 N k m`` per shape).

``peak_flops`` defaults to 100 GFLOP/s (float64 DGEMM on both cores of the project machine,
docs/benchmarks.md) and ``bandwidth`` to a measured stream copy (:func:`measure_bandwidth`).
Used by ``bench/peers.py`` (``make bench-peers``), which prints each stage beside its floor.
"""

from __future__ import annotations

import time
from collections.abc import Sequence

import numpy as np

__all__ = [
    "PEAK_FLOPS",
    "STAGES",
    "first_dense",
    "stage_of",
    "stage_work",
    "stage_floors",
    "measure_bandwidth",
]

PEAK_FLOPS = 100e9
"""Float64 GEMM peak of both cores of the project machine (measured 95-102 GFLOP/s)."""

STAGES = (
    "encode (dense)",
    "encode (samples)",
    "symmetrize",
    "voting",
    "cclb",
    "p2p (samples)",
    "p2p (every vertex)",
    "select",
    "dense maps",
)
"""The stages of the profile, in pipeline order (``dense maps`` follows ``fit``).  The
``encode`` and ``p2p`` stages of ``fit`` are split by where they run: ``dense`` / ``every
vertex`` at the first dimension (encode) and around the iterations at ``k_final`` with
``dense_last``."""


def first_dense(ks: Sequence[int], dense_last: bool = True) -> int:
    """Index of the first iteration of ``ks`` (dimensions of every iteration, the final
    iterations included) encoded from maps on every vertex: the first at ``k_final``."""
    return list(ks).index(ks[-1]) if dense_last else len(ks)


def stage_of(stage: str, t: int, ks: Sequence[int], dense_last: bool = True) -> str:
    """Profile stage of :data:`STAGES` that ``fit``'s stage ``stage`` at iteration ``t`` of
    ``ks`` belongs to."""
    start = first_dense(ks, dense_last)
    if stage == "encode":
        return "encode (dense)" if t == 0 or t >= start else "encode (samples)"
    if stage == "p2p":
        return "p2p (every vertex)" if t + 1 >= start else "p2p (samples)"
    return stage


_F64 = 8


def stage_work(
    n_vertices: Sequence[int],
    n_samples: int,
    edges: Sequence[tuple[int, int]],
    given_edges: Sequence[tuple[int, int]],
    ks: Sequence[int],
    cycles_per_k: int,
    *,
    fraction: float = 0.9,
    dense_last: bool = True,
    select: bool = False,
) -> dict[str, tuple[float, float]]:
    """Flops and bytes of each stage, summed over the iterations.

    Parameters
    ----------
    n_vertices : ``(n,)`` vertex counts ``N_i``.
    n_samples : samples per shape ``s``.
    edges : directed edges ``(i, j)`` refined at every dimension (after symmetrisation).
    given_edges : directed edges of the given maps (encoded from dense maps at the first
        dimension, and the ones whose dense output maps are computed).
    ks : the dimension of every iteration, e.g. ``[20, 25, ..., 100, 100, 100, 100]``
        (the schedule, then the final iterations at ``k_final``).
    cycles_per_k : 3-cycles whose cost is computed per dimension.
    fraction : share of latent functions kept (``m = floor(fraction k)``).
    dense_last : the iterations at ``k_final`` are encoded from dense maps of the one before.
    select : ``latent_truncation="select"``: a second run of the iterations on the samples.

    Returns
    -------
    ``{stage: (flops, bytes)}`` for every stage of :data:`STAGES`.
    """
    N = np.asarray(n_vertices, dtype=float)
    n, s = len(N), float(n_samples)
    pairs = sorted({(min(i, j), max(i, j)) for i, j in edges})
    work = {stage: [0.0, 0.0] for stage in STAGES}

    def add(stage: str, flops: float, nbytes: float) -> None:
        work[stage][0] += flops
        work[stage][1] += nbytes

    start = first_dense(ks, dense_last)
    compare_at = min(max(start - 1, 0), len(ks) - 1)
    for t, k in enumerate(ks):
        m = max(1, int(np.floor(fraction * k)))
        last = t + 1 == len(ks)
        sample_maps = (
            n * 2 * s * k * m + len(pairs) * 2 * s * s * m,
            _F64 * len(pairs) * 2 * s * m,
        )
        # The second reading of "select" repeats the iterations up to the comparison.
        for stage_name in (None, "select") if select and t <= compare_at else (None,):

            def put(stage: str, flops: float, nbytes: float, into=stage_name) -> None:
                add(into or stage, flops, nbytes)

            if t == 0 or t >= start:
                enc = given_edges if t == 0 else edges
                put(
                    "encode (dense)",
                    sum(2 * N[i] * k * k for i, _ in enc),
                    _F64 * sum(N[i] * k for i, _ in enc),
                )
            else:
                put(
                    "encode (samples)",
                    n * 4 * s * k * k + len(edges) * 2 * s * k * k,
                    _F64 * len(edges) * s * k,
                )
            put("symmetrize", 0.0, _F64 * 3 * k * k * len(pairs))
            put("voting", cycles_per_k * 4.0 * k**3, _F64 * cycles_per_k * 3 * k * k)
            nk = n * k
            put(
                "cclb",
                len(edges) * 2.0 * k**3
                + 4.0 / 3.0 * nk**3
                + 2.0 * nk * nk * m
                + n * 4.0 * k * m * m
                + 9.0 * m**3
                + n * (8.0 * k * m * m + 20.0 * m**3),
                _F64 * nk * nk,
            )
            if stage_name == "select" and t == compare_at:
                # The comparison: both readings' maps between the samples.
                for _ in range(2):
                    put("p2p (samples)", *sample_maps)
            elif last:
                continue
            elif t + 1 >= start and stage_name is None:
                put(
                    "p2p (every vertex)",
                    sum(2 * N[i] * k * m for i in range(n))
                    + sum(2 * N[i] * N[j] * m for i, j in pairs),
                    _F64 * sum((N[i] + N[j]) * m for i, j in pairs),
                )
            else:
                put("p2p (samples)", *sample_maps)
    k = ks[-1]
    m = max(1, int(np.floor(fraction * k)))
    add(
        "dense maps",
        sum(2 * N[i] * k * m for i in range(n))
        # One score matrix per pair of the given edges serves both directions.
        + sum(2 * N[i] * N[j] * (m + 1) for i, j in {(min(e), max(e)) for e in given_edges}),
        _F64 * sum(N[i] * m for i in range(n)),
    )
    return {stage: (w[0], w[1]) for stage, w in work.items()}


def stage_floors(
    work: dict[str, tuple[float, float]],
    *,
    peak_flops: float = PEAK_FLOPS,
    bandwidth: float,
) -> dict[str, float]:
    """Floor in seconds of each stage: ``max(flops / peak_flops, bytes / bandwidth)``.

    Parameters
    ----------
    work : ``{stage: (flops, bytes)}`` (:func:`stage_work`).
    peak_flops : flop/s of the arithmetic (default :data:`PEAK_FLOPS`).
    bandwidth : bytes/s of memory traffic.
    """
    if peak_flops <= 0 or bandwidth <= 0:
        raise ValueError(
            f"peak_flops and bandwidth must be positive, got {peak_flops}, {bandwidth}"
        )
    return {stage: max(f / peak_flops, b / bandwidth) for stage, (f, b) in work.items()}


def measure_bandwidth(n_bytes: int = 256 * 2**20, repeat: int = 5) -> float:
    """Memory bandwidth in bytes/s: best of ``repeat`` copies of an ``n_bytes`` float64 array
    (each copy reads and writes ``n_bytes``)."""
    a = np.ones(n_bytes // _F64)
    b = np.empty_like(a)
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        np.copyto(b, a)
        best = min(best, time.perf_counter() - t0)
    return 2 * a.nbytes / best


def measure_gemm(n: int = 2048, repeat: int = 3) -> float:
    """Float64 GEMM flop/s on the BLAS threads this process has: best of ``repeat``."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal((n, n)), rng.standard_normal((n, n))
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        a @ b
        best = min(best, time.perf_counter() - t0)
    return 2.0 * n**3 / best
