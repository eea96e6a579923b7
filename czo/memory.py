"""Freed memory kept in the process while a refinement runs (glibc's ``malloc`` only).

glibc serves each allocation above its mmap threshold (at most 32 MiB) with a fresh
``mmap`` and gives it back to the kernel when it is freed.  A refinement frees and
reallocates arrays of 100 MB and more at every iteration (the latent solver's blocks and
workspaces).  Where the kernel's free pages go back to a hypervisor (virtual machines with
free page reporting, such as the 2-core machine of docs/benchmarks.md), touching such an
array again costs about 7 s per GB: a 1000-shape latent solve took 17.2-18.0 s with glibc's
defaults and 10.6-11.0 s with freed memory kept (docs/benchmarks.md, "Latent solver,
session 8").

:func:`keep_freed_memory` sets glibc's ``M_MMAP_MAX`` to 0 (allocations from the main
thread come from the heap) and ``M_TRIM_THRESHOLD`` to its largest value, 2 GiB (the heap
is not shrunk while less than that is free at its top), then restores glibc's defaults and
returns the kept memory (``malloc_trim``) on exit.  Allocations of worker threads above
64 MiB still use ``mmap``.  The process's resident memory then stays at its peak until the
end of the block; the peak itself is measured in docs/benchmarks.md.

``CZO_KEEP_FREED_MEMORY=0`` turns it off.  It also does nothing elsewhere than glibc, and in
a process that started with glibc's ``malloc`` set by its environment (``GLIBC_TUNABLES``
with ``glibc.malloc.*``, or a ``MALLOC_*_`` variable), which it would otherwise override.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import os
import platform
import threading
from collections.abc import Iterator
from contextlib import contextmanager

__all__ = ["keep_freed_memory", "malloc_set_by_environment"]

_M_TRIM_THRESHOLD = -1
_M_MMAP_MAX = -4
# glibc's defaults, restored on exit.  Setting either one also fixes the mmap threshold
# where it stands (glibc otherwise raises it as mmapped blocks are freed).
_DEFAULT_TRIM_THRESHOLD = 128 * 1024
_DEFAULT_MMAP_MAX = 65536
_INT_MAX = 2**31 - 1

_lock = threading.Lock()
_depth = 0


@functools.cache
def _glibc() -> ctypes.CDLL | None:
    """glibc, or ``None`` where the C library is another one or cannot be loaded."""
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
    except OSError:
        return None


_MALLOC_VARIABLES = (
    "MALLOC_MMAP_MAX_",
    "MALLOC_MMAP_THRESHOLD_",
    "MALLOC_TRIM_THRESHOLD_",
    "MALLOC_TOP_PAD_",
    "MALLOC_ARENA_MAX",
)


@functools.cache
def _startup_environment() -> dict[str, str]:
    """The environment this process started with, which is what glibc read (Dask, for one,
    sets ``MALLOC_TRIM_THRESHOLD_`` in ``os.environ`` later, for its worker processes)."""
    try:
        with open("/proc/self/environ", "rb") as f:
            items = f.read().split(b"\0")
    except OSError:
        return dict(os.environ)
    pairs = (item.partition(b"=") for item in items)
    return {k.decode(errors="replace"): v.decode(errors="replace") for k, sep, v in pairs if sep}


def malloc_set_by_environment() -> bool:
    """Whether this process started with glibc's ``malloc`` configured by its environment
    (then it is left alone)."""
    env = _startup_environment()
    tunables = env.get("GLIBC_TUNABLES", "")
    return "glibc.malloc." in tunables or any(v in env for v in _MALLOC_VARIABLES)


def _enabled() -> bool:
    off = os.environ.get("CZO_KEEP_FREED_MEMORY", "1").strip().lower() in ("0", "false", "no")
    return not off and not malloc_set_by_environment()


@contextmanager
def keep_freed_memory() -> Iterator[bool]:
    """Keep freed memory in the process inside the block (module docstring).

    Nested blocks (and blocks in several threads) share one setting: glibc's defaults come
    back when the outermost block ends.  Yields whether the setting is in force (``False``
    without glibc, with ``CZO_KEEP_FREED_MEMORY=0`` or in a process started with ``malloc``
    set by its environment).
    """
    global _depth
    libc = _glibc() if _enabled() else None
    if libc is None:
        yield False
        return
    with _lock:
        if _depth == 0:
            libc.mallopt(_M_MMAP_MAX, 0)
            libc.mallopt(_M_TRIM_THRESHOLD, _INT_MAX)
        _depth += 1
    try:
        yield True
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                libc.mallopt(_M_MMAP_MAX, _DEFAULT_MMAP_MAX)
                libc.mallopt(_M_TRIM_THRESHOLD, _DEFAULT_TRIM_THRESHOLD)
                libc.malloc_trim(0)
