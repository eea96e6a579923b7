"""The quality signal end to end: ``czo sync`` names consistent but wrong shapes, the result
file keeps the report, and the validation numbers of ``czo bench`` are counted right."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from czo.cli import main
from czo.datasets.symmetric import make_symmetric_collection
from czo.errors import ResultError
from czo.evaluation.quality import (
    FLAG_SCORE,
    QualityReport,
    input_map_quality,
    map_disagreement,
    map_quality,
    network_map_quality,
    orientation_score,
    quality_probe,
    score_from_measures,
    validate_quality,
)
from czo.geometry.mesh import Mesh, edge_graph
from czo.geometry.shape import prepare_shapes
from czo.geometry.spectral import compute_basis
from czo.io.mapfiles import write_p2p
from czo.io.meshes import save_off
from czo.io.results import read_result
from czo.maps.result import InputMaps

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
    # 8 of 20 refined maps flagged: the others are no reference for the input maps.
    assert "input maps: scored by their own measures (over 25% of the refined" in text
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


@pytest.fixture(scope="module")
def pair():
    """Two poses of the mirror-symmetric surface, their bases and quality probes."""
    coll = make_symmetric_collection(2, 1500, seed=4)
    shapes = prepare_shapes(coll.meshes, 30, n_samples=None, cache=False)
    probes = [quality_probe(s.mesh, s.basis) for s in shapes]
    return coll, shapes, probes


def _covering_radius(probe, mesh) -> float:
    """Largest distance along edges from a vertex to its nearest distortion sample."""
    apex = probe.points[probe.samples]
    return float(dijkstra(edge_graph(mesh), indices=apex, min_only=True).max())


def _dense_distortion(mesh_i, mesh_j, samples_i, p2p) -> float:
    """Mean |d_i(a, b) - d_j(T a, T b)| over distinct samples, with exact edge-graph
    distances on S_j (no snapping)."""
    d_i = dijkstra(edge_graph(mesh_i), indices=samples_i)[:, samples_i]
    img = p2p[samples_i]
    d_j = dijkstra(edge_graph(mesh_j), indices=img)[:, img]
    s = len(samples_i)
    return float(np.abs(d_i - d_j).sum() / (s * (s - 1)))


def test_distortion_of_an_exact_map_is_the_snapping_error(pair):
    _, shapes, probes = pair
    mesh = shapes[0].mesh
    # Onto the same probe every sample lands on itself: exactly zero.
    assert map_quality(probes[0], probes[0], np.arange(mesh.n_vertices))[2] == 0.0
    # A permuted copy has other samples; each image is snapped to its nearest sample of the
    # copy, at most the covering radius r away, so |d_i - d_j| <= 2 r on every pair.
    perm = np.random.default_rng(0).permutation(mesh.n_vertices)
    inv = np.argsort(perm)
    copy = Mesh(mesh.vertices[perm], inv[mesh.faces], name="copy")
    probe_c = quality_probe(copy, compute_basis(copy, 30, cache=False))
    rev, _, dist = map_quality(probes[0], probe_c, inv)
    r = _covering_radius(probe_c, copy)
    assert rev == 0.0
    assert dist <= 2 * r and dist < 0.03


def _half_swapped(coll) -> np.ndarray:
    """``T_01`` true on the half ``x > 0`` of the parameter sphere and mirrored on the other:
    one pair of limbs swapped left/right, the other not."""
    true, mirror = coll.ground_truth(0, 1), coll.ground_truth(0, 1, mirrored=True)
    return np.where(coll.params[0][:, 0] > 0, true, mirror)


def test_half_swapped_map_is_distorted_and_flagged(pair):
    coll, shapes, probes = pair
    meshes = [s.mesh for s in shapes]
    samples = probes[0].points[probes[0].samples]
    r = _covering_radius(probes[1], meshes[1])
    exact = {}
    for name, p2p in (
        ("true", coll.ground_truth(0, 1)),
        ("mirror", coll.ground_truth(0, 1, mirrored=True)),
        ("swapped", _half_swapped(coll)),
    ):
        dist = map_quality(probes[0], probes[1], p2p)[2]
        exact[name] = _dense_distortion(*meshes, samples, p2p)
        assert abs(dist - exact[name]) <= 2 * r
    # The mirror is an isometry, as little distorted as the truth (the reversal sees it);
    # swapping one pair of limbs changes the distances between the halves.
    assert abs(exact["mirror"] - exact["true"]) < 0.1 * exact["true"]
    assert exact["swapped"] > 1.8 * exact["true"]
    swapped = _half_swapped(coll)
    dist = map_quality(probes[0], probes[1], swapped)[2]
    maps = InputMaps(
        names=[m.name for m in meshes],
        maps={(0, 1): swapped, (1, 0): coll.ground_truth(1, 0)},
        n_vertices=tuple(m.n_vertices for m in meshes),
    )
    report = network_map_quality(meshes, [s.basis for s in shapes], [(0, 1), (1, 0)], maps)
    np.testing.assert_array_equal(report.flagged, [True, False])
    np.testing.assert_allclose(report.distortion[0], dist)


def test_distortion_round_trips_and_old_files_still_load(folders, tmp_path):
    coll, root = folders
    out = tmp_path / "r.npz"
    argv = ["sync", str(root / "meshes"), "--maps", str(root / "maps"), "--map-base", "0"]
    assert main([*argv, "--k", "10:20:5", "--samples", "300", "-q", "--out", str(out)]) == 0
    _, meta = read_result(out)
    report = meta.quality
    assert np.isfinite(report.distortion).all() and (report.distortion > 0).all()
    # The maps touching the mirrored shape are isometries as well: no more distorted than
    # the others (reversal flags them), and every score is the function of its measures.
    touching = np.array([MIRRORED in e for e in report.edges.tolist()])
    assert report.distortion[touching].mean() < 1.3 * report.distortion[~touching].mean()
    np.testing.assert_allclose(
        report.score,
        score_from_measures(report.reversal, report.discrepancy, report.distortion),
    )
    again = QualityReport.from_arrays(report.to_arrays())
    np.testing.assert_array_equal(again.distortion, report.distortion)
    # A file from before the distortion: no quality_distortion, the older score and threshold.
    with np.load(out) as z:
        arrays = dict(z)
    del arrays["quality_distortion"]
    old_score = orientation_score(arrays["quality_reversal"], arrays["quality_discrepancy"])
    arrays["quality_score"] = old_score
    arrays["quality_threshold"] = np.array(0.1)
    old = tmp_path / "old.npz"
    np.savez(old, **arrays)
    _, meta_old = read_result(old)
    assert np.isnan(meta_old.quality.distortion).all()
    assert meta_old.quality.distortion.shape == (len(report.edges),)
    np.testing.assert_array_equal(meta_old.quality.score, old_score)
    np.testing.assert_array_equal(meta_old.quality.flagged, old_score > 0.1)
    np.testing.assert_array_equal(
        QualityReport.from_arrays(meta_old.quality.to_arrays()).score, old_score
    )


def test_part_turned_about_its_axis_is_caught_by_the_distortion(pair):
    # Half the surface (x < 0) turned 180 degrees about the long axis: orientation is kept
    # (only the seam tears), the descriptors half match, parts land on other parts; the
    # two-measure score of earlier versions stays below its threshold 0.1.
    coll, shapes, probes = pair
    u = coll.params[0]
    turned = np.where(u[:, :1] < 0, u * np.array([1.0, -1.0, -1.0]), u)
    x = shapes[1].mesh.vertices
    p2p = cKDTree(x).query(coll.embed(1, turned))[1]
    true = coll.ground_truth(0, 1)
    assert np.linalg.norm(x[p2p] - x[true], axis=1).mean() > 0.1  # a wrong map
    rev, disc, dist = map_quality(probes[0], probes[1], p2p)
    rev_t, disc_t, dist_t = map_quality(probes[0], probes[1], true)
    assert rev < 0.15 and dist > 2 * dist_t
    assert orientation_score(rev, disc) < 0.1
    assert score_from_measures(rev, disc, dist) > FLAG_SCORE
    assert score_from_measures(rev_t, disc_t, dist_t) < FLAG_SCORE / 3


def test_probes_in_worker_processes_equal_the_threads(pair, monkeypatch):
    import dataclasses
    from concurrent.futures import ThreadPoolExecutor

    import czo.evaluation.quality as quality

    _, shapes, _ = pair
    meshes, bases = [s.mesh for s in shapes], [s.basis for s in shapes]
    monkeypatch.setattr(quality, "PROBE_PROCESS_MIN", 10**18)
    in_threads = quality.network_probes(meshes, bases, [1, 0])  # one BLAS thread, as workers
    calls = []
    in_workers = quality.iter_in_processes

    def spy(fn, args, workers):
        calls.append((fn, workers))
        return in_workers(fn, args, workers)

    monkeypatch.setattr(quality, "iter_in_processes", spy)
    monkeypatch.setattr(quality, "PROBE_PROCESS_MIN", 1)
    in_processes = quality.network_probes(meshes, bases, [1, 0])
    assert calls == [(quality_probe, 2)]
    # A thread pool's threads (czo sync --jobs N) become processes; one thread stays one.
    with ThreadPoolExecutor(2) as pool:
        quality.network_probes(meshes, bases, [1, 0], pool)
    with ThreadPoolExecutor(1) as pool:
        quality.network_probes(meshes, bases, [1, 0], pool)
    assert calls == [(quality_probe, 2)] * 2
    for a, b in zip(in_threads, in_processes, strict=True):
        for f in dataclasses.fields(a):
            np.testing.assert_array_equal(getattr(a, f.name), getattr(b, f.name))


def test_map_disagreement_is_the_distance_between_the_images(pair):
    coll, shapes, probes = pair
    mesh = shapes[1].mesh
    at = probes[0].points[probes[0].samples]
    true = coll.ground_truth(0, 1)[at]
    mirror = coll.ground_truth(0, 1, mirrored=True)[at]
    assert map_disagreement(probes[1], true, true) == 0.0
    # Against exact edge-graph distances between the true and the mirrored images: each
    # image is snapped to its nearest sample, at most the covering radius r away.
    d = dijkstra(edge_graph(mesh), indices=true)
    exact = d[np.arange(len(true)), mirror].mean()
    r = _covering_radius(probes[1], mesh)
    assert exact > 4 * r  # the mirror moves points far: the test can tell the two apart
    assert abs(map_disagreement(probes[1], true, mirror) - exact) <= 2 * r
    with pytest.raises(ValueError, match="one shape"):
        map_disagreement(probes[1], true, mirror[:-1])


def test_input_maps_are_scored_against_the_refined_maps(pair):
    coll, shapes, probes = pair
    meshes, bases = [s.mesh for s in shapes], [s.basis for s in shapes]
    names = [m.name for m in meshes]
    sizes = tuple(m.n_vertices for m in meshes)
    edges = [(0, 1), (1, 0)]
    swapped = _half_swapped(coll)
    inputs = InputMaps(names, {(0, 1): swapped, (1, 0): coll.ground_truth(1, 0)}, sizes)
    truth = InputMaps(names, {e: coll.ground_truth(*e) for e in edges}, sizes)
    right = network_map_quality(meshes, bases, edges, truth, probes=probes)
    assert not right.flagged.any()
    report = input_map_quality(meshes, bases, inputs, truth, right, probes=probes)
    # Against a right refinement the score is the distance from it: for the swapped map its
    # distance from the truth, exactly what map_disagreement measures; zero for the other.
    at = probes[0].points[probes[0].samples]
    expected = map_disagreement(probes[1], swapped[at], coll.ground_truth(0, 1)[at])
    np.testing.assert_allclose(report.score, [expected, 0.0])
    np.testing.assert_allclose(report.disagreement, report.score)
    np.testing.assert_array_equal(report.flagged, [True, False])
    np.testing.assert_array_equal(report.shape_score, [expected / 2, expected / 2])
    again = QualityReport.from_arrays(report.to_arrays())
    np.testing.assert_array_equal(again.disagreement, report.disagreement)
    # Half the refined maps flagged (one a mirror): none is a reference, every input map
    # keeps its own score.
    mirrored = InputMaps(
        names, {e: coll.ground_truth(*e, mirrored=e == (0, 1)) for e in edges}, sizes
    )
    wrong = network_map_quality(meshes, bases, edges, mirrored, probes=probes)
    np.testing.assert_array_equal(wrong.flagged, [True, False])
    own = network_map_quality(meshes, bases, edges, inputs, probes=probes)
    report = input_map_quality(meshes, bases, inputs, mirrored, wrong, probes=probes)
    assert np.isnan(report.disagreement).all()
    np.testing.assert_array_equal(report.score, own.score)


def test_a_flagged_refined_map_is_no_reference(folders):
    coll, _ = folders
    shapes = prepare_shapes(coll.meshes, 30, n_samples=None, cache=False)
    meshes, bases = [s.mesh for s in shapes], [s.basis for s in shapes]
    names = [m.name for m in meshes]
    sizes = tuple(m.n_vertices for m in meshes)
    edges = [(i, j) for i in range(5) for j in range(5) if i != j]
    inputs = InputMaps(names, {e: coll.ground_truth(*e) for e in edges}, sizes)
    # One of the 20 refined maps mirrored: flagged, so its input map keeps its own score;
    # the other 19 (and the two shapes of the mirrored one) are references.
    refined = InputMaps(
        names, {e: coll.ground_truth(*e, mirrored=e == (0, 1)) for e in edges}, sizes
    )
    report_refined = network_map_quality(meshes, bases, edges, refined)
    np.testing.assert_array_equal(np.flatnonzero(report_refined.flagged), [0])
    report = input_map_quality(meshes, bases, inputs, refined, report_refined)
    own = network_map_quality(meshes, bases, edges, inputs)
    assert np.isnan(report.disagreement[0]) and report.score[0] == own.score[0]
    np.testing.assert_array_equal(report.disagreement[1:], 0.0)  # the same maps


def test_a_shape_whose_maps_all_score_far_above_the_others_is_flagged():
    from czo.evaluation.quality import FLAG_SCORE, SHAPE_OUTLIER_RATIO, flag_shapes

    right = np.full(10, 0.02)
    # One shape below the threshold but far above the collection: flagged; a collection of
    # equally scored shapes, or an outlier of a clean collection below half the threshold: not.
    odd = np.append(right, 0.06)
    np.testing.assert_array_equal(np.flatnonzero(flag_shapes(odd)), [10])
    assert not flag_shapes(np.append(right, 0.02 * (SHAPE_OUTLIER_RATIO - 0.1))).any()
    assert not flag_shapes(np.append(np.full(10, 0.005), 0.03)).any()  # 6x, but < 0.035
    # Above the threshold is flagged whatever the others; NaN (no maps) never.
    np.testing.assert_array_equal(
        flag_shapes(np.array([0.1, 0.2, 0.15, np.nan])), [True, True, True, False]
    )
    assert not flag_shapes(np.full(3, np.nan)).any()
    assert 0.06 < FLAG_SCORE


def test_summary_names_an_outlier_shape_when_no_map_is_above_the_threshold():
    from czo.evaluation.quality import QualityReport, _shape_scores, summary_lines

    n = 6
    edges = [(i, j) for i in range(n) for j in range(n) if i != j]
    # Shape 5's maps score 0.06 (below the 0.07 threshold), every other map 0.02.
    score = np.array([0.06 if 5 in e else 0.02 for e in edges])

    def report(sc):
        z = np.zeros(len(edges))
        return QualityReport(
            np.array(edges), z, z, z, sc, _shape_scores(edges, sc, n)
        )  # fmt: skip

    names = [f"s{t}" for t in range(n)]
    lines = summary_lines(report(score), report(score), names, "r.npz")
    text = "\n".join(lines)
    assert "warning: 1 shape(s) look wrong against most others" in text
    assert "s5 (0.06)" in text and "s5" in lines[-2] and "czo show r.npz" in lines[-1]
    # The same scores on every map: nothing is named.
    flat = summary_lines(report(np.full(len(edges), 0.06)), report(np.full(len(edges), 0.06)),
                         names, "r.npz")  # fmt: skip
    assert flat[-1].startswith("quality: no refined map looks wrong")
