"""Input folders (czo.io.folders): mesh scans, map-file names, map folders written and read."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from czo.errors import InputError
from czo.io.folders import (
    find_meshes,
    map_file_readings,
    read_map_folder,
    unique_stems,
    write_map_folder,
)
from czo.io.meshes import save_off
from tests.conftest import sphere_mesh


def test_written_map_folder_reads_back_with_names_that_contain_the_separator(tmp_path):
    meshes = [
        dataclasses.replace(sphere_mesh(n, seed=n), name=name)
        for n, name in [(300, "camel_01"), (320, "camel_02"), (340, "horse")]
    ]
    rng = np.random.default_rng(0)
    maps = {
        (i, j): rng.integers(0, meshes[j].n_vertices, meshes[i].n_vertices)
        for i, j in [(0, 1), (1, 0), (1, 2)]
    }
    names = [m.name for m in meshes]
    assert write_map_folder(tmp_path / "maps", maps.items(), names, base=1) == 3
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == [
        "camel_01_camel_02.map", "camel_02_camel_01.map", "camel_02_horse.map"
    ]  # fmt: skip
    back = read_map_folder(tmp_path / "maps", meshes, base=1)
    assert sorted(back) == sorted(maps)
    for e, p2p in maps.items():
        np.testing.assert_array_equal(back[e], p2p)


def test_map_file_names_read_against_the_known_shapes(tmp_path):
    known = ["a", "a_b", "b", "b_c", "c"]
    assert map_file_readings(tmp_path / "a_c.map", known) == [("a", "c")]
    assert sorted(map_file_readings(tmp_path / "a_b_c.map", known)) == [("a", "b_c"), ("a_b", "c")]
    assert map_file_readings(tmp_path / "x_y.npy", known) == []


def test_mesh_folder_scan(tmp_path):
    mesh = sphere_mesh(100)
    save_off(tmp_path / "b.off", mesh.vertices, mesh.faces)
    save_off(tmp_path / "a.off", mesh.vertices, mesh.faces)
    (tmp_path / "notes.txt").write_text("not a mesh")
    assert [p.name for p in find_meshes(tmp_path)] == ["a.off", "b.off"]
    save_off(tmp_path / "a.OFF", mesh.vertices, mesh.faces)
    with pytest.raises(InputError, match="two meshes named 'a'"):
        find_meshes(tmp_path)
    with pytest.raises(InputError, match="two meshes named 'x'"):
        unique_stems([tmp_path / "x.off", tmp_path / "x.ply"])
    with pytest.raises(InputError, match="mesh folder not found"):
        find_meshes(tmp_path / "missing")
