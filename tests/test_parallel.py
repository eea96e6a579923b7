"""czo.parallel: tasks in worker processes (errors, warnings, a failing pool)."""

import gc
import os
import warnings
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor

import pytest
from threadpoolctl import threadpool_info

from czo.parallel import blas_threads, iter_in_processes, n_cores, process_count

needs_two_cores = pytest.mark.skipif(n_cores() < 2, reason="worker processes need 2 cores")


def _square(x: int, parent: int) -> tuple[int, bool]:
    """``x**2`` and whether it ran in a worker; a warning on odd ``x``, an error on 13."""
    if x == 13:
        raise ValueError(f"task {x} refuses")
    if x % 2:
        warnings.warn(f"odd {x}", UserWarning, stacklevel=1)
    return x * x, os.getpid() != parent


def _dies_in_a_worker(x: int, parent: int) -> tuple[int, bool]:
    """Ends its worker process abruptly on ``x == 2`` (as the out-of-memory killer would)."""
    if x == 2 and os.getpid() != parent:
        os._exit(3)
    return x * x, os.getpid() != parent


@needs_two_cores
def test_results_in_order_from_worker_processes_with_their_warnings():
    with pytest.warns(UserWarning) as caught:
        out = list(iter_in_processes(_square, [(x, os.getpid()) for x in range(6)]))
    assert [v for v, _ in out] == [0, 1, 4, 9, 16, 25]
    assert all(in_worker for _, in_worker in out)
    assert sorted(str(w.message) for w in caught) == ["odd 1", "odd 3", "odd 5"]


@needs_two_cores
def test_a_task_error_is_raised_as_itself_and_not_rerun():
    with pytest.raises(ValueError, match="task 13 refuses"), warnings.catch_warnings():
        warnings.simplefilter("error")  # no fallback warning, no note on dropped tasks
        try:
            list(iter_in_processes(_square, [(x, os.getpid()) for x in (2, 13, 4)]))
        finally:
            gc.collect()


@needs_two_cores
def test_a_killed_worker_leaves_the_remaining_tasks_to_this_process():
    args = [(x, os.getpid()) for x in range(5)]
    with pytest.warns(RuntimeWarning, match="worker processes failed.*run in this process") as w:
        out = list(iter_in_processes(_dies_in_a_worker, args))
        gc.collect()  # joblib warns about dropped tasks when its generator goes
    assert len(w) == 1  # joblib's note on the tasks it dropped is not passed on
    assert [v for v, _ in out] == [0, 1, 4, 9, 16]
    assert not out[2][1]  # the task that killed its worker ran here
    # The next call gets working processes again.
    again = list(iter_in_processes(_square, [(x, os.getpid()) for x in (2, 4)]))
    assert again == [(4, True), (16, True)]


def test_process_count_follows_the_pool_it_replaces():
    cores = n_cores()
    assert process_count(None, 100) == (cores if cores >= 2 else 0)
    assert process_count(None, 1) == 0  # one task: no process worth starting
    with ThreadPoolExecutor(3) as pool:
        assert process_count(pool, 100) == 3  # --jobs 3
        assert process_count(pool, 2) == 2
    with ThreadPoolExecutor(1) as pool:
        assert process_count(pool, 100) == 0
    with ProcessPoolExecutor(2) as pool:
        assert process_count(pool, 100) == 0  # places its tasks itself


def test_blas_threads_limits_every_blas_library_and_restores_them():
    # NumPy's and SciPy's wheels each load their own OpenBLAS: the one controller of
    # blas_threads must hold both, though it is made once.
    import scipy.linalg  # noqa: F401

    def blas() -> list[int]:
        return [i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"]

    before = blas()
    for _ in range(2):
        with blas_threads(1):
            assert blas() == [1] * len(before)
        assert blas() == before
    limiter = blas_threads(1)
    assert blas() == [1] * len(before)
    limiter.restore_original_limits()
    assert blas() == before
