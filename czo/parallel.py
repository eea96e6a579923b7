"""Per-task parallelism: any ``concurrent.futures.Executor``, one BLAS thread per task."""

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
