"""Parallelism: two settings, each with one meaning everywhere in czo.

* ``executor`` -- where independent tasks run (one per edge, shape or pair): a
  :class:`concurrent.futures.Executor`, default ``None`` = a thread pool over
  :func:`n_cores` (one task runs inline).  Every API that runs such tasks takes it
  (estimators of :mod:`czo.methods`, :func:`czo.geometry.shape.prepare_shapes`,
  :func:`czo.initial_maps.network.init_network`), and runs them through :func:`run_tasks`,
  which limits BLAS to one thread per task so that pools never stack.  A Dask cluster works
  through ``dask.distributed.Client(...).get_executor()``.
* ``n_jobs`` -- threads inside ONE nearest-neighbour search
  (:func:`czo.maps.knn.nearest_neighbors` and the functions that end in one, e.g.
  :func:`czo.maps.convert.p2p_from_fmap`, :func:`czo.sync.zoomout.zoomout`,
  :meth:`czo.sync.consistent.CZOResult.p2p`), default ``None`` = all cores for a large
  search; code that runs as a task passes 1.

The command line's ``--jobs N`` sets both: a pool of ``N`` threads and ``n_jobs=N``.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, ThreadPoolExecutor

from threadpoolctl import threadpool_limits


def iter_tasks(fn: Callable, items: Sequence, executor: Executor | None = None) -> Iterator:
    """Yield ``fn(item)`` in order, computed in ``executor`` (default: a thread pool).

    BLAS is limited to one thread per task while the tasks run, so the pools never stack.
    Any :class:`concurrent.futures.Executor` works, e.g. ``dask.distributed.Client(...)
    .get_executor()`` for a cluster.
    """
    items = list(items)
    if executor is None and len(items) <= 1:
        yield from (fn(x) for x in items)
        return
    with threadpool_limits(1):
        if executor is None:
            with ThreadPoolExecutor(n_cores()) as pool:
                yield from pool.map(fn, items)
        else:
            yield from executor.map(fn, items)


def run_tasks(fn: Callable, items: Sequence, executor: Executor | None = None) -> list:
    """``list(iter_tasks(...))``."""
    return list(iter_tasks(fn, items, executor))


def n_cores() -> int:
    """Cores this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1
