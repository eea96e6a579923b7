"""Hostile input: every bad file, option or call ends in one clear error, or in the documented
handling with a correct result (docs/guarantees.md).

CLI cases run as subprocesses, all at once from one fixture (each test then checks its own
run): exit status, a single ``czo: error:`` line naming the culprit, no traceback, and that
nothing was written or replaced.  The collection is tiny (4 shapes of about 300 vertices,
``k 6:12:3``, 100 samples) so the whole module stays fast.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import signal
import subprocess
import sys
import textwrap
import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pytest

import czo
from czo.cli import main
from czo.datasets.synthetic import make_collection
from czo.errors import MapError, MeshError, NetworkError
from czo.geometry.mesh import Mesh
from czo.geometry.shape import Shape
from czo.geometry.spectral import Basis, compute_basis
from czo.io.folders import write_map_folder
from czo.io.mapfiles import write_p2p
from czo.io.meshes import load_mesh, save_off
from czo.io.results import read_result
from czo.methods import make_method
from tests.conftest import assert_clean_error, mean_error, run_czo, run_python

K = "6:12:3"
K_FINAL = 12
SAMPLES = "100"


# --------------------------------------------------------------------------- data


@pytest.fixture(scope="module")
def coll():
    return make_collection(4, 300, seed=1)


def _base_maps(coll) -> dict[tuple[int, int], np.ndarray]:
    rng = np.random.default_rng(0)
    return {(i, j): coll.noisy_map(i, j, 0.05, rng) for i in range(4) for j in range(4) if i != j}


def _avoid(p2p: np.ndarray, vertex: int, mesh: Mesh) -> np.ndarray:
    """``p2p`` with every image ``vertex`` moved to a mesh neighbour of it."""
    f = mesh.faces[(mesh.faces == vertex).any(axis=1)][0]
    out = p2p.copy()
    out[out == vertex] = int(f[f != vertex][0])
    return out


@pytest.fixture(scope="module")
def data(coll, tmp_path_factory):
    """meshes/, maps0/ (0-based), maps1_fit/ (1-based, never n) and a synced result."""
    root = tmp_path_factory.mktemp("hostile")
    (root / "meshes").mkdir()
    for m in coll.meshes:
        save_off(root / "meshes" / f"{m.name}.off", m.vertices, m.faces)
    maps = _base_maps(coll)
    write_map_folder(root / "maps0", maps.items(), coll.names)
    # 1-based files without the value n, 0-based ones without 0: both readings fit.
    avoid_last = {
        (i, j): _avoid(p, coll.meshes[j].n_vertices - 1, coll.meshes[j])
        for (i, j), p in maps.items()
    }
    avoid_0 = {(i, j): _avoid(p, 0, coll.meshes[j]) for (i, j), p in maps.items()}
    write_map_folder(root / "maps1_fit", avoid_last.items(), coll.names, base=1)
    write_map_folder(root / "maps0_fit", avoid_0.items(), coll.names)
    rc = main([*_sync_args(root, root / "result.npz"), "--cache", str(root / "cache")])
    assert rc == 0
    return root


def _sync_args(w: Path, out: Path, maps: str = "maps0", base: str = "0") -> list[str]:
    return [
        "sync", str(w / "meshes"), "--maps", str(w / maps), "--map-base", base,
        "--k", K, "--samples", SAMPLES, "--out", str(out), "-q",
    ]  # fmt: skip


def _off_lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _write_lines(path: Path, lines: list[str]) -> None:
    path.write_text("\n".join(lines) + "\n")


# --------------------------------------------------------------------------- CLI cases


@dataclass
class Case:
    """A CLI run in its own copy ``w`` of the data: ``setup(w)`` breaks something and returns
    the error line's needles; ``argv(w)`` is the command line; ``rc`` the exit status."""

    setup: object
    argv: object = None
    keep: tuple[str, ...] = ()  # files (relative to w) that must be byte-identical after
    no_work: bool = True  # the run stopped before computing any eigenbasis
    subprocess: bool = False  # run as ``python -m czo.cli`` (else ``czo.cli.main`` here)


def _sync_case(w: Path) -> list[str]:
    return [*_sync_args(w, w / "out.npz"), "--cache", str(w / "cache")]


def _mesh(w: Path, t: int = 1) -> Path:
    return w / "meshes" / f"shape_{t:02d}.off"


def _edit_off(w: Path, line: int, text: str) -> tuple[str, ...]:
    """Replace line ``line`` (1-based; negative: from the end) of shape_01.off."""
    path = _mesh(w)
    lines = _off_lines(path)
    index = line - 1 if line > 0 else len(lines) + line
    lines[index] = text
    _write_lines(path, lines)
    return path.name, f"line {index + 1}"


def _off_cut(w: Path) -> tuple[str, ...]:
    path = _mesh(w)
    _write_lines(path, _off_lines(path)[:-5])
    return path.name, "cut short"


def _off_extra(w: Path) -> tuple[str, ...]:
    path = _mesh(w)
    lines = _off_lines(path)
    _write_lines(path, [*lines, "3 0 1 2"])
    return path.name, f"line {len(lines) + 1}", "does not match its header"


def _off_header_vertices(w: Path) -> tuple[str, ...]:
    # The header claims one vertex fewer: the file goes on one line after its announced end.
    path = _mesh(w)
    lines = _off_lines(path)
    nv, nf, ne = (int(x) for x in lines[1].split())
    lines[1] = f"{nv - 1} {nf} {ne}"
    _write_lines(path, lines)
    return path.name, f"line {nv + nf + 2}", "does not match its header"


def _off_point_cloud(w: Path) -> tuple[str, ...]:
    path = _mesh(w)
    lines = _off_lines(path)
    nv = int(lines[1].split()[0])
    _write_lines(path, ["OFF", f"{nv} 0 0", *lines[2 : 2 + nv]])
    return path.name, "point cloud"


def _binary(w: Path) -> tuple[str, ...]:
    _mesh(w).write_bytes(b"OFF\n3 1 0\n" + bytes(range(128, 256)))
    return _mesh(w).name, "line 3", "not a text file"


def _empty(w: Path) -> tuple[str, ...]:
    _mesh(w).write_bytes(b"")
    return _mesh(w).name, "empty file"


def _not_off(w: Path) -> tuple[str, ...]:
    _mesh(w).write_text("ply\nformat ascii 1.0\n")
    return _mesh(w).name, "line 1", "not an OFF file"


def _replace_mesh(w: Path, suffix: str, text: str) -> Path:
    _mesh(w).unlink()
    path = w / "meshes" / f"shape_01{suffix}"
    path.write_text(text)
    return path


def _ply_point_cloud(w: Path) -> tuple[str, ...]:
    head = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
    path = _replace_mesh(w, ".ply", head + "property float z\nend_header\n0 0 0\n1 0 0\n0 1 0\n")
    return path.name, "point cloud"


def _ply_cut(w: Path) -> tuple[str, ...]:
    m = load_mesh(_mesh(w))
    head = (
        f"ply\nformat ascii 1.0\nelement vertex {m.n_vertices}\nproperty float x\n"
        f"property float y\nproperty float z\nelement face {m.n_faces}\n"
        "property list uchar int vertex_indices\nend_header\n"
    )
    rows = [" ".join(map(str, v)) for v in m.vertices] + [f"3 {a} {b} {c}" for a, b, c in m.faces]
    path = _replace_mesh(w, ".ply", head + "\n".join(rows[:-3]) + "\n")
    return path.name, "cut short"


def _obj(w: Path, face: str) -> Path:
    m = load_mesh(_mesh(w))
    rows = [f"v {x} {y} {z}" for x, y, z in m.vertices] + [
        f"f {a + 1} {b + 1} {c + 1}" for a, b, c in m.faces
    ]
    rows[m.n_vertices + 4] = face
    return _replace_mesh(w, ".obj", "\n".join(rows) + "\n")


def _obj_bad_face(w: Path) -> tuple[str, ...]:
    n = load_mesh(_mesh(w)).n_vertices
    return _obj(w, "f 1 x 3").name, f"line {n + 5}"


def _obj_quad(w: Path) -> tuple[str, ...]:
    n = load_mesh(_mesh(w)).n_vertices
    return _obj(w, "f 1 2 3 4").name, f"line {n + 5}", "non-triangle"


def _unreferenced(w: Path) -> tuple[str, ...]:
    path = _mesh(w)
    lines = _off_lines(path)
    nv, nf, ne = (int(x) for x in lines[1].split())
    lines[1] = f"{nv + 1} {nf} {ne}"
    _write_lines(path, [*lines[: 2 + nv], "5 5 5", *lines[2 + nv :]])
    return path.name, "not referenced", f"vertex {nv}"


def _flat(w: Path) -> tuple[str, ...]:
    path = _mesh(w)
    lines = _off_lines(path)
    nv = int(lines[1].split()[0])
    flat = [f"{t} {t} {t}" for t in range(nv)]  # every face on one line: zero area
    _write_lines(path, [*lines[:2], *flat, *lines[2 + nv :]])
    return path.name, "degenerate"


def _huge(w: Path) -> tuple[str, ...]:
    path = _mesh(w)
    lines = _off_lines(path)
    lines[2] = "1e300 1e300 1e300"
    _write_lines(path, lines)
    return "shape_01", "overflows"


def _map(w: Path, name: str = "shape_01_shape_02.map") -> Path:
    return w / "maps0" / name


def _map_short(w: Path) -> tuple[str, ...]:
    lines = _map(w).read_text().splitlines()
    _write_lines(_map(w), lines[:-1])
    return _map(w).name, f"{len(lines) - 1} entries", f"expected {len(lines)}"


def _map_float(w: Path) -> tuple[str, ...]:
    lines = _map(w).read_text().splitlines()
    lines[7] = "3.5"
    _write_lines(_map(w), lines)
    return _map(w).name, "line 8", "'3.5'"


def _map_range(w: Path) -> tuple[str, ...]:
    lines = _map(w).read_text().splitlines()
    lines[3] = "100000"
    _write_lines(_map(w), lines)
    return _map(w).name, "line 4", "out of range"


def _map_npy_float(w: Path) -> tuple[str, ...]:
    path = _map(w)
    np.save(path.with_suffix(".npy"), np.loadtxt(path))
    path.unlink()
    return "shape_01_shape_02.npy", "integer array"


def _map_npz_named_npy(w: Path) -> tuple[str, ...]:
    # np.load reads a zip archive whatever its name: an AttributeError traceback before.
    path = _map(w)
    with path.with_suffix(".npy").open("wb") as fh:
        np.savez(fh, np.loadtxt(path, dtype=np.int64))
    path.unlink()
    return "shape_01_shape_02.npy", "an .npz archive, not a .npy array"


def _map_npy_beyond_int64(w: Path) -> tuple[str, ...]:
    # Read as int64 it wrapped round: the error quoted a value not in the file.
    path = _map(w)
    ids = np.loadtxt(path, dtype=np.uint64)
    ids[3] = 2**63 + 5
    np.save(path.with_suffix(".npy"), ids)
    path.unlink()
    return "shape_01_shape_02.npy", "entry 4: target vertex 9223372036854775813 out of range"


def _map_dangling_link(w: Path) -> tuple[str, ...]:
    # It was skipped in silence: the network lost an edge unnoticed.
    _map(w).unlink()
    _map(w).symlink_to(w / "gone.map")
    return "shape_01_shape_02.map", "symbolic link to a missing file"


def _map_twice(w: Path) -> tuple[str, ...]:
    np.save(_map(w).with_suffix(".npy"), np.loadtxt(_map(w), dtype=np.int64))
    return ("two files for the map shape_01 -> shape_02",)


def _landmarks_of_other_counts(w: Path) -> tuple[str, ...]:
    (w / "lm").mkdir()
    for t in range(4):
        _write_lines(w / "lm" / f"shape_{t:02d}.vts", [str(v) for v in range(4 if t == 2 else 5)])
    return "shape_02.vts", "4 landmarks", "shape_00.vts", "has 5"


def _topology(w: Path) -> list[str]:
    return [*_sync_case(w)[:2], "--topology", str(w / "pairs.txt"), *_sync_case(w)[6:]]


def _topology_apart(w: Path) -> tuple[str, ...]:
    _write_lines(w / "pairs.txt", ["shape_00 shape_01", "shape_02 shape_03"])
    return "pairs.txt", "do not connect", "not reachable from shape_00: shape_02, shape_03"


def _topology_binary(w: Path) -> tuple[str, ...]:
    (w / "pairs.txt").write_bytes(b"\xff\xfe\x00s")
    return "pairs.txt", "not a UTF-8 text file"


def _disconnected(w: Path) -> tuple[str, ...]:
    for p in (w / "maps0").iterdir():
        a, b = int(p.stem[6:8]), int(p.stem[15:17])
        if (a < 2) != (b < 2):
            p.unlink()
    return ("not connected",)


def _tiny_mesh(w: Path) -> tuple[str, ...]:
    import trimesh

    s = trimesh.creation.icosphere(1)  # 42 vertices
    save_off(w / "meshes" / "tiny.off", np.asarray(s.vertices), np.asarray(s.faces))
    return "tiny.off", "42 vertices", "50 eigenpairs of the --auto initial maps"


def _dangling_link(w: Path) -> tuple[str, ...]:
    # It was skipped in silence: the collection lost a shape unnoticed.
    (w / "meshes" / "shape_04.off").symlink_to(w / "gone.off")
    return "shape_04.off", "symbolic link to a missing file"


def _no_meshes(w: Path) -> tuple[str, ...]:
    shutil.rmtree(w / "meshes")
    (w / "meshes").mkdir()
    return ("no OFF, OBJ or PLY mesh",)


def _nothing(w: Path) -> tuple[str, ...]:
    return ()


def _out_over(rel: str):
    def setup(w: Path) -> tuple[str, ...]:
        return rel.rsplit("/", 1)[-1], "not a czo result"

    def argv(w: Path) -> list[str]:
        return [*_sync_args(w, w / rel), "--cache", str(w / "cache")]

    return setup, argv


def _readonly_dir(w: Path) -> tuple[str, ...]:
    (w / "ro").mkdir()
    (w / "ro").chmod(0o555)
    return "ro", "read-only"


def _readonly_result(w: Path) -> tuple[str, ...]:
    (w / "result.npz").chmod(0o444)
    return "result.npz", "read-only"


def _text_file(w: Path) -> tuple[str, ...]:
    (w / "notes.txt").write_text("my notes\n")
    return "notes.txt", "not a czo result"


def _add(w: Path, *extra: str, out: str | None = None) -> list[str]:
    shutil.copy(_mesh(w, 3), w / "new.off")
    args = ["add", str(w / "result.npz"), str(w / "new.off"), "--maps", str(w / "newmaps")]
    return [*args, *extra, *(["--out", str(w / out)] if out else []), "--cache", str(w / "cache")]


def _show(w: Path) -> list[str]:
    return ["show", str(w / "result.npz"), "shape_00", "shape_01"]


def _new_maps(w: Path, folder: str = "maps0") -> None:
    """Maps between 'new' (a copy of shape_03) and shape_00 / shape_01 in ``w/newmaps``."""
    (w / "newmaps").mkdir()
    for a, b in (("03", "00"), ("00", "03"), ("03", "01")):
        src = w / folder / f"shape_{a}_shape_{b}.map"
        name = f"{'new' if a == '03' else 'shape_' + a}_{'new' if b == '03' else 'shape_' + b}"
        shutil.copy(src, w / "newmaps" / f"{name}.map")


def _add_setup(folder: str = "maps0", *needles: str):
    def setup(w: Path) -> tuple[str, ...]:
        _new_maps(w, folder)
        return needles

    return setup


SYNC = _sync_case
CASES: dict[str, Case] = {
    # meshes: every reader names the file and, for text formats, the line
    "off bad coordinate": Case(lambda w: _edit_off(w, 7, "0.1 abc 0.3"), SYNC),
    "off nan coordinate": Case(lambda w: (*_edit_off(w, 5, "nan 0 0"), "non-finite"), SYNC),
    "off bad counts": Case(lambda w: (*_edit_off(w, 2, "three 1 0"), "counts"), SYNC),
    "off polygon": Case(lambda w: (*_edit_off(w, -1, "4 0 1 2 3"), "non-triangle"), SYNC),
    "off face out of range": Case(
        lambda w: (*_edit_off(w, -2, "3 0 1 9999"), "out of range"), SYNC
    ),
    "off face too short": Case(lambda w: (*_edit_off(w, -3, "3 0 1"), "3 integer"), SYNC),
    "off cut short": Case(_off_cut, SYNC),
    "off longer than header": Case(_off_extra, SYNC),
    "off header vertex count": Case(_off_header_vertices, SYNC),
    "off point cloud": Case(_off_point_cloud, SYNC),
    "off binary garbage": Case(_binary, SYNC),
    "off empty": Case(_empty, SYNC),
    "off not off": Case(_not_off, SYNC),
    "ply point cloud": Case(_ply_point_cloud, SYNC),
    "ply cut short": Case(_ply_cut, SYNC),
    "obj bad face": Case(_obj_bad_face, SYNC),
    "obj polygon": Case(_obj_quad, SYNC),
    "unreferenced vertex": Case(_unreferenced, SYNC),
    "all faces degenerate": Case(_flat, SYNC),
    "overflowing coordinates": Case(_huge, SYNC),
    "no meshes": Case(_no_meshes, SYNC),
    "mesh link to a missing file": Case(_dangling_link, SYNC),
    # map files
    "map too short": Case(_map_short, SYNC),
    "map not an integer": Case(_map_float, SYNC),
    "map out of range": Case(_map_range, SYNC),
    "map npy of floats": Case(_map_npy_float, SYNC),
    "map npz named npy": Case(_map_npz_named_npy, SYNC),
    "map npy beyond int64": Case(_map_npy_beyond_int64, SYNC),
    "map link to a missing file": Case(_map_dangling_link, SYNC),
    "map given twice": Case(_map_twice, SYNC),
    "disconnected network": Case(_disconnected, SYNC),
    # --topology FILE: checked before the bases (it was after them, and after the automatic
    # maps for a network that the pairs leave apart; a binary file's error named no file)
    "topology leaves shapes apart": Case(_topology_apart, _topology),
    "topology not a text file": Case(_topology_binary, _topology),
    "landmarks of other counts": Case(
        _landmarks_of_other_counts,
        lambda w: [*_sync_case(w)[:2], "--landmarks", str(w / "lm"), *_sync_case(w)[6:]],
    ),
    "1-based read as 0": Case(
        lambda w: ("shape_00_shape_01.map", "looks 1-based", "--map-base 1"),
        lambda w: [*_sync_args(w, w / "out.npz", "maps1_fit", "0"), "--cache", str(w / "c")],
    ),
    "0-based read as 1": Case(
        lambda w: ("shape_00_shape_01.map", "looks 0-based", "--map-base 0"),
        lambda w: [*_sync_args(w, w / "out.npz", "maps0_fit", "1"), "--cache", str(w / "c")],
    ),
    "maps without base": Case(
        lambda w: ("--map-base",),
        lambda w: [a for a in _sync_case(w) if a not in ("--map-base", "0")],
    ),
    # options
    "samples below k": Case(
        lambda w: ("--samples 8", "12"), lambda w: [*_sync_case(w), "--samples", "8"]
    ),
    "k below 3": Case(  # was "basis has 1 positive eigenvalues; need at least 2"
        lambda w: ("--k 2", "at least 3"), lambda w: [*_sync_case(w), "--k", "2"]
    ),
    "auto maps on a tiny mesh": Case(  # was "x: k=50 eigenpairs need ..." for --k 6:12:3
        _tiny_mesh,
        lambda w: [*_sync_case(w)[:2], "--auto", *_sync_case(w)[6:]],
    ),
    "k beyond the meshes": Case(
        lambda w: ("k=400", "vertices"),
        lambda w: [*_sync_case(w), "--k", "400", "--samples", "1000"],
        no_work=False,
    ),
    "missing map folder": Case(
        lambda w: ("--maps", "nope"),
        lambda w: [*_sync_args(w, w / "out.npz", "nope"), "--cache", str(w / "cache")],
    ),
    # outputs: never over an input or a non-result, checked before any work
    "out over an input mesh": Case(*_out_over("meshes/shape_02.off"), keep=("meshes",)),
    "out over an input map": Case(*_out_over("maps0/shape_00_shape_01.map"), keep=("maps0",)),
    "out over a text file": Case(
        _text_file, lambda w: [*_sync_args(w, w / "notes.txt"), "--cache", str(w / "cache")]
    ),
    "out in a read-only folder": Case(
        _readonly_dir, lambda w: [*_sync_args(w, w / "ro" / "r.npz"), "--cache", str(w / "c")]
    ),
    "out in a missing folder": Case(
        lambda w: ("nowhere", "does not exist"),
        lambda w: [*_sync_args(w, w / "nowhere" / "r.npz"), "--cache", str(w / "cache")],
    ),
    "out is a folder": Case(
        lambda w: ("is a folder",),
        lambda w: [*_sync_args(w, w / "meshes"), "--cache", str(w / "cache")],
        keep=("meshes",),
    ),
    "out over a read-only result": Case(
        _readonly_result,
        lambda w: [*_sync_args(w, w / "result.npz"), "--cache", str(w / "cache")],
        keep=("result.npz",),
    ),
    # czo add
    "add without base": Case(
        _add_setup("maps0", "--map-base"), lambda w: _add(w), keep=("result.npz",)
    ),
    "add with the wrong base": Case(
        _add_setup("maps1_fit", "looks 1-based"),
        lambda w: _add(w, "--map-base", "0"),
        keep=("result.npz",),
        no_work=False,
    ),
    "add out over the new mesh": Case(
        _add_setup("maps0", "new.off", "not a czo result"),
        lambda w: _add(w, "--map-base", "0", out="new.off"),
        keep=("result.npz", "new.off"),
    ),
    "add out over a map file": Case(
        _add_setup("maps0", "new_shape_00.map", "not a czo result"),
        lambda w: _add(w, "--map-base", "0", out="newmaps/new_shape_00.map"),
        keep=("result.npz", "newmaps"),
    ),
    "add into a read-only folder": Case(
        lambda w: (_new_maps(w), *_readonly_dir(w))[1:],
        lambda w: _add(w, "--map-base", "0", out="ro/r.npz"),
        keep=("result.npz",),
    ),
    # czo export
    "export over the result": Case(
        lambda w: ("result.npz", "a czo result"),
        lambda w: [
            "export",
            str(w / "result.npz"),
            "shape_00",
            "shape_01",
            "-o",
            str(w / "result.npz"),
        ],  # fmt: skip
        keep=("result.npz",),
    ),
    "export over a mesh": Case(
        lambda w: ("shape_00.off", "a mesh file"),
        lambda w: [
            "export",
            str(w / "result.npz"),
            "shape_00",
            "shape_01",
            "-o",
            str(_mesh(w, 0)),
        ],  # fmt: skip
        keep=("meshes",),
    ),
    "export into a read-only folder": Case(
        _readonly_dir,
        lambda w: [
            "export",
            str(w / "result.npz"),
            "shape_00",
            "shape_01",
            "-o",
            str(w / "ro" / "a.map"),
        ],  # fmt: skip
    ),
    "export all into a read-only folder": Case(
        _readonly_dir,
        lambda w: ["export", str(w / "result.npz"), "--all", "-o", str(w / "ro" / "maps")],
    ),
    # czo show: the picture never replaces anything but a picture
    "show png over an input mesh": Case(
        lambda w: ("shape_00.off", "not a PNG picture"),
        lambda w: [*_show(w), "--png", str(_mesh(w, 0))],
        keep=("meshes",),
    ),
    "show png over the result": Case(
        lambda w: ("result.npz", "not a PNG picture"),
        lambda w: [*_show(w), "--png", str(w / "result.npz")],
        keep=("result.npz",),
    ),
    "show png in a read-only folder": Case(
        _readonly_dir, lambda w: [*_show(w), "--png", str(w / "ro" / "sub" / "a.png")]
    ),
    "show curves of one pair": Case(  # --curves draws every pair: A B would be ignored
        lambda w: ("--curves", "shape_00", "shape_01"),
        lambda w: [*_show(w), "--curves", "--gt", str(w), "--png", str(w / "c.png")],
    ),
}


# One case of each kind also runs as a real subprocess (``python -m czo.cli``).
for _name in (
    "off bad coordinate", "off cut short", "ply point cloud", "map not an integer",
    "disconnected network", "1-based read as 0", "maps without base", "samples below k",
    "out over an input mesh", "out in a read-only folder", "add with the wrong base",
    "export over the result",
):  # fmt: skip
    CASES[_name] = replace(CASES[_name], subprocess=True)


def _copy_data(data: Path, w: Path) -> None:
    for name in ("meshes", "maps0", "maps1_fit", "maps0_fit"):
        shutil.copytree(data / name, w / name)
    shutil.copy(data / "result.npz", w / "result.npz")


def _snapshot(w: Path, rels: tuple[str, ...]) -> dict[str, bytes]:
    out = {}
    for rel in rels:
        p = w / rel
        for f in sorted(p.rglob("*")) if p.is_dir() else [p]:
            if f.is_file():
                out[str(f.relative_to(w))] = f.read_bytes()
    return out


def _run_here(argv: list[str]) -> subprocess.CompletedProcess:
    """``czo.cli.main(argv)`` in this process, captured like a subprocess run."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(argv)
    return subprocess.CompletedProcess(argv, rc, out.getvalue(), err.getvalue())


def _prepare(data: Path, tmp_path_factory, subprocess_cases: bool) -> dict:
    """``{name: (case, w, needles, snapshot of case.keep, argv)}`` for the chosen cases."""
    prepared = {}
    for name, case in CASES.items():
        if case.subprocess == subprocess_cases:
            w = tmp_path_factory.mktemp("case")
            _copy_data(data, w)
            needles = case.setup(w)
            argv = case.argv(w)
            prepared[name] = (case, w, needles, _snapshot(w, case.keep), argv)
    return prepared


@pytest.fixture(scope="module")
def cli_here(data, tmp_path_factory):
    """The in-process cases: ``{name: (case, w, needles, before, proc)}``."""
    prepared = _prepare(data, tmp_path_factory, False)
    return {name: (*p[:4], _run_here(p[4])) for name, p in prepared.items()}


@pytest.fixture(scope="module")
def cli_sub(data, tmp_path_factory):
    """The subprocess cases, run at once: ``{name: (case, w, needles, before, proc)}``."""
    prepared = _prepare(data, tmp_path_factory, True)
    with ThreadPoolExecutor(4) as pool:
        procs = list(pool.map(lambda argv: run_czo(*argv), [p[4] for p in prepared.values()]))
    return {name: (*p[:4], proc) for (name, p), proc in zip(prepared.items(), procs, strict=True)}


@pytest.mark.parametrize(
    "name",
    [pytest.param(n, marks=pytest.mark.slow) if c.subprocess else n for n, c in CASES.items()],
)
def test_cli_refuses_hostile_input(name, request):
    runs = request.getfixturevalue("cli_sub" if CASES[name].subprocess else "cli_here")
    case, w, needles, before, proc = runs[name]
    assert_clean_error(proc, *needles)
    assert _snapshot(w, case.keep) == before  # nothing replaced
    assert not list(w.rglob("*.tmp"))
    assert not (w / "out.npz").exists()
    if case.no_work:
        assert not (w / "cache").exists() and not (w / "c").exists()


# --------------------------------------------------------------------------- interruption

_INJECT = """
import os, signal, sys
import czo.io.results as results
import czo.sync.consistent as consistent
from czo.cli import main

sig = getattr(signal, sys.argv[1])
where = sys.argv[2]
if where == "write":
    write = results.atomic_write
    def atomic_write(path, fn):
        def partial(fh):
            fh.write(b"PK half a result")
            os.kill(os.getpid(), sig)
            fn(fh)
        return write(path, partial)
    results.atomic_write = atomic_write
else:  # in a worker thread, during the refinement
    call = consistent.mutual_nearest_neighbors
    def nn(*args, **kwargs):
        os.kill(os.getpid(), sig)
        return call(*args, **kwargs)
    consistent.mutual_nearest_neighbors = nn
sys.exit(main(sys.argv[3:]))
"""


@pytest.mark.slow
@pytest.mark.parametrize(
    "sig, where, rc",
    [("SIGTERM", "write", 143), ("SIGINT", "write", 130), ("SIGTERM", "refine", 143),
     ("SIGINT", "refine", 130), ("SIGHUP", "write", 129)],
)  # fmt: skip
def test_interrupted_sync_keeps_the_old_result(sig, where, rc, data, tmp_path):
    _copy_data(data, tmp_path)
    old = (tmp_path / "result.npz").read_bytes()
    argv = [*_sync_args(tmp_path, tmp_path / "result.npz"), "--cache", str(data / "cache")]
    proc = run_python("-c", textwrap.dedent(_INJECT), sig, where, *argv)
    assert proc.returncode == rc, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("czo: ") and "half-written" in lines[0]
    assert (tmp_path / "result.npz").read_bytes() == old
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["meshes", "maps0", "maps1_fit", "maps0_fit", "result.npz"]
    )


@pytest.mark.slow
def test_a_reader_that_went_away_ends_the_run_quietly(data, tmp_path):
    # czo sync ... | head -0: stdout is a pipe whose reader has closed it before czo writes.
    read_end, write_end = os.pipe()
    os.close(read_end)
    argv = [*_sync_args(data, tmp_path / "r.npz"), "--cache", str(data / "cache")]
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1"}
    try:
        proc = subprocess.run(
            [sys.executable, "-m", "czo.cli", *argv],
            stdout=write_end, stderr=subprocess.PIPE, text=True, env=env, timeout=300,
        )  # fmt: skip
    finally:
        os.close(write_end)
    assert proc.returncode == 128 + signal.SIGPIPE, proc.stderr
    assert proc.stderr == ""  # no traceback, no "error: Broken pipe"
    # The summary comes after the result, which is whole: the same maps as the fixture's.
    new, old = czo.load(tmp_path / "r.npz"), czo.load(data / "result.npz")
    assert np.array_equal(new.p2p(0, 1), old.p2p(0, 1))


@pytest.mark.slow
def test_interrupted_add_keeps_the_result_it_replaces(data, tmp_path):
    _copy_data(data, tmp_path)
    _new_maps(tmp_path)
    argv = [*_add(tmp_path, "--map-base", "0")[:-2], "--cache", str(data / "cache")]
    before = _snapshot(tmp_path, ("result.npz", "newmaps", "new.off"))
    proc = run_python("-c", textwrap.dedent(_INJECT), "SIGTERM", "write", *argv)
    assert proc.returncode == 143, proc.stderr
    assert proc.stderr.strip() == "czo: terminated by SIGTERM: no file was left half-written"
    assert _snapshot(tmp_path, ("result.npz", "newmaps", "new.off")) == before
    assert not list(tmp_path.glob(".*"))


# --------------------------------------------------------------------------- caches


def _entry(folder: Path) -> Path:
    (entry,) = folder.glob("basis-*.npz")
    return entry


def _flip_byte(path: Path) -> None:
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0x10
    path.write_bytes(bytes(raw))


def _resave(path: Path, **change) -> None:
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays.update(change)
    with open(path, "wb") as fh:
        np.savez(fh, **arrays)


def _nan_entry(path: Path) -> None:
    with np.load(path) as z:
        evecs = z["evecs"].copy()
    evecs[3, 2] = np.nan
    _resave(path, evecs=evecs)


def _wide_entry(path: Path) -> None:
    with np.load(path) as z:
        evecs = z["evecs"]
    _resave(path, evecs=np.hstack([evecs, evecs[:, :1]]))


def _other_mesh_entry(path: Path, other: Path) -> None:
    shutil.copy(other, path)


CORRUPTIONS = {
    "truncated": lambda p, o: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "zero-length": lambda p, o: p.write_bytes(b""),
    "bit-flipped": lambda p, o: _flip_byte(p),
    "nan entry": lambda p, o: _nan_entry(p),
    "wrong width": lambda p, o: _wide_entry(p),
    "edited values": lambda p, o: _resave(p, evals=np.zeros(K_FINAL)),
    "another mesh": lambda p, o: _other_mesh_entry(p, o),
    "not an npz": lambda p, o: p.write_text("hello"),
}


@pytest.mark.parametrize("kind", list(CORRUPTIONS))
def test_a_bad_cache_entry_is_recomputed_and_replaced(kind, coll, tmp_path):
    mesh, other = coll.meshes[0], coll.meshes[1]
    truth = compute_basis(mesh, K_FINAL, cache=False)
    compute_basis(other, K_FINAL, cache=tmp_path / "o")
    compute_basis(mesh, K_FINAL, cache=tmp_path)
    entry = _entry(tmp_path)
    CORRUPTIONS[kind](entry, _entry(tmp_path / "o"))
    with pytest.warns(UserWarning, match=f"cache entry {re.escape(str(entry))} .*recomputing"):
        basis = compute_basis(mesh, K_FINAL, cache=tmp_path)
    np.testing.assert_array_equal(basis.evecs, truth.evecs)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the replaced entry is good again
        again = compute_basis(mesh, K_FINAL, cache=tmp_path)
    np.testing.assert_array_equal(again.evecs, truth.evecs)


def test_wrong_k_in_an_entry_is_recomputed(coll, tmp_path):
    mesh = coll.meshes[0]
    compute_basis(mesh, K_FINAL + 2, cache=tmp_path)
    big = _entry(tmp_path)
    small = big.with_name(big.name.replace(f"-k{K_FINAL + 2}-", f"-k{K_FINAL}-"))
    big.rename(small)  # an entry for k + 2 under the name of k
    with pytest.warns(UserWarning, match="another mesh, k or Laplacian"):
        basis = compute_basis(mesh, K_FINAL, cache=tmp_path)
    assert basis.k == K_FINAL
    np.testing.assert_array_equal(basis.evecs, compute_basis(mesh, K_FINAL, cache=False).evecs)


@pytest.mark.parametrize("how", ["read-only folder", "folder is a file"])
def test_unwritable_cache_runs_without_it(how, coll, tmp_path):
    cache = tmp_path / "cache"
    if how == "read-only folder":
        cache.mkdir()
        cache.chmod(0o555)
    else:
        cache.write_text("not a folder")
    with pytest.warns(UserWarning, match=f"eigenbasis cache {re.escape(str(cache))} .*without"):
        basis = compute_basis(coll.meshes[0], K_FINAL, cache=cache)
    truth = compute_basis(coll.meshes[0], K_FINAL, cache=False)
    np.testing.assert_array_equal(basis.evecs, truth.evecs)
    assert not cache.is_dir() or not list(cache.iterdir())


@pytest.mark.slow
def test_cli_sync_with_a_damaged_and_a_read_only_cache(data, tmp_path):
    ref, _ = read_result(data / "result.npz")
    damaged = tmp_path / "damaged"
    shutil.copytree(data / "cache", damaged)
    entries = sorted(damaged.glob("basis-*.npz"))
    entries[0].write_bytes(entries[0].read_bytes()[:100])
    readonly = tmp_path / "readonly"
    readonly.mkdir()
    readonly.chmod(0o555)
    for cache, needle in ((damaged, "recomputing and replacing"), (readonly, "without a cache")):
        out = tmp_path / f"{cache.name}.npz"
        proc = run_czo(*_sync_args(data, out), "--cache", str(cache))
        assert proc.returncode == 0, proc.stderr
        warns = proc.stderr.strip().splitlines()
        assert warns and all(ln.startswith("czo: warning: ") for ln in warns), proc.stderr
        assert any(needle in ln and str(cache) in ln for ln in warns), proc.stderr
        result, _ = read_result(out)
        for a, b in zip(result.embeddings, ref.embeddings, strict=True):
            np.testing.assert_array_equal(a, b)
    assert not list(readonly.iterdir())


# --------------------------------------------------------------------------- determinism


def test_same_seed_gives_bit_identical_maps(data, tmp_path):
    """Two ``czo sync`` runs (1 and 2 worker threads, cold cache) give the same file contents."""
    outs = []
    for jobs in ("1", "2"):
        out = tmp_path / f"r{jobs}.npz"
        args = [*_sync_args(data, out), "--jobs", jobs, "--cache", str(tmp_path / f"c{jobs}")]
        assert main(args) == 0
        outs.append(read_result(out)[0])
    ref = read_result(data / "result.npz")[0]
    for res in outs:
        for a, b, c in zip(res.embeddings, ref.embeddings, res.cclb, strict=True):
            np.testing.assert_array_equal(a, b)
            assert np.isfinite(c).all()
        assert all(np.array_equal(res.p2p(i, j), ref.p2p(i, j)) for i in range(4) for j in range(4))


# --------------------------------------------------------------------------- API


@pytest.fixture(scope="module")
def shapes(coll, tmp_path_factory):
    return czo.prepare_shapes(coll.meshes, K_FINAL, n_samples=100, cache=False)


@pytest.fixture(scope="module")
def network(shapes, coll):
    return czo.MapNetwork.from_shapes(shapes, _base_maps(coll))


def _czo() -> czo.ConsistentZoomOut:
    return czo.ConsistentZoomOut(k_init=6, k_final=K_FINAL, step=3)


def network_error(coll, res, pairs, meshes=None) -> float:
    """Mean error of ``res`` on ``pairs`` on the collection's own vertices (loose pieces,
    appended last, left out).  An image on a loose piece of ``meshes[j]`` (whose basis rows
    copy its nearest vertex of the main surface, an exact tie in Eq. 5) counts as that
    vertex."""
    from scipy.spatial import cKDTree

    n = [m.n_vertices for m in coll.meshes]
    errs = []
    for i, j in pairs:
        img = res.p2p(i, j)[: n[i]]
        loose = img >= n[j]
        if loose.any():
            tree = cKDTree(meshes[j].vertices[: n[j]])
            img = img.copy()
            img[loose] = tree.query(meshes[j].vertices[img[loose]])[1]
        errs.append(mean_error(coll, i, j, img))
    return float(np.mean(errs))


METHODS = ["czo-iso", "czo", "zoomout", "fn", "icsm", "icp", "fn+zoomout"]


def _method(name: str):
    if name.startswith("czo"):
        return make_method(name, k_init=6, k_final=K_FINAL, step=3)
    return make_method(
        name,
        k_init=6,
        k_final=K_FINAL,
        step=3,
        **({"k": K_FINAL} if name in ("fn", "icsm", "fn+zoomout") else {}),
    )


@pytest.mark.parametrize("method", METHODS)
def test_shapes_in_another_order_are_refused(method, shapes, network):
    swapped = [shapes[1], shapes[0], *shapes[2:]]
    with pytest.raises(NetworkError, match=r"shapes\[0\] is 'shape_01'.*network's shape 0 is"):
        _method(method).fit(swapped, network)


def test_same_names_other_meshes_are_refused(shapes, network, coll):
    m = coll.meshes[1]
    moved = czo.normalize_area(replace(m, vertices=m.vertices + 1e-3 * np.sin(m.vertices)))
    meshes = [coll.meshes[0], moved, *coll.meshes[2:]]
    net = czo.MapNetwork.from_shapes(meshes, network.maps)
    with pytest.raises(NetworkError, match="shape 'shape_01' is not the mesh the network"):
        _czo().fit(shapes, net)
    _czo().fit(shapes, czo.MapNetwork.from_shapes(coll.meshes, network.maps))


@pytest.mark.parametrize("method", ["czo-iso", "zoomout", "fn"])
def test_meshes_instead_of_shapes_say_what_to_pass(method, coll, network):
    with pytest.raises(TypeError, match=r"shapes\[0\] is a Mesh.*czo.prepare_shapes"):
        _method(method).fit(coll.meshes, network)


@pytest.mark.parametrize("method", ["czo-iso", "czo", "fn"])
def test_synchronising_a_disconnected_network_is_refused(method, shapes, network):
    halves = {(i, j): p for (i, j), p in network.maps.items() if (i < 2) == (j < 2)}
    net = czo.MapNetwork.from_shapes(shapes, halves, require_connected=False)
    with pytest.raises(NetworkError, match="not connected.*not reachable from shape_00: shape_02"):
        _method(method).fit(shapes, net)
    # Per-edge refinement has no such need: ZoomOut refines each edge of each half.
    assert sorted(_method("zoomout").fit(shapes, net).maps) == sorted(halves)


def test_off_variants_read_the_same_mesh(data, tmp_path):
    ref = load_mesh(data / "meshes" / "shape_00.off")
    lines = _off_lines(data / "meshes" / "shape_00.off")
    variants = {
        "bom_crlf": "\ufeff" + "\r\n".join(lines) + "\r\n",
        "counts_on_header": "\n".join([f"OFF {lines[1]}", *lines[2:]]) + "\n",
        "comments_tabs": "\n".join(
            [
                "# made by hand",
                "OFF",
                lines[1] + "  # counts",
                *(ln.replace(" ", "\t") for ln in lines[2:]),
            ]
        ),
        "coff_colours": "\n".join(
            [
                "COFF",
                lines[1],
                *(ln + " 255 0 0 255" for ln in lines[2 : 2 + ref.n_vertices]),
                *lines[2 + ref.n_vertices :],
            ]
        ),  # fmt: skip
    }
    for name, text in variants.items():
        path = tmp_path / f"{name}.off"
        path.write_bytes(text.encode("utf-8"))
        mesh = load_mesh(path)
        np.testing.assert_array_equal(mesh.vertices, ref.vertices)
        np.testing.assert_array_equal(mesh.faces, ref.faces)


def test_faces_wound_against_their_neighbours_are_reoriented(coll, tmp_path):
    """A mesh with some faces wound the other way (a broken export) reads as the original,
    with a warning: the orientation-aware steps (descriptor maps, the quality estimate,
    which flagged right maps onto such a mesh as likely wrong) need consistent normals."""
    from czo.geometry.mesh import orient_faces

    ref = coll.meshes[0]
    flip = np.random.default_rng(0).random(ref.n_faces) < 0.3
    faces = ref.faces.copy()
    faces[flip] = faces[flip][:, ::-1]
    save_off(tmp_path / "mixed.off", ref.vertices, faces)
    with pytest.warns(UserWarning, match=rf"mixed\.off: re-oriented {flip.sum()} faces"):
        mesh = load_mesh(tmp_path / "mixed.off")
    np.testing.assert_array_equal(mesh.faces, ref.faces)
    # Each connected piece keeps the winding of most of its faces; wound the other way
    # throughout, a mesh is consistent and left as it is.
    n = ref.n_vertices
    both, n_flipped = orient_faces(np.vstack([faces, faces[:, ::-1] + n]), 2 * n)
    assert n_flipped == 2 * flip.sum()
    np.testing.assert_array_equal(both, np.vstack([ref.faces, ref.faces[:, ::-1] + n]))
    inward = ref.faces[:, ::-1]
    assert orient_faces(inward, n)[1] == 0


def test_sample_count_must_be_an_integer(coll):
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="n_samples must be an integer >= 1"):
            czo.prepare_shapes(coll.meshes[:1], K_FINAL, n_samples=bad, cache=False)


def test_a_dict_instead_of_a_network_says_what_to_pass(shapes, coll):
    with pytest.raises(TypeError, match="MapNetwork.from_shapes"):
        _czo().fit(shapes, _base_maps(coll))


def _bad_arrays(v: np.ndarray, f: np.ndarray) -> dict[str, tuple[object, str]]:
    """``{case: (item for prepare_shapes, needle)}``: arrays no mesh is made of."""
    nan = v.copy()
    nan[5, 1] = np.nan
    return {
        "complex vertices": ((v.astype(complex), f), "must be real numbers"),
        "text faces": ((v, f.astype(str)), "face indices must be integers"),
        "bool faces": ((v, f > 0), "face indices must be integers"),
        "ragged faces": ((v, [*f.tolist()[:-1], [0, 1]]), "rectangular arrays"),
        # A czo.Mesh built from raw arrays was used unchecked: IndexError, a misleading
        # "total area overflows", or (a face repeating a vertex) a wrong eigenbasis.
        "Mesh with non-finite vertices": (Mesh(nan, f), "vertex 5"),
        "Mesh with faces out of range": (Mesh(v, f + 1), "out of range"),
        "Mesh of a flat vertex array": (Mesh(v.ravel(), f), "shape (n, 3)"),
        "Mesh with a repeated vertex": (Mesh(v, np.vstack([f, [[0, 0, 1]]])), "repeat a vertex"),
    }


@pytest.mark.parametrize("case", list(_bad_arrays(np.zeros((9, 3)), np.zeros((1, 3), int))))
def test_prepare_shapes_refuses_arrays_that_are_no_mesh(case, coll):
    m = coll.meshes[0]
    item, needle = _bad_arrays(m.vertices, m.faces)[case]
    with pytest.raises(MeshError, match=r"meshes\[0\]") as exc:
        czo.prepare_shapes([item], K_FINAL, n_samples=int(SAMPLES), cache=False)
    assert needle in str(exc.value)


def test_compute_basis_refuses_a_mesh_with_a_repeated_vertex(coll):
    """Its cotangent Laplacian is wrong: the first eigenvalue was 2.2, not 0, silently."""
    m = coll.meshes[0]
    bad = Mesh(m.vertices, np.vstack([m.faces, [[0, 0, 1]]]), name="bad")
    with pytest.raises(MeshError, match=r"^bad: 1 faces repeat a vertex \(first: face"):
        compute_basis(bad, K_FINAL, cache=False)


def test_prepare_shapes_takes_trimesh_pairs_and_paths(coll, shapes, data):
    import trimesh

    m = coll.meshes[0]
    tm = trimesh.Trimesh(m.vertices, m.faces, process=False)
    tm.metadata["file_name"] = "shape_00.off"
    path = data / "meshes" / "shape_00.off"
    for item in (tm, (m.vertices, m.faces)):
        (s,) = czo.prepare_shapes([item], K_FINAL, n_samples=100, cache=False)
        np.testing.assert_array_equal(s.basis.evecs, shapes[0].basis.evecs)
        np.testing.assert_array_equal(s.samples, shapes[0].samples)
    for item in (path, str(path)):  # written with 10 significant digits
        (s,) = czo.prepare_shapes([item], K_FINAL, n_samples=100, cache=False)
        assert s.name == "shape_00" and s.n_vertices == m.n_vertices
        np.testing.assert_allclose(s.basis.evals[1:], shapes[0].basis.evals[1:], rtol=1e-6)
    assert czo.prepare_shapes([tm], K_FINAL, cache=False)[0].name == "shape_00"
    assert czo.prepare_shapes([(m.vertices, m.faces)], K_FINAL, cache=False)[0].name == "shape_0"
    for bad, needle in (("a.off", "list of meshes"), ([42], r"meshes\[0\] is a int")):
        with pytest.raises(TypeError, match=needle):
            czo.prepare_shapes(bad, K_FINAL, cache=False)


def test_meshes_at_other_scales_are_normalised_and_keep_it(coll, shapes, network):
    # Shape t scaled by 1 + t: used as given, the maps were 1.55 times worse.
    big = [replace(m, vertices=(1.0 + t) * m.vertices) for t, m in enumerate(coll.meshes)]
    scaled = czo.prepare_shapes(big, K_FINAL, n_samples=100, cache=False)
    for t, (s, ref) in enumerate(zip(scaled, shapes, strict=True)):
        assert s.mesh.area == pytest.approx(1.0, rel=1e-12)
        assert s.mesh.scale == pytest.approx(ref.mesh.scale / (1.0 + t), rel=1e-12)
        np.testing.assert_allclose(s.basis.evals[1:], ref.basis.evals[1:], rtol=1e-8)
    pairs = network.edges
    big_net = czo.MapNetwork.from_shapes(big, network.maps)  # hashes of the normalised meshes
    assert network_error(coll, _czo().fit(scaled, big_net), pairs) == pytest.approx(
        network_error(coll, _czo().fit(shapes, network), pairs), rel=0.02
    )


def test_a_shape_built_on_an_unnormalised_mesh_is_refused(coll, shapes, network):
    big = replace(coll.meshes[0], vertices=2.0 * coll.meshes[0].vertices)
    basis = compute_basis(big, K_FINAL, cache=False)
    bad = Shape(big, basis, shapes[0].samples)
    net = czo.MapNetwork(network.names, network.n_vertices, network.maps)
    with pytest.raises(MeshError, match="shape 'shape_00' has area 4, not 1"):
        _czo().fit([bad, *shapes[1:]], net)


def test_fewer_samples_than_k_final_is_refused(coll, network):
    few = czo.prepare_shapes(coll.meshes, K_FINAL, n_samples=K_FINAL - 2, cache=False)
    with pytest.raises(MeshError, match=f"10 samples, fewer than the k_final = {K_FINAL}"):
        _czo().fit(few, network)


def test_shape_checks_its_own_parts(shapes):
    s = shapes[0]
    with pytest.raises(ValueError, match="samples must be distinct"):
        Shape(s.mesh, s.basis, np.array([0, 0, 1]))
    with pytest.raises(MapError, match=rf"samples: values out of range \[0, {s.n_vertices - 1}\]"):
        Shape(s.mesh, s.basis, np.array([0, s.n_vertices]))
    with pytest.raises(ValueError, match="basis has"):
        Shape(s.mesh, shapes[1].basis, s.samples)
    with pytest.raises(TypeError, match="czo.Mesh and a czo.Basis"):
        Shape(s.mesh, s.basis.evecs, s.samples)


def test_rank_deficient_samples_name_the_shape(shapes):
    s = shapes[0]
    evecs = s.basis.evecs.copy()
    evecs[s.samples, 5] = 0.0  # an eigenfunction that no sample sees
    blind = Shape(s.mesh, Basis(s.basis.evals, evecs, s.basis.mass), s.samples)
    from czo.sync.encode import sample_pinv

    # The column is exactly 0, so the Gram matrix's smallest eigenvalue is 0 or a rounding
    # error of either sign, depending on the LAPACK build: "inf" or a huge number.
    cond = r"(?:[\d.e+]+|inf)"
    with pytest.raises(MeshError, match=rf"shape 'shape_00'.*\(condition number {cond} > 100\)"):
        sample_pinv(blind, K_FINAL)
    np.testing.assert_allclose(
        sample_pinv(s, K_FINAL), np.linalg.pinv(s.basis.evecs[s.samples, :K_FINAL]), atol=1e-10
    )


def test_zoomout_refuses_fewer_samples_than_k(shapes, network):
    from czo.sync.zoomout import zoomout

    a, b = shapes[0], shapes[1]
    with pytest.raises(MeshError, match="5 samples cannot determine 6 basis functions"):
        zoomout(network.maps[(0, 1)], a.basis, b.basis, k_init=6, k_final=12, step=3,
                samples_i=a.samples[:5], samples_j=b.samples)  # fmt: skip


def _with_pieces(mesh: Mesh, seed: int) -> Mesh:
    """``mesh`` with three 12-vertex loose pieces just off its surface, appended last."""
    from scipy.spatial import ConvexHull

    rng = np.random.default_rng(seed)
    v, f = mesh.vertices, mesh.faces
    for _ in range(3):
        p = rng.standard_normal((12, 3))
        p /= np.linalg.norm(p, axis=1, keepdims=True)
        centre = v[rng.integers(len(v))] * 1.02
        f = np.vstack([f, ConvexHull(p).simplices + len(v)])
        v = np.vstack([v, centre + 0.003 * p])
    return czo.normalize_area(Mesh(v, f, name=mesh.name))


def test_loose_pieces_follow_the_main_surface(coll, shapes, network):
    meshes = [_with_pieces(m, t) if t in (1, 3) else m for t, m in enumerate(coll.meshes)]
    with pytest.warns(UserWarning) as caught:
        pieces = czo.prepare_shapes(meshes, K_FINAL, n_samples=100, cache=False)
    found = sorted(str(w.message).split(":")[0] for w in caught)
    assert found == ["shape_01", "shape_03"]
    assert all("4 connected components" in str(w.message) for w in caught)
    assert "the other 36 vertices" in str(caught[0].message)
    from scipy.spatial import cKDTree

    maps = {}
    for (i, j), p2p in network.maps.items():
        extra = meshes[i].n_vertices - len(p2p)
        maps[(i, j)] = np.concatenate([p2p, np.zeros(extra, dtype=np.int64)])
    net = czo.MapNetwork.from_shapes(pieces, maps)
    res = _czo().fit(pieces, net)
    clean = _czo().fit(shapes, network)
    err = network_error(coll, res, network.edges, meshes)
    ref = network_error(coll, clean, network.edges)
    assert err < 1.1 * ref, (err, ref)
    # A vertex of a loose piece goes where its nearest vertex of the main surface goes.
    n1 = coll.meshes[1].n_vertices
    tree = cKDTree(meshes[1].vertices[:n1])
    nearest = tree.query(meshes[1].vertices[n1:])[1]
    p2p = res.p2p(1, 0)
    np.testing.assert_array_equal(p2p[n1:], p2p[nearest])
    assert max(np.abs(y).max() for y in res.cclb) < 10


def test_voting_stays_in_range_and_names_a_non_finite_cycle():
    from czo.sync.voting import voting_weights

    rng = np.random.default_rng(0)
    q = [np.linalg.qr(rng.standard_normal((5, 5)))[0] for _ in range(4)]
    fmaps = {(a, b): q[b] @ q[a].T for a in range(4) for b in range(4) if a != b}
    bad = [(0, 1), (1, 2)]
    for e in bad:  # what a rank-deficient sampled basis used to give: cycle costs of 1e28
        fmaps[e] = fmaps[e] * 1e14
    w = voting_weights(fmaps, max_cycles_per_edge=None)
    assert all(0.0 < v <= 1.0 for v in w.values())
    # The LP puts the cycle 0 -> 1 -> 2 (cost 1e28) on one edge of it: the worse of the two.
    assert w[(0, 1)] == min(w.values()) < 1e-3
    fmaps[(2, 3)] = np.full((5, 5), np.nan)
    with pytest.raises(NetworkError, match="cycle of shapes .*non-finite"):
        voting_weights(fmaps, max_cycles_per_edge=None)


def test_api_fit_twice_is_bit_identical(shapes, network):
    a, b = _czo().fit(shapes, network), _czo().fit(shapes, network)
    for x, y in zip(a.embeddings, b.embeddings, strict=True):
        np.testing.assert_array_equal(x, y)


def test_signals_are_restored_after_main(data, tmp_path):
    before = signal.getsignal(signal.SIGTERM)
    assert main(["export", str(data / "result.npz"), "shape_00", "shape_01", "-o",
                 str(tmp_path / "a.map")]) == 0  # fmt: skip
    assert signal.getsignal(signal.SIGTERM) is before
    lines = (tmp_path / "a.map").read_text().split()
    assert len(lines) == czo.load(data / "result.npz").embeddings[0].shape[0]


def test_map_reader_catches_a_wrong_base_from_the_maps_themselves(coll, data):
    from czo.io.mapfiles import read_p2p

    src, tgt = coll.meshes[0], coll.meshes[1]
    path = data / "maps1_fit" / "shape_00_shape_01.map"
    right = read_p2p(path, base=1, source=src, target=tgt)
    np.testing.assert_array_equal(right + 1, np.loadtxt(path, dtype=np.int64))
    with pytest.raises(MapError, match="shape_00_shape_01.map: read as 0-based.*--map-base 1"):
        read_p2p(path, base=0, source=src, target=tgt)
    # A map that is not smooth either way (random) is never refused for its base.
    rand = np.random.default_rng(0).integers(1, tgt.n_vertices - 1, src.n_vertices)
    write_p2p(data / "rand.map", rand, base=0)
    for base in (0, 1):
        read_p2p(data / "rand.map", base=base, source=src, target=tgt)


def test_zoomout_checks_its_bases_samples_and_vertices(shapes, network):
    """Shapes for bases, out-of-range or float samples and vertices of another mesh gave an
    AttributeError, an IndexError or a misleading 'samples cannot determine' error."""
    from czo.sync.zoomout import zoomout

    a, b = shapes[0], shapes[1]
    p2p, sched = network.maps[(0, 1)], {"k_init": 6, "k_final": 12, "step": 3}
    with pytest.raises(TypeError, match="basis_i is a Shape: pass a czo.Basis"):
        zoomout(p2p, a, b, **sched)
    with pytest.raises(MapError, match="zoomout samples_i: values out of range"):
        zoomout(p2p, a.basis, b.basis, **sched, samples_i=a.samples + a.mesh.n_vertices,
                samples_j=b.samples)  # fmt: skip
    with pytest.raises(MapError, match="zoomout samples_j: expected integer indices"):
        zoomout(p2p, a.basis, b.basis, **sched, samples_i=a.samples,
                samples_j=b.samples.astype(float))  # fmt: skip
    with pytest.raises(ValueError, match=r"vertices_j must have shape \(\d+, 3\)"):
        zoomout(p2p, a.basis, b.basis, **sched, vertices_j=a.mesh.vertices)


@pytest.mark.parametrize("bad", [{"k_init": 6.5}, {"k_final": "12"}, {"step": True}])
def test_a_schedule_of_non_integers_is_refused(bad):
    """``k_init=6.5`` was a TypeError from ``range``, ``k_final="12"`` one from ``<=``."""
    name, value = next(iter(bad.items()))
    with pytest.raises(ValueError, match=f"{name} must be an integer, got {value!r}"):
        czo.ConsistentZoomOut(**{"k_init": 6, "k_final": 12, "step": 3, **bad})


def test_a_cotan_laplacian_without_precision_is_refused():
    """A strip 1e9 times longer than wide: its cotangent weights lose every digit of the low
    spectrum, which came out negative (lambda_1 = -1.4e-5), a basis of noise used silently."""
    x, y = np.meshgrid(np.linspace(0, 1, 40), np.linspace(0, 1e-9, 10))
    v = np.c_[x.ravel(), y.ravel(), np.zeros(x.size)]
    a = (np.arange(9)[:, None] * 40 + np.arange(39)).ravel()
    f = np.vstack([np.c_[a, a + 1, a + 41], np.c_[a, a + 41, a + 40]])
    strip = czo.normalize_area(Mesh(v, f, name="strip"))
    with pytest.raises(MeshError, match=r"strip: the second eigenvalue of its cotan Laplacian "
                       r"is -[\d.e-]+, not positive.*try the robust Laplacian"):  # fmt: skip
        compute_basis(strip, 8, cache=False)
    assert compute_basis(strip, 8, laplacian="robust", cache=False).evals[1] > 0


def test_an_executor_that_is_not_one_says_what_to_pass(coll, shapes, network):
    """A string or a core count for ``executor`` was an AttributeError deep in a stage."""
    what = "executor must be a concurrent.futures.Executor, a dask.distributed.Client or None"
    with pytest.raises(TypeError, match=f"{what}, got a int"):
        czo.prepare_shapes(coll.meshes, K_FINAL, n_samples=int(SAMPLES), cache=False, executor=2)
    method = czo.ConsistentZoomOut(k_init=6, k_final=K_FINAL, step=3, executor="threads")
    with pytest.raises(TypeError, match=f"{what}, got a str"):
        method.fit(shapes, network)


@pytest.mark.parametrize("command", ["sync", "export", "show"])
def test_an_output_that_is_a_pipe_is_refused(command, data, tmp_path):
    """Checking whether an existing --out / --png is a result or a picture opened it for
    reading: on a named pipe that waited for a writer forever."""
    import os

    pipe = tmp_path / {"sync": "r.npz", "export": "a.map", "show": "a.png"}[command]
    os.mkfifo(pipe)
    argv = {
        "sync": [*_sync_args(data, pipe), "--cache", str(tmp_path / "cache")],
        "export": ["export", data / "result.npz", "shape_00", "shape_01", "-o", pipe],
        "show": ["show", data / "result.npz", "shape_00", "shape_01", "--png", pipe],
    }[command]
    option = "--png" if command == "show" else "--out"
    assert_clean_error(run_czo(*argv, timeout=60), f"{option} {pipe} is not a regular file")
    assert not (tmp_path / "cache").exists()
