"""End-to-end tests of the ``czo`` command, run as subprocesses on a generated collection.

Five shapes are synchronised from noisy map files (two edges badly wrong); a sixth is held
out for ``czo add`` and compared with a full re-run on all six.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import matplotlib.image as mpimg
import numpy as np
import pytest

import czo
from czo.cli import main
from czo.datasets.synthetic import make_collection, write_collection
from czo.io.folders import write_map_folder
from czo.io.mapfiles import read_p2p
from czo.io.results import read_result
from tests.conftest import assert_clean_error, mean_error, run_czo

pytestmark = pytest.mark.slow  # end to end: the czo command in subprocesses


N_OLD = 5  # shapes synchronised first; shape N_OLD is added later
SCHEDULE = "10:40:5"
SAMPLES = "500"
NEW_LINKS = (0, 2, 3)


@pytest.fixture(scope="module")
def coll():
    return make_collection(N_OLD + 1, 1500, seed=4)


@pytest.fixture(scope="module")
def data(coll, tmp_path_factory):
    """Dataset folder of all six shapes, a mesh folder of the first five and map folders."""
    root = write_collection(coll, tmp_path_factory.mktemp("data"), n_template_points=300)
    names = coll.names
    old = root / "meshes_old"
    old.mkdir()
    for name in names[:N_OLD]:
        shutil.copy(root / "meshes" / f"{name}.off", old)
    rng = np.random.default_rng(0)
    # Every edge lies on a 3-cycle: with consistency voting, edges on no cycle can get a
    # weight of almost 0 and cut their shape off (seen with (2, 4) missing).
    pairs = [(i, (i + 1) % N_OLD) for i in range(N_OLD)] + [(0, 2), (1, 3), (2, 4)]
    edges = [e for a, b in pairs for e in ((a, b), (b, a))]
    bad = {(0, 1), (3, 4)}
    maps = {
        e: coll.rotated_map(*e, 1.2) if e in bad else coll.noisy_map(*e, 0.05, rng) for e in edges
    }
    new = N_OLD
    new_maps = {}
    for j in NEW_LINKS:
        new_maps[(new, j)] = coll.noisy_map(new, j, 0.05, rng)
        new_maps[(j, new)] = coll.noisy_map(j, new, 0.05, rng)
    for folder, table in (
        ("maps_old", maps),
        ("maps_new", new_maps),
        ("maps_all", {**maps, **new_maps}),
    ):
        write_map_folder(root / folder, table.items(), names, base=1)
    return root, maps, new_maps


@pytest.fixture(scope="module")
def synced(data, tmp_path_factory):
    root = data[0]
    out = tmp_path_factory.mktemp("out") / "result.npz"
    proc = run_czo(
        "sync", root / "meshes_old", "--maps", root / "maps_old", "--map-base", 1,
        "--k", SCHEDULE, "--samples", SAMPLES, "--out", out,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    return proc, out


def test_sync_improves_the_maps(coll, data, synced):
    proc, out = synced
    assert "mean bijectivity error" in proc.stdout and "3-cycle" in proc.stdout
    assert f"wrote {out}" in proc.stdout
    assert sorted(p.name for p in out.parent.iterdir()) == ["result.npz"]  # no temp file
    result, meta = read_result(out)
    assert result.names == coll.names[:N_OLD]
    assert meta.info["map_base"] == 1 and meta.method == "czo-iso"
    # The default method is "auto": poses of one surface are near-isometric.
    assert "method: auto -> czo-iso" in proc.stdout
    assert "chosen by spectral dispersion" in proc.stdout and "near-isometric" in proc.stdout
    assert meta.info["method"] == "auto" and meta.info["method_choice"]["method"] == "czo-iso"
    chosen = result.params["selected_truncation"]
    assert f"latent truncation: {chosen}, the more bijective" in proc.stdout
    maps = data[1]
    before = np.mean([mean_error(coll, i, j, p) for (i, j), p in maps.items()])
    after = np.mean([mean_error(coll, i, j, result.p2p(i, j)) for i, j in maps])
    assert after < 0.7 * before, (before, after)


def test_export(coll, synced, tmp_path):
    _, out = synced
    result, _ = read_result(out)
    a, b = coll.names[0], coll.names[3]
    n_a, n_b = coll.meshes[0].n_vertices, coll.meshes[3].n_vertices
    target = tmp_path / "ab.map"
    proc = run_czo("export", out, a, b, "--base", 1, "--out", target)
    assert proc.returncode == 0, proc.stderr
    lines = target.read_text().splitlines()
    assert len(lines) == n_a
    values = np.array(lines, dtype=np.int64)
    assert values.min() >= 1 and values.max() <= n_b
    np.testing.assert_array_equal(values - 1, result.p2p(0, 3))  # the file round trip
    stdout = run_czo("export", out, a, b)
    assert stdout.returncode == 0
    np.testing.assert_array_equal(np.array(stdout.stdout.split(), dtype=np.int64), values - 1)
    proc = run_czo("export", out, "--all", "--format", "npy", "--out", tmp_path / "all")
    assert proc.returncode == 0, proc.stderr
    files = sorted((tmp_path / "all").iterdir())
    assert len(files) == N_OLD * (N_OLD - 1)
    np.testing.assert_array_equal(read_p2p(tmp_path / "all" / f"{a}_{b}.npy", base=0), values - 1)
    assert_clean_error(run_czo("export", out, a, "nobody"), "unknown shape 'nobody'")


def assert_picture(path: Path, min_ink: float) -> None:
    """A real PNG with at least ``min_ink`` of its pixels not white."""
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and path.stat().st_size > 10_000
    rgb = mpimg.imread(path)[..., :3]
    assert (rgb < 0.9).any(axis=2).mean() > min_ink and rgb.std() > 0.05


def test_show(coll, data, synced, tmp_path):
    _, out = synced
    root = data[0]
    png = tmp_path / "pair.png"
    proc = run_czo("show", out, coll.names[1], coll.names[2], "--png", png, "--texture", "checker")
    assert proc.returncode == 0, proc.stderr
    assert_picture(png, 0.3)  # two meshes fill most of the picture
    curves = tmp_path / "curves.png"
    proc = run_czo("show", out, "--curves", "--gt", root, "--png", curves)
    assert proc.returncode == 0, proc.stderr
    assert "mean geodesic error" in proc.stdout
    assert_picture(curves, 0.02)  # axes, grid and the curves
    # The initial maps (read back from the --maps folder the result names) beside it.
    result_err, init_err = (float(x) for x in re.findall(r"(?:error|maps) (\d\.\d+)", proc.stdout))
    assert "initial maps" in proc.stdout and init_err > 1.3 * result_err


def test_show_gt_draws_the_true_map_beside_the_result(coll, data, synced, tmp_path, monkeypatch):
    from czo.datasets.described import load_dataset
    from czo.viz import plot

    _, out = synced
    root = data[0]
    a, b = coll.names[0], coll.names[2]
    seen = {}

    def spy(meshes, colors, path, titles=None, **kwargs):
        seen.update(meshes=meshes, colors=colors, titles=titles)
        return Path(path)

    monkeypatch.setattr(plot, "render_meshes", spy)
    assert main(["show", str(out), a, b, "--gt", str(root), "--png", str(tmp_path / "g.png")]) == 0
    assert [m.name for m in seen["meshes"]] == [a, a, b]
    assert seen["titles"][1] == f"{a} -> {b} (ground truth)"
    ids_a, ids_b = load_dataset(root).gt_correspondence(a, b)
    # Each ground-truth point of A takes the colour of its partner on B.
    np.testing.assert_array_equal(seen["colors"][1][ids_a], seen["colors"][2][ids_b])


def test_show_draws_the_map_a_to_b_that_export_writes(coll, synced, tmp_path, monkeypatch):
    """``czo show A B`` pictures T_AB, the map ``czo export A B`` writes: B (codomain) carries
    the colours, each vertex of A (domain) takes the colour of its image under T_AB."""
    from czo.viz import plot
    from czo.viz.colors import vertex_colors

    _, out = synced
    a, b = coll.names[1], coll.names[3]
    exported = tmp_path / "ab.npy"
    assert main(["export", str(out), a, b, "--out", str(exported)]) == 0
    p2p_ab = np.load(exported)
    seen = {}

    def spy(meshes, colors, path, titles=None, **kwargs):
        seen.update(meshes=meshes, colors=colors, titles=titles)
        return Path(path)

    monkeypatch.setattr(plot, "render_meshes", spy)
    assert main(["show", str(out), a, b, "--png", str(tmp_path / "ab.png")]) == 0
    domain, codomain = seen["meshes"]
    assert (domain.name, codomain.name) == (a, b)
    np.testing.assert_array_equal(seen["colors"][1], vertex_colors(codomain))
    np.testing.assert_array_equal(seen["colors"][0], seen["colors"][1][p2p_ab])
    assert f"{a} -> {b}" in seen["titles"][0]


def test_show_refuses_a_changed_mesh(coll, data, synced, tmp_path):
    _, out = synced
    root = data[0]
    moved = tmp_path / "moved"
    moved.mkdir()
    for name in coll.names[:2]:
        shutil.copy(root / "meshes" / f"{name}.off", moved)
    png = tmp_path / "x.png"
    a, b = coll.names[0], coll.names[1]
    assert run_czo("show", out, a, b, "--png", png, "--mesh-dir", moved).returncode == 0
    path = moved / f"{b}.off"
    text = path.read_text().splitlines()
    text[2] = "0.5 0.5 0.5"  # move the first vertex
    path.write_text("\n".join(text) + "\n")
    assert_clean_error(run_czo("show", out, a, b, "--png", png, "--mesh-dir", moved), "changed", b)
    path.unlink()
    assert_clean_error(run_czo("show", out, a, b, "--png", png, "--mesh-dir", moved), b)


def _copy(src: Path, dst: Path) -> Path:
    shutil.copytree(src, dst)
    return dst


@pytest.mark.parametrize(
    "case",
    ["corrupt mesh", "wrong length", "out of range", "empty", "missing", "disconnected",
     "unknown method", "no base"],
)  # fmt: skip
def test_bad_input_fails_cleanly(case, coll, data, tmp_path):
    root = data[0]
    meshes = _copy(root / "meshes_old", tmp_path / "meshes")
    maps = _copy(root / "maps_old", tmp_path / "maps")
    names = coll.names
    extra: list[str] = []
    needles: tuple[str, ...] = ()
    if case == "corrupt mesh":
        (meshes / f"{names[2]}.off").write_text("OFF\n1500 2996 0\n0 0 0\n")
        needles = (f"{names[2]}.off", "cut short")
    elif case == "wrong length":
        path = maps / f"{names[1]}_{names[2]}.map"
        path.write_text("\n".join(path.read_text().splitlines()[:-1]) + "\n")
        needles = (path.name, "expected")
    elif case == "out of range":
        path = maps / f"{names[1]}_{names[2]}.map"
        lines = path.read_text().splitlines()
        lines[5] = str(coll.meshes[2].n_vertices + 1)
        path.write_text("\n".join(lines) + "\n")
        needles = (path.name, "line 6", "out of range")
    elif case == "empty":
        shutil.rmtree(meshes)
        meshes.mkdir()
        needles = ("no OFF, OBJ or PLY mesh",)
    elif case == "missing":
        shutil.rmtree(meshes)
        needles = ("mesh folder not found",)
    elif case == "disconnected":
        for i, j in data[1]:
            if (i < 2) != (j < 2):  # cut every edge between {0, 1} and {2, 3, 4}
                (maps / f"{names[i]}_{names[j]}.map").unlink()
        needles = ("not connected",)
    elif case == "unknown method":
        extra = ["--method", "magic"]
        needles = ("unknown method 'magic'",)
    args = ["sync", meshes, "--maps", maps, "--k", SCHEDULE, "--out", tmp_path / "r.npz", *extra]
    if case == "no base":
        needles = ("--map-base",)
    else:
        args += ["--map-base", "1"]
    assert_clean_error(run_czo(*args), *needles)
    assert not (tmp_path / "r.npz").exists()
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_add_is_close_to_a_full_rerun(coll, data, synced, tmp_path):
    _, out = synced
    root = data[0]
    new = N_OLD
    added = tmp_path / "added.npz"
    proc = run_czo(
        "add", out, root / "meshes" / f"{coll.names[new]}.off", "--maps", root / "maps_new",
        "--map-base", 1, "--out", added,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    full = tmp_path / "full.npz"
    proc = run_czo(
        "sync", root / "meshes", "--maps", root / "maps_all", "--map-base", 1,
        "--k", SCHEDULE, "--samples", SAMPLES, "--out", full,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    original, _ = read_result(out)
    ext, meta = read_result(added)
    rerun, _ = read_result(full)
    assert ext.names == coll.names and meta.names == coll.names
    assert meta.source_paths[new].endswith(f"{coll.names[new]}.off")
    for a, b in zip(ext.embeddings[:N_OLD], original.embeddings, strict=True):
        np.testing.assert_array_equal(a, b)  # the collection is not re-run

    def new_shape_error(result) -> float:
        return np.mean(
            [mean_error(coll, new, j, result.p2p(new, j)) for j in range(N_OLD)]
            + [mean_error(coll, j, new, result.p2p(j, new)) for j in range(N_OLD)]
        )

    init = np.mean([mean_error(coll, i, j, p) for (i, j), p in data[2].items()])
    err_add, err_full = new_shape_error(ext), new_shape_error(rerun)
    print(
        f"\nnew shape mean error: initial maps {init:.4f}, add {err_add:.4f}, rerun {err_full:.4f}"
    )
    assert err_add < init
    assert err_add <= 1.25 * err_full + 0.005
    proc = run_czo(
        "add", added, root / "meshes" / f"{coll.names[new]}.off", "--maps", root / "maps_new",
        "--map-base", 1,
    )  # fmt: skip
    assert_clean_error(proc, "already")


def test_version_and_help(capsys):
    proc = run_czo("--version")  # through the installed module, as a user would
    assert proc.returncode == 0 and proc.stdout.strip() == f"czo {czo.__version__}"
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert "examples:" in text and "czo sync" in text and "czo add" in text
    for command in ("sync", "export", "show", "add", "bench"):
        assert main([command, "--help"]) == 0
    assert main(["sync"]) == 2  # usage error: MESH_DIR and --out missing
    assert "required" in capsys.readouterr().err


def test_sync_on_a_local_dask_cluster_is_bit_identical(data, synced, tmp_path):
    pytest.importorskip("distributed")
    root = data[0]
    out = tmp_path / "dask.npz"
    proc = run_czo(
        "sync", root / "meshes_old", "--maps", root / "maps_old", "--map-base", 1,
        "--k", SCHEDULE, "--samples", SAMPLES, "--out", out, "--scheduler", "local:2",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    got, ref = read_result(out)[0], read_result(synced[1])[0]
    for a, b in zip(got.embeddings, ref.embeddings, strict=True):
        np.testing.assert_array_equal(a, b)
    out_bad = tmp_path / "x.npz"
    bad = run_czo("sync", root / "meshes_old", "--out", out_bad, "--scheduler", "local:0")
    assert_clean_error(bad, "--scheduler local:0", "N >= 1")


def test_landmark_initialisation(coll, data, tmp_path):
    root = data[0]
    landmarks = tmp_path / "landmarks"
    landmarks.mkdir()
    # Ten consistent landmarks per shape: the first template points, kept 1-based.
    for name in coll.names[:N_OLD]:
        lines = (root / "corres" / f"{name}.vts").read_text().splitlines()[:10]
        (landmarks / f"{name}.vts").write_text("\n".join(lines) + "\n")
    out = tmp_path / "lm.npz"
    proc = run_czo(
        "sync", root / "meshes_old", "--landmarks", landmarks, "--landmark-base", 1,
        "--topology", "knn:2", "--k", SCHEDULE, "--samples", SAMPLES, "--out", out, "--quiet",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    assert "landmarks on knn:2" in proc.stdout
    result, meta = read_result(out)
    assert meta.info["init"] == "landmarks" and len(meta.edges) >= 2 * (N_OLD - 1)
    err = np.mean([mean_error(coll, i, j, result.p2p(i, j)) for i, j in meta.edges])
    assert err < 0.05, err


def test_landmarks_on_some_shapes_with_auto(coll, data, tmp_path):
    # Landmark files for two of the shapes: with --auto the other edges get automatic maps;
    # without it the missing file is an error that names the shape and the way out.
    root = data[0]
    landmarks = tmp_path / "some_landmarks"
    landmarks.mkdir()
    for name in coll.names[:2]:
        lines = (root / "corres" / f"{name}.vts").read_text().splitlines()[:10]
        (landmarks / f"{name}.vts").write_text("\n".join(lines) + "\n")
    out = tmp_path / "some.npz"
    common = ("--landmark-base", 1, "--k", SCHEDULE, "--samples", SAMPLES, "--quiet")
    proc = run_czo(
        "sync", root / "meshes_old", "--landmarks", landmarks, "--auto", *common, "--out", out
    )
    assert proc.returncode == 0, proc.stderr
    assert f"landmarks on 2 of {N_OLD} shapes, auto on the other edges" in proc.stdout
    assert "landmarks 2" in proc.stdout  # the two landmark edges, in the hypothesis counts
    result, meta = read_result(out)
    assert meta.info["init"] == "landmarks+auto"
    assert meta.info["auto_hypotheses"]["landmarks"] == 2 and meta.info["trusted_edges"] == 2
    err = np.mean([mean_error(coll, i, j, result.p2p(i, j)) for i, j in meta.edges])
    assert err < 0.05, err
    bad = tmp_path / "bad.npz"
    missing = run_czo("sync", root / "meshes_old", "--landmarks", landmarks, *common, "--out", bad)
    assert_clean_error(missing, coll.names[2], "--auto")
    both = run_czo(
        "sync", root / "meshes_old", "--maps", root / "maps_old", "--map-base", 1, "--auto",
        "--out", bad,
    )  # fmt: skip
    assert_clean_error(both, "--maps", "--auto")
    assert not bad.exists()
    # One landmarked shape: no landmark edge, said plainly, every map automatic.
    lone = tmp_path / "one_landmark"
    lone.mkdir()
    first = coll.names[0]
    (lone / f"{first}.vts").write_text((landmarks / f"{first}.vts").read_text())
    alone = tmp_path / "alone.npz"
    proc = run_czo(
        "sync", root / "meshes_old", "--landmarks", lone, "--auto", *common, "--out", alone
    )
    assert proc.returncode == 0, proc.stderr
    assert "czo: warning: --landmarks: no edge joins two shapes with landmark files" in proc.stderr
    assert read_result(alone)[1].info["trusted_edges"] == 0


def test_zoomout_result(coll, data, tmp_path):
    root = data[0]
    out = tmp_path / "zo.npz"
    proc = run_czo(
        "sync", root / "meshes_old", "--maps", root / "maps_old", "--map-base", 1,
        "--method", "zoomout", "--k", SCHEDULE, "--samples", SAMPLES, "--out", out,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    result, meta = read_result(out)
    assert meta.method == "zoomout" and sorted(result.maps) == sorted(data[1])
    target = tmp_path / "m.npy"
    assert run_czo("export", out, coll.names[1], coll.names[2], "--out", target).returncode == 0
    np.testing.assert_array_equal(read_p2p(target, base=0), result.maps[(1, 2)])
    new_mesh = root / "meshes" / f"{coll.names[N_OLD]}.off"
    proc = run_czo("add", out, new_mesh, "--maps", root / "maps_new", "--map-base", 1)
    assert_clean_error(proc, "zoomout")


def test_real_camel_collection(data_dir, tmp_path):
    """The camel gallop set: shape names with '-', given maps between some pairs."""
    camel = data_dir / "camel_gallop"
    if not camel.is_dir():
        pytest.skip(f"no camel_gallop in {data_dir}")
    out = tmp_path / "camel.npz"
    proc = run_czo(
        "sync", camel / "meshes", "--maps", camel / "init_maps" / "given", "--map-base", 0,
        "--k", "20:50:10", "--samples", SAMPLES, "--out", out, "--quiet",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr
    line = next(ln for ln in proc.stdout.splitlines() if ln.startswith("mean bijectivity"))
    before, after = (float(v) for v in line.split()[3:5])
    assert after < 0.5 * before, line
    _, meta = read_result(out)
    assert len(meta.names) == 10 and len(meta.edges) == 30


def test_demo_small(tmp_path, capsys):
    from czo.demo import run_demo

    stale = tmp_path / "demo" / "data" / "meshes"
    stale.mkdir(parents=True)
    (stale.parent / "dataset.toml").write_text('name = "synthetic"\n')
    (stale / "shape_09.off").write_text("OFF\n")  # left by an earlier, larger demo
    table = run_demo(tmp_path / "demo", n_shapes=4, n_vertices=700, quiet=True)
    out = capsys.readouterr().out
    assert "CZO-iso" in out and "demo.png" in out
    assert table["CZO-iso"]["bad"] < table["initial maps"]["bad"]
    assert table["CZO-iso"]["bijectivity"] < table["initial maps"]["bijectivity"]
    assert_picture(tmp_path / "demo" / "demo.png", 0.3)
    names = [f"shape_{i:02d}" for i in range(4)]
    assert read_result(tmp_path / "demo" / "result.npz")[0].names == names
    assert sorted(p.stem for p in stale.iterdir()) == names
