"""Freed memory kept in the process during a refinement (czo.memory)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from czo.memory import _glibc, keep_freed_memory, malloc_set_by_environment

pytestmark = [
    pytest.mark.skipif(_glibc() is None, reason="glibc's malloc only"),
    pytest.mark.skipif(malloc_set_by_environment(), reason="malloc set by the environment"),
]

_MB = 1 << 20
_SIZE = 256 * _MB  # far above glibc's largest mmap threshold (32 MiB)


def _resident() -> int:
    """Resident bytes of this process (/proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def _freed_share() -> float:
    """Share of a freshly touched, then freed, array that left the resident memory."""
    a = np.ones(_SIZE // 8)
    held = _resident()
    del a
    return (held - _resident()) / _SIZE


def test_a_freed_array_goes_back_outside_and_stays_inside():
    assert _freed_share() > 0.9  # glibc's default: an mmap, unmapped when freed
    with keep_freed_memory() as kept:
        assert kept
        assert _freed_share() < 0.1
        a = np.ones(_SIZE // 8)  # the kept memory is reused: resident does not grow
        grown = _resident()
        del a
        b = np.ones(_SIZE // 8)
        assert _resident() - grown < 0.1 * _SIZE
        del b
    assert _freed_share() > 0.9  # defaults back on exit


def test_nested_blocks_restore_the_defaults_when_the_outermost_ends():
    with keep_freed_memory():
        with keep_freed_memory():
            pass
        assert _freed_share() < 0.1  # the inner exit left the setting in force
        held = _resident()
    # On the outer exit the kept memory is returned (malloc_trim).
    assert held - _resident() > 0.5 * _SIZE
    assert _freed_share() > 0.9


def test_switched_off_by_the_environment(monkeypatch):
    monkeypatch.setenv("CZO_KEEP_FREED_MEMORY", "0")
    with keep_freed_memory() as kept:
        assert not kept
        assert _freed_share() > 0.9


def test_left_alone_where_the_process_started_with_malloc_set(monkeypatch):
    # glibc reads its settings when the process starts: a variable set later (as Dask does
    # for its workers) changes nothing here, one set at the start is left in force.
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    with keep_freed_memory() as kept:
        assert kept
    monkeypatch.delenv("MALLOC_TRIM_THRESHOLD_")
    code = (
        "from czo.memory import keep_freed_memory\n"
        "with keep_freed_memory() as kept:\n"
        "    print(kept)"
    )
    env = dict(os.environ, GLIBC_TUNABLES="glibc.malloc.trim_threshold=1048576")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"
