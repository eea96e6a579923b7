"""Tests for czo.io.mapfiles: map and landmark files, bases, validation messages, atomic writes."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from czo.errors import MapError
from czo.io.mapfiles import read_landmarks, read_p2p, write_p2p


def write(path: Path, text: str) -> Path:
    path.write_bytes(text.encode("latin-1"))
    return path


@pytest.mark.parametrize("suffix", [".map", ".txt", ".npy"])
@pytest.mark.parametrize("base", [0, 1])
def test_round_trip(tmp_path, suffix, base):
    p2p = np.array([3, 0, 2, 2, 1], dtype=np.int32)
    path = tmp_path / f"a_b{suffix}"
    write_p2p(path, p2p, base=base)
    got = read_p2p(path, base=base, n_source=5, n_target=4)
    assert got.dtype == np.int64
    np.testing.assert_array_equal(got, p2p)
    assert [p.name for p in tmp_path.iterdir()] == [path.name]  # no temporary left behind


def test_text_file_is_base_shifted(tmp_path):
    path = tmp_path / "m.map"
    write_p2p(path, np.array([0, 4]), base=1)
    assert path.read_text() == "1\n5\n"
    np.testing.assert_array_equal(read_p2p(path, base=1), [0, 4])
    np.testing.assert_array_equal(read_p2p(path, base=0), [1, 5])


def test_write_overwrites_atomically_and_validates(tmp_path):
    path = tmp_path / "m.map"
    write_p2p(path, np.array([1, 2]))
    write_p2p(path, np.array([7]))
    assert path.read_text() == "7\n"
    with pytest.raises(MapError, match="1-D integer"):
        write_p2p(path, np.array([0.5]))
    with pytest.raises(MapError, match="negative"):
        write_p2p(path, np.array([-1, 0]))
    with pytest.raises(MapError, match="base must be 0 or 1"):
        write_p2p(path, np.array([0]), base=2)
    assert path.read_text() == "7\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["m.map"]


def test_tolerates_whitespace_crlf_and_trailing_blank_lines(tmp_path):
    path = write(tmp_path / "m.map", " 2\r\n0 \r\n1\r\n\r\n\n")
    np.testing.assert_array_equal(read_p2p(path, base=0, n_source=3, n_target=3), [2, 0, 1])


def test_missing_file_names_it(tmp_path):
    for reader in (read_p2p, read_landmarks):
        with pytest.raises(FileNotFoundError, match="nope.map"):
            reader(tmp_path / "nope.map", base=0)
    with pytest.raises(FileNotFoundError, match="nope.npy"):
        read_p2p(tmp_path / "nope.npy", base=0)


@pytest.mark.parametrize(
    "text, message",
    [
        ("1\n2.5\n3\n", r"m\.map: line 2: expected one integer vertex index, got '2\.5'"),
        ("1\nabc\n", r"line 2: .*'abc'"),
        ("1\n\n2\n", r"line 2: .*got ''"),
        ("1 2\n3\n", r"line 1: .*'1 2'"),
        ("1\n99999999999999999999\n", r"line 2: .*'99999999999999999999'"),
        ("", "holds no indices"),
        ("\n \n", "holds no indices"),
        ("1\n\xe9\n", "not an ASCII text file"),
    ],
)
def test_malformed_text(tmp_path, text, message):
    path = write(tmp_path / "m.map", text)
    with pytest.raises(MapError, match=message):
        read_p2p(path, base=0)


def test_line_count_and_range(tmp_path):
    path = write(tmp_path / "m.map", "1\n2\n3\n")
    with pytest.raises(MapError, match=r"m\.map: 3 entries, expected 4 \(one per source"):
        read_p2p(path, base=1, n_source=4)
    with pytest.raises(MapError, match=r"line 3: target vertex 3 out of range \[1, 2\]"):
        read_p2p(path, base=1, n_target=2)
    # Off-by-one in the base is the usual mistake: the message says so.
    with pytest.raises(MapError, match="is it 1-based"):
        read_p2p(path, base=0, n_target=3)
    zero = write(tmp_path / "z.map", "0\n1\n")
    with pytest.raises(MapError, match=r"line 1: .*out of range \[1, 2\].*is it 0-based"):
        read_p2p(zero, base=1, n_target=2)
    with pytest.raises(MapError, match=r"out of range >= 1"):
        read_p2p(zero, base=1)


@pytest.mark.parametrize("base", [2, -1, True])
def test_bad_base(tmp_path, base):
    path = write(tmp_path / "m.map", "1\n")
    with pytest.raises(MapError, match=r"m\.map: index base must be 0 or 1"):
        read_p2p(path, base=base)
    with pytest.raises(MapError, match="index base must be 0 or 1"):
        read_landmarks(path, base=base)


def test_npy_validation(tmp_path):
    path = tmp_path / "m.npy"
    np.save(path, np.array([0.0, 1.0]))
    with pytest.raises(MapError, match=r"m\.npy: expected a 1-D integer array"):
        read_p2p(path, base=0)
    np.save(path, np.zeros((2, 2), dtype=int))
    with pytest.raises(MapError, match="1-D integer"):
        read_p2p(path, base=0)
    np.save(path, np.array([0, 5]))
    with pytest.raises(MapError, match=r"entry 2: target vertex 5 out of range \[0, 4\]"):
        read_p2p(path, base=0, n_target=5)
    path.write_bytes(b"not numpy")
    with pytest.raises(MapError, match="cannot read .npy"):
        read_p2p(path, base=0)


def test_landmarks_with_and_without_coordinates(tmp_path):
    with_xyz = write(tmp_path / "a.vts", "  1590     0.97  0.20  0.01\n   12 1 2 3\n")
    np.testing.assert_array_equal(read_landmarks(with_xyz, base=0, n_vertices=1591), [1590, 12])
    plain = write(tmp_path / "b.vts", "5\n1\n")
    np.testing.assert_array_equal(read_landmarks(plain, base=1, n_vertices=5), [4, 0])
    with pytest.raises(MapError, match=r"b\.vts: line 1: vertex id 5 out of range \[1, 4\]"):
        read_landmarks(plain, base=1, n_vertices=4)


@pytest.mark.parametrize(
    "text, message",
    [
        ("1 2\n", "line 1: expected a vertex id, optionally followed by x y z; got 2 fields"),
        ("1\n2 0 0 0 0\n", "line 2: .*got 5 fields"),
        ("1\n\n2\n", "line 2: .*got 0 fields"),
        ("1.5 0 0 0\n", r"line 1: expected an integer vertex id, got '1\.5'"),
        ("1 0 x 0\n", "line 1: coordinates are not numbers"),
    ],
)
def test_landmarks_malformed(tmp_path, text, message):
    with pytest.raises(MapError, match=message):
        read_landmarks(write(tmp_path / "a.vts", text), base=0)


def test_reading_5000_lines_round_trips(tmp_path):
    # Speed of the readers is measured by the benchmarks, never asserted here.
    rng = np.random.default_rng(0)
    p2p = rng.integers(0, 5000, 5000)
    path = tmp_path / "big.map"
    write_p2p(path, p2p, base=1)
    vts = tmp_path / "big.vts"
    vts.write_text("".join(f"{i} 0.1 0.2 0.3\n" for i in p2p))
    np.testing.assert_array_equal(read_p2p(path, base=1, n_source=5000, n_target=5000), p2p)
    np.testing.assert_array_equal(read_landmarks(vts, base=0, n_vertices=5000), p2p)


def test_write_leaves_no_temporary_on_failure(tmp_path, monkeypatch):
    path = tmp_path / "m.map"

    def boom(src, dst):
        raise OSError("disk full")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        write_p2p(path, np.array([0, 1]))
    assert list(tmp_path.iterdir()) == []
