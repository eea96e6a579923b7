"""Running the per-shape and per-edge work on a Dask cluster.

Pass a ``dask.distributed.Client`` wherever an ``executor`` is taken
(:func:`czo.geometry.shape.prepare_shapes`, :func:`czo.initial_maps.network.init_network`,
:class:`czo.sync.consistent.ConsistentZoomOut` and the other refinements), or run
``czo sync --scheduler ADDRESS`` (``local:N`` starts a ``LocalCluster`` of ``N`` worker
processes).  The global steps (voting, latent bases) run on the client; everything per shape
(eigenbases, descriptors, pseudo-inverses, embeddings) and per edge (initial maps, encoding,
nearest neighbours) runs as tasks.  Each shape's data is scattered once; task results stay
on the workers until a later task or the client asks for them, so a per-edge task receives
just its two shapes' data.  Every task runs with one BLAS thread, so the maps are
bit-identical to those of the local thread pool with the same seed.

Requires ``pip install "consistent-zoomout[dask]"``.  See docs/cluster.md.
"""

from __future__ import annotations

import copy
import json
import os
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from czo.parallel import blas_threads

__all__ = ["DaskRunner", "dask_client", "realign", "scheduler_file_address"]


def _has_unaligned(obj: Any, depth: int = 0) -> bool:
    if isinstance(obj, np.ndarray):
        return not obj.flags.aligned
    if isinstance(obj, (tuple, list)):
        return any(_has_unaligned(x, depth) for x in obj)
    if isinstance(obj, dict):
        return any(_has_unaligned(x, depth) for x in obj.values())
    if depth < 4 and hasattr(obj, "__dict__"):
        return any(_has_unaligned(x, depth + 1) for x in vars(obj).values())
    return False


def realign(obj: Any) -> Any:
    """``obj`` with every array it holds aligned (copies only where needed).

    Arrays deserialised from Dask's message frames may be unaligned, and numpy multiplies
    unaligned matrices without BLAS, in another summation order: the last bits would differ
    from the thread pool's results.
    """
    if isinstance(obj, np.ndarray):
        return obj if obj.flags.aligned else np.require(obj, requirements="A")
    if isinstance(obj, tuple):
        return tuple(realign(x) for x in obj)
    if isinstance(obj, list):
        return [realign(x) for x in obj]
    return copy.deepcopy(obj) if _has_unaligned(obj) else obj


def _one_blas_thread(fn: Callable, *args: Any) -> Any:
    with blas_threads(1):
        return fn(*(realign(a) for a in args))


class DaskRunner:
    """:class:`czo.parallel.Runner` on a ``dask.distributed.Client``.

    ``put`` scatters (each value once, to one worker; other workers fetch it from there);
    ``submit`` runs ``fn(*args)`` on a worker with one BLAS thread, resolving handle
    arguments there; arguments and gathered results are :func:`realign`-ed.
    """

    def __init__(self, client: Any) -> None:
        self.client = client

    def __enter__(self) -> DaskRunner:
        return self

    def __exit__(self, *exc: object) -> None:
        return None

    def put(self, values: Sequence[Any]) -> list[Any]:
        return self.client.scatter(list(values), hash=False)

    def submit(self, fn: Callable, *args: Any) -> Any:
        return self.client.submit(_one_blas_thread, fn, *args, pure=False)

    def gather(self, handles: Sequence[Any]) -> list[Any]:
        return [realign(x) for x in self.client.gather(list(handles))]

    def wait(self, handles: Sequence[Any]) -> None:
        from distributed import wait

        wait(list(handles))


def scheduler_file_address(path: str | os.PathLike, timeout: float | None = None) -> str:
    """The scheduler address in a Dask scheduler file (``{"address": "tcp://..."}``).

    A scheduler writes its file when it starts, so a missing file is waited for, but only
    for ``timeout`` seconds (default: Dask's connect timeout,
    ``distributed.comm.timeouts.connect``, 30 s), as an unreachable address is; Dask's own
    client would wait forever, and fails with an ``AssertionError`` on a file that holds no
    address.

    Raises
    ------
    ValueError
        The file did not appear in time, is not JSON or holds no ``address``; names it.
    OSError
        The file cannot be read (a folder, no permission).
    """
    if timeout is None:
        import dask.config
        from dask.utils import parse_timedelta

        timeout = parse_timedelta(dask.config.get("distributed.comm.timeouts.connect"), "s")
    path = Path(path)
    deadline = time.monotonic() + timeout
    while not path.exists():
        if time.monotonic() >= deadline:
            raise ValueError(f"scheduler file {path} not found (waited {timeout:g} s)")
        time.sleep(0.1)
    text = path.read_text(encoding="utf-8", errors="replace")
    try:
        address = json.loads(text).get("address") if text.strip() else None
    except (ValueError, AttributeError):
        address = None
    if not isinstance(address, str) or not address:
        raise ValueError(
            f"scheduler file {path} holds no scheduler address (expected JSON with an "
            "'address' such as \"tcp://host:8786\", as dask-scheduler --scheduler-file writes)"
        )
    return address


@contextmanager
def dask_client(scheduler: str) -> Iterator[Any]:
    """A client of the scheduler at ``scheduler`` (``"tcp://host:8786"``, a scheduler file
    path ending in ``.json``: :func:`scheduler_file_address`), or of a new ``LocalCluster``
    of ``N`` single-threaded worker processes for ``"local:N"``; closed (and the local
    cluster stopped) on exit."""
    try:
        from distributed import Client, LocalCluster
    except ImportError:  # pragma: no cover - depends on the installation
        raise ImportError("Dask is not installed: pip install 'consistent-zoomout[dask]'") from None
    if scheduler.startswith("local:"):
        n = scheduler.split(":", 1)[1]
        if not n.isdigit() or int(n) < 1:
            raise ValueError(f"--scheduler local:N needs N >= 1 workers, got {scheduler!r}")
        with (
            LocalCluster(
                n_workers=int(n), threads_per_worker=1, processes=True, dashboard_address=None
            ) as cluster,
            Client(cluster) as client,
        ):
            yield client
    elif scheduler.endswith(".json"):
        with Client(scheduler_file_address(scheduler)) as client:
            yield client
    else:
        with Client(scheduler) as client:
            yield client
