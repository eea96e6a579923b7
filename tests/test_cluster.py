"""The Dask path (a 2-process LocalCluster) gives bit-identical results to the thread pool."""

from __future__ import annotations

import numpy as np
import pytest

from czo.datasets.described import load_dataset
from czo.datasets.synthetic import make_collection
from czo.geometry.shape import prepare_shapes
from czo.initial_maps.network import init_network
from czo.maps.network import MapNetwork
from czo.parallel import LocalRunner, is_dask_client
from czo.sync.consistent import ConsistentZoomOut

distributed = pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    from czo.cluster import dask_client

    with dask_client("local:2") as c:
        yield c


def assert_same_result(a, b):
    assert a.names == b.names
    for x, y in zip(a.embeddings, b.embeddings, strict=True):
        np.testing.assert_array_equal(x, y)
    for x, y in zip(a.cclb, b.cclb, strict=True):
        np.testing.assert_array_equal(x, y)
    for ra, rb in zip(a.history, b.history, strict=True):
        assert ra.weights == rb.weights


def test_local_runner_resolves_handles_in_order():
    with LocalRunner() as run:
        a, b = run.put([np.arange(3), np.ones(3)])
        s = run.submit(np.add, a, b)
        t = run.submit(np.multiply, s, 2.0)
        assert [list(x) for x in run.gather([s, t])] == [[1, 2, 3], [2, 4, 6]]
    assert not is_dask_client(run.executor) and is_dask_client(distributed.Client)


def test_realign_copies_unaligned_arrays_only():
    from czo.cluster import realign

    buf = np.zeros(8 * 12 + 1, dtype=np.uint8)
    odd = buf[1:].view(np.float64).reshape(3, 4)  # one byte off: not aligned for float64
    odd[...] = np.arange(12.0).reshape(3, 4)
    assert not odd.flags.aligned
    fixed, _ = realign((odd, np.ones(3)))
    assert fixed.flags.aligned and np.array_equal(fixed, odd)
    ok = np.ones(3)
    assert realign(ok) is ok


def test_generated_network_on_dask_is_bit_identical(client):
    # Bases, initial maps and CZO-iso (iterative latent solver: dense_max=0) on the cluster.
    coll = make_collection(n_shapes=6, n_vertices=600, seed=2)
    ring = [(i, (i + 1) % 6) for i in range(6)] + [(0, 3), (2, 5)]
    edges = sorted({e for i, j in ring for e in ((i, j), (j, i))})
    local = prepare_shapes(coll.meshes, 40, n_samples=300, cache=False)
    remote = prepare_shapes(coll.meshes, 40, n_samples=300, cache=False, executor=client)
    for s, r in zip(local, remote, strict=True):
        np.testing.assert_array_equal(s.basis.evecs, r.basis.evecs)
        np.testing.assert_array_equal(s.samples, r.samples)
    meshes, bases = coll.meshes, [s.basis for s in local]
    maps = init_network(meshes, bases, edges, method="auto", k=20, n_descriptors=20)
    maps_dask = init_network(
        meshes, bases, edges, method="auto", k=20, n_descriptors=20, executor=client
    )
    assert all(np.array_equal(maps[e], maps_dask[e]) for e in edges)
    net = MapNetwork.from_shapes(local, maps)
    params = {"k_init": 10, "k_final": 40, "step": 10, "dense_max": 0}
    ref = ConsistentZoomOut(**params).fit(local, net)
    got = ConsistentZoomOut(**params, executor=client).fit(local, net)
    assert_same_result(ref, got)
    # ... and the refinement did its job against the generator's ground truth.
    gt = coll.ground_truth(0, 3)
    v = coll.meshes[3].vertices
    err = lambda p: np.linalg.norm(v[p] - v[gt], axis=1).mean()  # noqa: E731
    assert err(got.p2p(0, 3)) < err(maps[(0, 3)])


@pytest.mark.slow
def test_camel_gallop_on_dask_is_bit_identical(client, data_dir):
    ds = load_dataset(data_dir / "camel_gallop")
    names = list(ds.shape_names)
    shapes = prepare_shapes([ds.load_mesh(n) for n in names], 50)
    idx = {n: t for t, n in enumerate(names)}
    maps = {(idx[a], idx[b]): ds.init_map("given", a, b) for a, b in ds.init_edges("given")}
    net = MapNetwork.from_shapes(shapes, maps)
    params = {"k_init": 20, "k_final": 50, "step": 10}
    ref = ConsistentZoomOut(**params).fit(shapes, net)
    got = ConsistentZoomOut(**params, executor=client).fit(shapes, net)
    assert_same_result(ref, got)


def test_a_missing_or_broken_scheduler_file_fails_fast(tmp_path):
    """Dask's client waits forever for a missing scheduler file and raises AssertionError on
    one without an address; czo waits Dask's connect timeout and names the file."""
    import dask.config

    from czo.cluster import dask_client, scheduler_file_address

    missing = tmp_path / "scheduler.json"
    with (
        dask.config.set({"distributed.comm.timeouts.connect": "0.3s"}),
        pytest.raises(ValueError, match=r"scheduler\.json not found \(waited 0\.3 s\)"),
        dask_client(str(missing)),
    ):
        pass
    for text in ("{not json", '{"x": 1}', "[1]", ""):
        missing.write_text(text)
        with pytest.raises(ValueError, match="holds no scheduler address"):
            scheduler_file_address(missing, timeout=0)
    missing.write_text('{"address": "tcp://127.0.0.1:8786", "type": "Scheduler"}')
    assert scheduler_file_address(missing, timeout=0) == "tcp://127.0.0.1:8786"
