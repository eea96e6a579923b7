"""Tests for czo.io.atomic: permissions follow the umask, failures leave the old file whole."""

from __future__ import annotations

import os
import stat

import numpy as np
import pytest

from czo.io.atomic import atomic_write, atomic_write_text, current_umask
from czo.io.mapfiles import write_p2p


@pytest.fixture
def umask_027():
    old = os.umask(0o027)
    yield
    os.umask(old)


def test_current_umask_reads_the_process_umask(umask_027):
    assert current_umask() == 0o027


def test_files_get_the_permissions_of_the_umask(tmp_path, umask_027):
    text = atomic_write_text(tmp_path / "a.txt", "hello")
    p2p = tmp_path / "m.map"
    write_p2p(p2p, np.array([1, 0, 2]))
    for path in (text, p2p):
        assert stat.S_IMODE(path.stat().st_mode) == 0o640


def test_a_failed_write_keeps_the_old_file_and_leaves_no_temporary(tmp_path):
    path = atomic_write_text(tmp_path / "r.txt", "old")

    def broken(fh):
        fh.write(b"half")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        atomic_write(path, broken)
    assert path.read_text() == "old"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.txt"]
