"""Parallelism: two settings, each with one meaning everywhere in czo.

* ``executor`` -- where independent tasks run (one per edge, shape or pair): a
  :class:`concurrent.futures.Executor`, default ``None`` = a thread pool over
  :func:`n_cores` (one task runs inline), or a ``dask.distributed.Client`` (any object
  with ``scatter``, ``submit`` and ``gather``; :mod:`czo.cluster`).  Every API that runs
  such tasks takes it (estimators of :mod:`czo.methods`,
  :func:`czo.geometry.shape.prepare_shapes`, :func:`czo.initial_maps.network.init_network`),
  and runs them through :func:`run_tasks` or a :class:`Runner`, with BLAS limited to one
  thread per task so that pools never stack.  Two exceptions to the default thread pool,
  for work that holds the GIL: the eigenbases of :func:`~czo.geometry.shape.prepare_shapes`
  and the probes of :func:`~czo.evaluation.quality.network_probes` run in worker processes
  (:func:`iter_in_processes`) when they are enough work, as many as the default pool's or
  a given thread pool's threads (:func:`process_count`).
* ``n_jobs`` -- threads inside ONE nearest-neighbour search
  (:func:`czo.maps.knn.nearest_neighbors` and the functions that end in one, e.g.
  :func:`czo.maps.convert.p2p_from_fmap`, :func:`czo.sync.zoomout.zoomout`,
  :meth:`czo.sync.consistent.CZOResult.p2p`), default ``None`` = all cores for a large
  search; code that runs as a task passes 1.

The command line's ``--jobs N`` sets both: a pool of ``N`` threads and ``n_jobs=N``; the
pool's size also bounds the threads of work that runs outside the tasks, such as CZO's
latent solve (:func:`pool_threads`).

Two ways to run tasks: :func:`run_tasks` (``fn(item)`` for every item, in order) and a
:class:`Runner` (:func:`runner_for`), a task graph whose arguments may be handles to data
already where the tasks run.  :class:`LocalRunner` passes arrays by reference;
:class:`czo.cluster.DaskRunner` scatters each shape's data to the cluster once and keeps
task results on the workers, so a per-edge task receives only its two shapes' data.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import Executor, Future, ThreadPoolExecutor
from typing import Any, Protocol

from threadpoolctl import ThreadpoolController

__all__ = [
    "Runner",
    "LocalRunner",
    "runner_for",
    "is_dask_client",
    "check_executor",
    "iter_tasks",
    "run_tasks",
]
__all__ += ["iter_in_processes", "process_count", "pool_threads", "n_cores", "blas_threads"]

_controller: ThreadpoolController | None = None


def blas_threads(n: int) -> Any:
    """BLAS (and OpenMP) limited to ``n`` threads, as ``threadpoolctl.threadpool_limits(n)``:
    a context manager (or call ``restore_original_limits()`` on the result).

    One controller serves every call, made at the first after NumPy's and SciPy's BLAS are
    loaded: ``threadpool_limits`` looks up the loaded libraries at each call, 0.2-2 ms, and
    a FAUST_r latent solve made 525 calls (1.81-2.15 s with it, 1.12-1.33 s with the one
    controller).  The limit is process-wide, as the libraries' thread counts are.
    """
    global _controller
    if _controller is None:
        import numpy  # noqa: F401  (their BLAS libraries loaded before the controller looks)
        import scipy.linalg  # noqa: F401

        _controller = ThreadpoolController()
    return _controller.limit(limits=n)


class Runner(Protocol):
    """Where tasks run.  Handles returned by ``put`` and ``submit`` may be passed as arguments
    of later ``submit`` calls; ``gather`` turns handles into values, in order; ``wait`` blocks
    until tasks are done, leaving their results where they are."""

    def put(self, values: Sequence[Any]) -> list[Any]: ...

    def submit(self, fn: Callable, *args: Any) -> Any: ...

    def gather(self, handles: Sequence[Any]) -> list[Any]: ...

    def wait(self, handles: Sequence[Any]) -> None: ...


class LocalRunner:
    """Tasks in a ``concurrent.futures.Executor`` (default: a thread pool over the cores).

    Data stays where it is (``put`` is the identity).  A task's handle arguments are resolved
    before it is submitted, so tasks never wait on each other inside the pool.  Use as a
    context manager: BLAS is limited to one thread (process-wide) inside it, and a pool it
    created is shut down on exit.
    """

    def __init__(self, executor: Executor | None = None) -> None:
        self._own = executor is None
        self.executor = ThreadPoolExecutor(n_cores()) if executor is None else executor

    def __enter__(self) -> LocalRunner:
        self._blas = blas_threads(1)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._own:
            self.executor.shutdown()
        self._blas.restore_original_limits()

    def put(self, values: Sequence[Any]) -> list[Any]:
        return list(values)

    def submit(self, fn: Callable, *args: Any) -> Future:
        args = tuple(a.result() if isinstance(a, Future) else a for a in args)
        return self.executor.submit(fn, *args)

    def gather(self, handles: Sequence[Any]) -> list[Any]:
        return [h.result() if isinstance(h, Future) else h for h in handles]

    def wait(self, handles: Sequence[Any]) -> None:
        self.gather(handles)


def is_dask_client(executor: object) -> bool:
    """Whether ``executor`` looks like a ``dask.distributed.Client`` (duck-typed)."""
    return all(callable(getattr(executor, a, None)) for a in ("scatter", "submit", "gather"))


def check_executor(executor: object) -> None:
    """Raise ``TypeError`` unless ``executor`` is ``None``, executor-like (``submit`` and
    ``map``, as :class:`concurrent.futures.Executor`) or a Dask client."""
    if executor is None or is_dask_client(executor):
        return
    if not all(callable(getattr(executor, a, None)) for a in ("submit", "map")):
        raise TypeError(
            "executor must be a concurrent.futures.Executor, a dask.distributed.Client or "
            f"None, got a {type(executor).__name__}"
        )


def runner_for(executor: Executor | Any | None) -> LocalRunner | Runner:
    """A :class:`Runner` for an executor, a Dask client, or ``None`` (a local thread pool).

    The result is a context manager.

    Raises
    ------
    TypeError
        Anything else (:func:`check_executor`).
    """
    check_executor(executor)
    if is_dask_client(executor):
        from czo.cluster import DaskRunner

        return DaskRunner(executor)
    return LocalRunner(executor)


def iter_tasks(fn: Callable, items: Sequence, executor: Executor | Any | None = None) -> Iterator:
    """Yield ``fn(item)`` in order, computed in ``executor`` (default: a thread pool).

    BLAS is limited to one thread per task while the tasks run, so the pools never stack.
    ``executor`` may be any :class:`concurrent.futures.Executor` or a
    ``dask.distributed.Client`` (then ``fn`` is shipped with every task: keep it small);
    anything else is a ``TypeError`` (:func:`check_executor`).
    """
    check_executor(executor)
    items = list(items)
    if executor is None and len(items) <= 1:
        yield from (fn(x) for x in items)
        return
    with blas_threads(1):
        if is_dask_client(executor):
            with runner_for(executor) as run:
                yield from run.gather([run.submit(fn, x) for x in items])
        elif executor is None:
            with ThreadPoolExecutor(n_cores()) as pool:
                yield from pool.map(fn, items)
        else:
            yield from executor.map(fn, items)


def run_tasks(fn: Callable, items: Sequence, executor: Executor | Any | None = None) -> list:
    """``list(iter_tasks(...))``."""
    return list(iter_tasks(fn, items, executor))


def _recording(fn: Callable, args: tuple) -> tuple[bool, Any, list]:
    """``fn(*args)`` with one BLAS thread, in a worker: ``(True, value, warnings)``, or
    ``(False, exception, warnings)`` when it raised (so the caller can tell the task's own
    error from a failure of the pool)."""
    with warnings.catch_warnings(record=True) as caught, blas_threads(1):
        warnings.simplefilter("always")
        try:
            ok, value = True, fn(*args)
        except Exception as exc:
            ok, value = False, exc
    return ok, value, [(str(w.message), w.category) for w in caught]


def process_count(executor: Executor | Any | None, n_tasks: int) -> int:
    """Worker processes for ``n_tasks`` tasks whose library calls hold the GIL, given the
    executor a caller was handed: :func:`n_cores` for the default ``None``, the thread
    count of a :class:`~concurrent.futures.ThreadPoolExecutor` (``--jobs N``: its threads
    would run such tasks one after the other), 0 for any other executor or a Dask client
    (they place tasks themselves); at most ``n_tasks``, and 0 where that is below 2."""
    if executor is not None and not isinstance(executor, ThreadPoolExecutor):
        return 0
    workers = min(pool_threads(executor), n_tasks)
    return workers if workers >= 2 else 0


def pool_threads(executor: Executor | Any | None) -> int:
    """Threads that work outside the tasks may use here, given the executor a caller was
    handed (a latent solve, which runs in the calling process): the thread count of a
    :class:`~concurrent.futures.ThreadPoolExecutor` (``--jobs N``), else :func:`n_cores`
    (the default pool's size; a Dask client or another executor runs its tasks elsewhere,
    so the calling process has the cores)."""
    if isinstance(executor, ThreadPoolExecutor):
        return executor._max_workers  # the pool's size (no public accessor)
    return n_cores()


def iter_in_processes(
    fn: Callable, arg_tuples: Sequence[tuple], workers: int | None = None
) -> Iterator:
    """Yield ``fn(*args)`` for every ``args`` in order, computed in ``workers`` (default
    :func:`n_cores`) worker processes, for work whose library calls hold the GIL (threads
    would run it one task after the other).

    The workers are joblib's loky executor: reused across calls (one starts in about a
    second), one BLAS thread each, and a script without an ``if __name__ == "__main__"``
    guard is not run again in them.  ``fn`` and the arguments must pickle (a module-level
    function or a :func:`functools.partial` of one).  Warnings raised in a worker are
    raised again here, where the caller sees and filters them, and so is an exception
    raised by ``fn``.  When the pool itself fails (its workers cannot start, one is killed,
    e.g. by the out-of-memory killer, or a result cannot be sent back), a
    :class:`RuntimeWarning` says so and the tasks not yet yielded run in this process, one
    after the other.
    """
    from joblib import Parallel, delayed

    arg_tuples = list(arg_tuples)
    workers = max(1, min(n_cores() if workers is None else workers, len(arg_tuples)))
    tasks = (delayed(_recording)(fn, args) for args in arg_tuples)

    def pool() -> Iterator:  # started by the first next(), inside the try below
        yield from Parallel(workers, backend="loky", return_as="generator")(tasks)

    results = pool()
    for done in range(len(arg_tuples)):
        try:
            ok, value, caught = next(results)
        except Exception as exc:  # the pool's: a task's own error comes back as a value
            _drop(results)
            first = (str(exc).strip().splitlines() or [""])[0]
            warnings.warn(
                f"worker processes failed ({type(exc).__name__}: {first}); the "
                f"{len(arg_tuples) - done} tasks left run in this process",
                RuntimeWarning,
                stacklevel=3,
            )
            yield from (fn(*args) for args in arg_tuples[done:])
            return
        for message, category in caught:
            warnings.warn(message, category, stacklevel=3)
        if not ok:
            _drop(results)
            raise value
        yield value


def _drop(results: Iterator) -> None:
    """Close joblib's result generator early, without its warning about the tasks it drops
    (after an error they do not matter, or they run again here)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", r"\d+ tasks (have been|which were)", UserWarning)
        results.close()


def n_cores() -> int:
    """Cores this process may use."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1
