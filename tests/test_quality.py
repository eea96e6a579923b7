"""The quality signal end to end: ``czo sync`` names consistent but wrong shapes, the result
file keeps the report, and the validation numbers of ``czo bench`` are counted right."""

from __future__ import annotations

import numpy as np
import pytest

from czo.cli import main
from czo.datasets.symmetric import make_symmetric_collection
from czo.errors import ResultError
from czo.evaluation.quality import QualityReport, validate_quality
from czo.io.mapfiles import write_p2p
from czo.io.meshes import save_off
from czo.io.results import read_result

MIRRORED = 2  # every map from and to this shape is its mirror


@pytest.fixture(scope="module")
def folders(tmp_path_factory):
    coll = make_symmetric_collection(5, 1200, seed=1)
    root = tmp_path_factory.mktemp("sym")
    (root / "meshes").mkdir()
    (root / "maps").mkdir()
    for m in coll.meshes:
        save_off(root / "meshes" / f"{m.name}.off", m.vertices, m.faces)
    for i in range(5):
        for j in range(5):
            if i != j:
                p2p = coll.ground_truth(i, j, mirrored=MIRRORED in (i, j))
                write_p2p(root / "maps" / f"{coll.meshes[i].name}_{coll.meshes[j].name}.map", p2p)
    return coll, root


def test_sync_warns_about_consistent_but_wrong_shape(folders, capsys, tmp_path):
    coll, root = folders
    out = tmp_path / "r.npz"
    argv = ["sync", str(root / "meshes"), "--maps", str(root / "maps"), "--map-base", "0"]
    assert main([*argv, "--k", "10:30:5", "--samples", "300", "-q", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    name = coll.meshes[MIRRORED].name
    assert "warning: 8 of 20 refined maps are likely wrong" in text
    shapes_line = next(ln for ln in text.splitlines() if "shapes wrong against most" in ln)
    assert name in shapes_line and shapes_line.count("sym_") == 1
    assert "--landmarks" in text
    _, meta = read_result(out)
    report = meta.quality
    assert isinstance(report, QualityReport)
    touching = np.array([MIRRORED in e for e in report.edges.tolist()])
    np.testing.assert_array_equal(report.flagged, touching)
    np.testing.assert_array_equal(np.flatnonzero(report.shape_flagged), [MIRRORED])
    again = QualityReport.from_arrays(report.to_arrays())
    np.testing.assert_array_equal(again.score, report.score)


def test_validate_quality_counts():
    err = np.array([0.01, 0.02, 0.04, 0.07, 0.12, 0.3])
    score = np.array([0.02, 0.15, 0.01, 0.05, 0.2, 0.4])
    v = validate_quality(score, err)
    assert (v["n_wrong"], v["flagged_wrong"]) == (2, 2)
    assert (v["n_right"], v["flagged_right"]) == (3, 1)
    assert v["n_flagged"] == 3
    # ranks of the scores 2 4 1 3 5 6 against 1..6: rho = 1 - 6 * 10 / (6 * 35)
    assert v["spearman"] == pytest.approx(1 - 6 * 10 / 210)


def test_corrupt_quality_keys_are_a_clear_error(folders, tmp_path):
    _, root = folders
    out = tmp_path / "r.npz"
    argv = ["sync", str(root / "meshes"), "--maps", str(root / "maps"), "--map-base", "0"]
    assert main([*argv, "--k", "10:20:5", "--samples", "300", "-q", "--out", str(out)]) == 0
    with np.load(out) as z:
        arrays = dict(z)
    for key, bad in (
        ("quality_score", arrays["quality_score"][:-1]),
        ("quality_edges", arrays["quality_edges"] + 5),
    ):
        broken = tmp_path / f"broken_{key}.npz"
        np.savez(broken, **{**arrays, key: bad})
        with pytest.raises(ResultError, match="quality"):
            read_result(broken)


def test_hypotheses_option_is_checked_first(folders, tmp_path, capsys):
    _, root = folders
    argv = ["sync", str(root / "meshes"), "--out", str(tmp_path / "r.npz")]
    for bad in ("transpose", "fmap,mirror", "fmap,fmap"):
        assert main([*argv, "--hypotheses", bad]) == 1
        err = capsys.readouterr().err
        assert err.startswith("czo: error: --hypotheses: hypotheses must be distinct names")
    assert not (tmp_path / "r.npz").exists()


def test_report_survives_czo_add(folders, tmp_path):
    # The added shape was not measured: the report keeps its edges, NaN for the new shape.
    coll, root = folders
    (root / "old").mkdir(exist_ok=True)
    (root / "new_maps").mkdir(exist_ok=True)
    old_names = [m.name for m in coll.meshes[:4]]
    for m in coll.meshes[:4]:
        dst = root / "old" / f"{m.name}.off"
        if not dst.exists():
            save_off(dst, m.vertices, m.faces)
    maps = root / "maps"
    argv = ["sync", str(root / "old"), "--maps", str(maps), "--map-base", "0", "-q"]
    out, added = tmp_path / "r.npz", tmp_path / "added.npz"
    assert main([*argv, "--k", "10:20:5", "--samples", "300", "--out", str(out)]) == 0
    new = coll.meshes[4]
    for a in old_names:
        src = maps / f"{new.name}_{a}.map"
        (root / "new_maps" / src.name).write_bytes(src.read_bytes())
    mesh = root / "meshes" / f"{new.name}.off"
    add = ["add", str(out), str(mesh), "--maps", str(root / "new_maps"), "--map-base", "0"]
    assert main([*add, "--out", str(added)]) == 0
    _, before = read_result(out)
    _, after = read_result(added)
    assert len(after.names) == 5
    np.testing.assert_array_equal(after.quality.edges, before.quality.edges)
    np.testing.assert_array_equal(after.quality.shape_score[:4], before.quality.shape_score)
    assert np.isnan(after.quality.shape_score[4])
