"""Tests for czo.io.results: the result file round trip, its metadata, errors, atomic writes."""

from __future__ import annotations

import json
import zipfile
from dataclasses import replace

import numpy as np
import pytest

import czo
from czo.baselines import ZoomOutNetwork
from czo.datasets.synthetic import make_collection
from czo.errors import ResultError
from czo.geometry.shape import prepare_shapes
from czo.io import results
from czo.io.meshes import save_off
from czo.io.results import (
    FORMAT_VERSION,
    ResultMeta,
    file_sha256,
    load_result,
    read_result,
    save_result,
)
from czo.maps.network import MapNetwork
from czo.sync.consistent import ConsistentZoomOut, CZOResult, IterationRecord

SCHEDULE = dict(k_init=10, k_final=30, step=5)


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A CZO-iso and a ZoomOut result on 4 generated shapes, with their metadata."""
    folder = tmp_path_factory.mktemp("meshes")
    coll = make_collection(4, 900, seed=2)
    paths = []
    for m in coll.meshes:
        paths.append(folder / f"{m.name}.off")
        save_off(paths[-1], m.vertices, m.faces)
    shapes = prepare_shapes(coll.meshes, 30, n_samples=300, cache=False)
    rng = np.random.default_rng(0)
    maps = {(i, j): coll.noisy_map(i, j, 0.05, rng) for i in range(4) for j in range(4) if i != j}
    del maps[(3, 1)]  # one edge in one direction only
    net = MapNetwork.from_shapes(shapes, maps)
    czo_result = ConsistentZoomOut(**SCHEDULE).fit(shapes, net)
    zo_result = ZoomOutNetwork(**SCHEDULE).fit(shapes, net)
    meta = ResultMeta.from_meshes(
        coll.meshes, paths, net.edges, method="czo-iso", info={"samples": 300, "note": "é"}
    )
    return czo_result, zo_result, meta


def test_czo_round_trip(fitted, tmp_path):
    result, _, meta = fitted
    path = save_result(result, tmp_path / "r.npz", meta)
    back, meta2 = read_result(path)
    assert isinstance(back, CZOResult)
    assert back.names == result.names
    assert back.params == json.loads(json.dumps(result.params))
    for a, b in zip(back.embeddings, result.embeddings, strict=True):
        assert a.shape == b.shape and a.dtype == np.float64
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * np.abs(b).max())
    for a, b in zip(back.cclb, result.cclb, strict=True):
        np.testing.assert_array_equal(a, b)
    assert [r.k for r in back.history] == [r.k for r in result.history]
    for r1, r2 in zip(back.history, result.history, strict=True):
        assert r1.seconds == pytest.approx(r2.seconds)
        assert r1.weights == pytest.approx(r2.weights)
    # float32 embeddings: the maps agree with the float64 ones on >= 99.9 % of vertices.
    n = len(result.names)
    agree = [
        np.mean(back.p2p(i, j) == result.p2p(i, j)) for i in range(n) for j in range(n) if i != j
    ]
    assert min(agree) >= 0.999
    assert meta2.names == meta.names
    np.testing.assert_array_equal(meta2.edges, meta.edges)
    np.testing.assert_array_equal(meta2.n_vertices, meta.n_vertices)
    assert meta2.mesh_hashes == meta.mesh_hashes
    assert meta2.file_hashes == meta.file_hashes
    assert meta2.source_paths == meta.source_paths
    assert meta2.info == meta.info and meta2.method == "czo-iso"
    assert meta2.software_version == czo.__version__
    assert meta2.format_version == FORMAT_VERSION and meta2.created
    # czo.load is the public entry point.
    assert czo.load(path).names == result.names


def test_meta_hashes_describe_the_inputs(fitted):
    _, _, meta = fitted
    for name, path, fh in zip(meta.names, meta.source_paths, meta.file_hashes, strict=True):
        assert path.endswith(f"{name}.off") and fh == file_sha256(path)
    assert all(len(h) == 64 for h in meta.mesh_hashes)


def test_edge_maps_round_trip(fitted, tmp_path):
    _, result, meta = fitted
    back, _ = read_result(save_result(result, tmp_path / "zo.npz", meta))
    assert type(back).__name__ == "EdgeMapsResult"
    assert back.edges == result.edges
    for e in result.edges:
        np.testing.assert_array_equal(back.maps[e], result.maps[e])
    assert back.seconds == pytest.approx(result.seconds)
    assert back.params == result.params
    assert tuple(back.n_vertices) == tuple(result.n_vertices)
    np.testing.assert_array_equal(back.p2p(1, 3), result.p2p(1, 3))  # a composed pair


def test_file_keys_are_documented(fitted, tmp_path):
    """Every key in a result file appears in docs/results.md."""
    from pathlib import Path

    doc = (Path(__file__).resolve().parents[1] / "docs" / "results.md").read_text()
    for result in fitted[:2]:
        path = save_result(result, tmp_path / "r.npz", fitted[2])
        with np.load(path) as z:
            for key in z.files:
                assert f"`{key}`" in doc, key


def test_missing_and_foreign_files(tmp_path):
    with pytest.raises(FileNotFoundError, match="result file not found"):
        load_result(tmp_path / "nothing.npz")
    text = tmp_path / "text.npz"
    text.write_text("hello")
    with pytest.raises(ResultError, match="not a czo result file"):
        load_result(text)
    other = tmp_path / "other.npz"
    np.savez(other, a=np.arange(3))
    with pytest.raises(ResultError, match="format marker"):
        load_result(other)
    single = tmp_path / "single.npy"
    np.save(single, np.arange(3))
    with pytest.raises(ResultError, match="not an .npz"):
        load_result(single)


def _rewrite(src, dst, **changes):
    with np.load(src) as z:
        arrays = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    np.savez(dst, **arrays)


def test_newer_version_and_corrupt_files(fitted, tmp_path):
    result, _, meta = fitted
    good = save_result(result, tmp_path / "r.npz", meta)
    newer = tmp_path / "newer.npz"
    _rewrite(good, newer, format_version=np.array(FORMAT_VERSION + 1))
    with pytest.raises(ResultError, match="newer|upgrade"):
        load_result(newer)
    missing = tmp_path / "missing.npz"
    _rewrite(good, missing, cclb=None)
    with pytest.raises(ResultError, match="'cclb' is missing"):
        load_result(missing)
    short = tmp_path / "short.npz"
    with np.load(good) as z:
        emb = z["embeddings"][:-5]
    _rewrite(good, short, embeddings=emb)
    with pytest.raises(ResultError, match="corrupt"):
        load_result(short)
    for key in ("embeddings", "cclb"):  # a NaN edited in: refused, naming the shape
        with np.load(good) as z:
            bad = z[key].copy()
            names = [str(v) for v in z["names"]]
        bad[-1, 0] = np.nan  # in the last shape
        nan = tmp_path / f"nan_{key}.npz"
        _rewrite(good, nan, **{key: bad})
        with pytest.raises(ResultError, match="non-finite") as exc:
            load_result(nan)
        assert repr(names[-1]) in str(exc.value)
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ResultError):
        load_result(truncated)


def test_weights_are_stored_by_point_wise_edge_and_version_1_files_still_read(fitted, tmp_path):
    result, _, meta = fitted
    # One-way edges with distinct weights, so that a swapped key would show.
    weights = {(0, 1): 0.5, (1, 2): 0.25, (3, 1): 1.0}
    history = [IterationRecord(30, weights, {"encode": 0.1})]
    good = save_result(replace(result, history=history), tmp_path / "r.npz", meta)
    with np.load(good) as z:
        edges = map(tuple, z["weight_edges"].tolist())
        stored = dict(zip(edges, z["history_weights"][0], strict=True))
    assert stored == weights
    assert read_result(good)[0].history[0].weights == weights
    # Version 1 wrote the functional edge (j, i) of each point-wise edge (i, j).
    old = tmp_path / "v1.npz"
    with np.load(good) as z:
        functional = z["weight_edges"][:, ::-1]
    _rewrite(good, old, format_version=np.array(1), weight_edges=functional)
    back, meta1 = read_result(old)
    assert meta1.format_version == 1
    assert back.history[0].weights == weights


def test_latent_iterations_round_trip_and_older_files_read_none(fitted, tmp_path):
    result, _, meta = fitted
    history = [
        IterationRecord(10, {}, {"cclb": 0.1}, 0),
        IterationRecord(15, {}, {"cclb": 0.2}, 17),
        IterationRecord(15, {}, {"extend": 0.3}),  # an added shape's iteration: no solve
    ]
    good = save_result(replace(result, history=history), tmp_path / "r.npz", meta)
    back = read_result(good)[0].history
    assert [h.latent_iterations for h in back] == [0, 17, None]
    # Written before the key existed: no count, the rest as stored.
    old = tmp_path / "old.npz"
    _rewrite(good, old, history_latent_iterations=None)
    back = read_result(old)[0].history
    assert [h.latent_iterations for h in back] == [None, None, None]
    assert [h.k for h in back] == [10, 15, 15]
    short = tmp_path / "short.npz"
    _rewrite(good, short, history_latent_iterations=np.array([0, 17]))
    with pytest.raises(ResultError, match="history_latent_iterations"):
        read_result(short)


def test_patches_round_trip_and_damaged_or_older_files(fitted, tmp_path):
    from czo.maps.knn import patches_from_positions

    result, _, meta = fitted
    pats = [
        None if t == 2 else patches_from_positions(e[:, :3], len(e) // 8)
        for t, e in enumerate(result.embeddings)
    ]
    good = save_result(replace(result, patches=pats), tmp_path / "r.npz", meta)
    back = read_result(good)[0]
    assert back.patches[2] is None
    for got, want in zip(back.patches, pats, strict=True):
        if want is not None:
            for key in ("order", "starts", "reps"):
                np.testing.assert_array_equal(getattr(got, key), getattr(want, key))
    # The patches read back index the stored embeddings: pruned float64 searches give the
    # full search's minimisers.
    full = replace(back, patches=None)
    for i, j in [(0, 1), (1, 0), (2, 3), (3, 2)]:
        np.testing.assert_array_equal(
            back.p2p(i, j, dtype=np.float64), full.p2p(i, j, dtype=np.float64)
        )
    # Written before the keys existed (or without patches): searched in full.
    keys = ("patch_shapes", "patch_counts", "patch_order", "patch_starts", "patch_reps")
    old = tmp_path / "old.npz"
    _rewrite(good, old, **dict.fromkeys(keys))
    assert read_result(old)[0].patches is None
    assert read_result(save_result(result, tmp_path / "none.npz", meta))[0].patches == [None] * 4
    with np.load(good) as z:
        order, reps = z["patch_order"].copy(), z["patch_reps"]
    order[1] = order[0]  # shape 0's order is no permutation
    bad = tmp_path / "bad.npz"
    _rewrite(good, bad, patch_order=order)
    with pytest.raises(ResultError, match="patches of shape 'shape_00'"):
        read_result(bad)
    _rewrite(good, bad, patch_reps=reps[:-1])
    with pytest.raises(ResultError, match="patch arrays of the wrong size"):
        read_result(bad)
    _rewrite(good, bad, patch_counts=None)
    with pytest.raises(ResultError, match="patch_counts missing"):
        read_result(bad)
    _rewrite(good, bad, patch_shapes=None)
    with pytest.raises(ResultError, match="patch_shapes missing"):
        read_result(bad)
    with np.load(good) as z:
        counts = z["patch_counts"].astype(np.float64)
    _rewrite(good, bad, patch_counts=counts)
    with pytest.raises(ResultError, match="patch_counts must be a 1-D integer array"):
        read_result(bad)


def test_atomic_write_leaves_no_temporary_file(fitted, tmp_path, monkeypatch):
    result, _, meta = fitted
    path = tmp_path / "r.npz"
    save_result(result, path, meta)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]
    before = path.read_bytes()

    def broken(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(results.np, "savez", broken)
    with pytest.raises(OSError, match="disk full"):
        save_result(result, path, meta)
    # The old file is intact and no temporary file is left behind.
    assert path.read_bytes() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.npz"]
    with pytest.raises(OSError):
        save_result(result, tmp_path / "new.npz", meta)
    assert not (tmp_path / "new.npz").exists()
    assert zipfile.is_zipfile(path)


def test_meta_checks(fitted, tmp_path):
    result, _, meta = fitted
    with pytest.raises(ValueError, match="4 shapes"):
        ResultMeta(meta.names, meta.n_vertices[:3], meta.mesh_hashes, [], [], meta.edges)
    wrong = ResultMeta(
        [*meta.names[:3], "other"],
        meta.n_vertices,
        meta.mesh_hashes,
        meta.file_hashes,
        meta.source_paths,
        meta.edges,
    )
    with pytest.raises(ValueError, match="different shapes"):
        save_result(result, tmp_path / "r.npz", wrong)
    with pytest.raises(FileNotFoundError, match="output folder"):
        save_result(result, tmp_path / "no" / "r.npz", meta)
