from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest

import czo.sync.consistent as consistent_module
from czo.baselines import ICSM, FunctionalMapNetwork
from czo.datasets.synthetic import make_collection
from czo.evaluation.metrics import bijectivity_error, cycle_error
from czo.geometry.shape import Shape, prepare_shapes
from czo.io.results import ResultMeta, load_result, save_result
from czo.maps.convert import fmap_from_p2p, pinv_mass
from czo.maps.network import MapNetwork
from czo.parallel import n_cores
from czo.sync.consistent import ConsistentZoomOut, pairwise_czo, symmetrize
from czo.sync.zoomout import zoomout
from tests.conftest import mean_error

N_SHAPES = 7
SCHEDULE = dict(k_init=10, k_final=50, step=5)


@pytest.fixture(scope="module")
def collection():
    coll = make_collection(N_SHAPES, 2000, seed=1)
    shapes = prepare_shapes(coll.meshes, 50, n_samples=600, cache=False)
    return coll, shapes


def sparse_noisy_network(coll, bad_fraction=0.25, seed=0):
    """Each shape linked to its 3 ring neighbours both ways; some edges badly wrong."""
    n = len(coll.meshes)
    pairs = sorted({tuple(sorted((i, (i + d) % n))) for i in range(n) for d in (1, 2, 3)})
    edges = [(i, j) for a, b in pairs for i, j in ((a, b), (b, a))]
    rng = np.random.default_rng(seed)
    bad = set(rng.permutation(len(edges))[: int(np.ceil(bad_fraction * len(edges)))].tolist())
    maps = {
        e: coll.rotated_map(*e, 1.2) if t in bad else coll.noisy_map(*e, 0.05, rng)
        for t, e in enumerate(edges)
    }
    return maps, {edges[t] for t in bad}


@pytest.fixture(scope="module")
def refined(collection):
    coll, shapes = collection
    maps, bad = sparse_noisy_network(coll)
    net = MapNetwork.from_shapes(shapes, maps)
    out = {iso: ConsistentZoomOut(iso=iso, **SCHEDULE).fit(shapes, net) for iso in (False, True)}
    return maps, bad, out


@pytest.mark.parametrize("iso", [False, True])
def test_recovers_ground_truth_from_a_corrupted_network(collection, refined, iso):
    coll, _ = collection
    maps, bad, results = refined
    assert len(bad) >= 0.2 * len(maps)
    init = np.mean([mean_error(coll, *e, m) for e, m in maps.items()])
    res = results[iso]
    out = np.mean([mean_error(coll, *e, res.p2p(*e)) for e in maps])
    assert out < init / 3
    # Pairs that were never edges come out just as well.
    far = mean_error(coll, 0, N_SHAPES // 2 + 1, res.p2p(0, N_SHAPES // 2 + 1))
    assert far < init / 3


def test_beats_pairwise_zoomout_on_the_wrong_edges(collection, refined):
    coll, shapes = collection
    maps, bad, results = refined
    zo = [
        mean_error(
            coll,
            i,
            j,
            zoomout(
                maps[(i, j)],
                shapes[i].basis,
                shapes[j].basis,
                samples_i=shapes[i].samples,
                samples_j=shapes[j].samples,
                **SCHEDULE,
            ).p2p_ij,
        )
        for i, j in bad
    ]
    czo = [mean_error(coll, *e, results[True].p2p(*e)) for e in bad]
    assert np.mean(czo) < 0.5 * np.mean(zo)


def test_output_maps_are_cycle_consistent(collection, refined):
    coll, _ = collection
    maps, _, results = refined
    res = results[True]
    rng = np.random.default_rng(0)
    for _ in range(5):
        a, b, c = rng.choice(N_SHAPES, 3, replace=False)
        cyc = [res.p2p(a, b), res.p2p(b, c), res.p2p(c, a)]
        err = cycle_error(coll.meshes[a], cyc).mean()
        init_cyc = [
            coll.noisy_map(a, b, 0.05, rng),
            coll.noisy_map(b, c, 0.05, rng),
            coll.noisy_map(c, a, 0.05, rng),
        ]
        # Consistent maps compose to (nearly) the identity: far below composed noisy maps.
        assert err < 0.3 * cycle_error(coll.meshes[a], init_cyc).mean()
        assert err < 0.03


def test_p2p_of_chosen_vertices_equals_rows_of_the_dense_map(refined):
    _, _, results = refined
    res = results[True]
    verts = np.array([7, 0, 7, res.embeddings[1].shape[0] - 1, 42])
    dense = res.p2p(1, 3)
    np.testing.assert_array_equal(res.p2p(1, 3, vertices=verts), dense[verts])


def test_cclb_constraints_and_history(refined):
    _, _, results = refined
    res = results[True]
    k = SCHEDULE["k_final"]
    m = int(0.9 * k)
    assert all(Y.shape == (k, m) for Y in res.cclb)
    stacked = np.vstack(res.cclb)
    # Y^T Y = n I holds for the full latent basis; the CCLB keeps orthogonal columns of it.
    np.testing.assert_allclose(stacked.T @ stacked, N_SHAPES * np.eye(m), atol=1e-8)
    # CZO-iso orthonormalises each shape's block (Theorem 5.1); plain CZO keeps the CCLB.
    assert res.params["orthonormalize"]
    for Y in res.cclb:
        np.testing.assert_allclose(Y.T @ Y, np.eye(m), atol=1e-8)
    plain = results[False]
    assert not plain.params["orthonormalize"]
    stacked = np.vstack(plain.cclb)
    np.testing.assert_allclose(stacked.T @ stacked, N_SHAPES * np.eye(m), atol=1e-8)
    assert max(np.abs(Y.T @ Y - np.eye(m)).max() for Y in plain.cclb) > 1e-3
    final = [50] * res.params["final_iterations"]
    assert res.params["final_iterations"] == 3
    assert [r.k for r in res.history] == list(range(10, 51, 5)) + final
    assert set(res.history[-1].seconds) >= {"encode", "voting", "cclb"}
    assert all(0 < w <= 1 for w in res.history[-1].weights.values())
    # n k <= dense_max here: every latent step solved densely, recorded as 0 LOBPCG iterations.
    assert [h.latent_iterations for h in res.history] == [0] * len(res.history)


def test_fmap_is_the_functional_map_of_the_reverse_point_wise_map(collection, refined):
    """``fmap(i, j) = C_ij`` carries functions of S_i to S_j: it is Eq. (1) of ``p2p(j, i)``
    and it sends the latent basis ``Y_i`` to ``Y_j``."""
    _, shapes = collection
    _, _, results = refined
    k = SCHEDULE["k_final"]
    for res in results.values():
        for i, j in ((0, 1), (2, 5)):
            C_ij = res.fmap(i, j)
            assert C_ij.shape == (k, k)
            Y_i, Y_j = res.cclb[i], res.cclb[j]
            np.testing.assert_allclose(C_ij @ Y_i, Y_j, atol=1e-8)
            phi_i, phi_j = shapes[i].basis, shapes[j].basis
            from_p2p = fmap_from_p2p(
                res.p2p(j, i), phi_i.evecs[:, :k], pinv_mass(phi_j.evecs[:, :k], phi_j.mass)
            )

            def gap(C, Y_i=Y_i, ref=from_p2p @ Y_i):
                # Compared on the latent functions, where C_ij is defined.
                return np.linalg.norm(C @ Y_i - ref) / np.linalg.norm(ref)

            assert gap(C_ij) < 0.3
            # The reverse map does not send Y_i to Y_j; a map to another shape is far off.
            assert not np.allclose(res.fmap(j, i) @ Y_i, Y_j, atol=1e-2)
            assert gap(res.fmap(i, j + 1)) > 2 * gap(C_ij)


def one_way_network(coll, shapes, bad=(0, 1), **kwargs):
    """One direction per pair, so that ``(i, j)`` and ``(j, i)`` cannot both be keys (each
    3-cycle ``i -> i+1 -> i+2 -> i`` has one backward chord); the map on ``bad`` is wrong.
    Returns the network and its edges; ``kwargs`` go to :meth:`MapNetwork.from_shapes`."""
    n = len(shapes)
    edges = [(i, (i + 1) % n) for i in range(n)] + [((i + 2) % n, i) for i in range(n)]
    rng = np.random.default_rng(5)
    maps = {
        e: coll.rotated_map(*e, 1.2) if e == bad else coll.noisy_map(*e, 0.03, rng) for e in edges
    }
    return MapNetwork.from_shapes(shapes, maps, **kwargs), edges


def test_weights_are_keyed_by_the_point_wise_edge(collection):
    """Every result keys its edge weights by the point-wise edge ``(i, j)`` (map ``T_ij``)."""
    coll, shapes = collection
    bad = (0, 1)
    net, edges = one_way_network(coll, shapes, bad)
    czo = ConsistentZoomOut(iso=False, k_init=10, k_final=20, step=10).fit(shapes, net)
    icsm = ICSM(k=20).fit(shapes, net)
    fn = FunctionalMapNetwork(k=20).fit(shapes, net)
    for weights in (czo.history[0].weights, czo.history[-1].weights, icsm.weights, fn.weights):
        assert set(weights) == set(edges)
        assert min(weights, key=weights.get) == bad  # the wrong map has the lowest weight


def test_a_trusted_point_wise_edge_keeps_weight_one_at_every_iteration(collection):
    # The network of the test above, one direction per pair, with its wrong map trusted: the
    # voting must give that point-wise edge weight 1 at every iteration (its functional map
    # is C_10), and blame another edge of its cycles instead.
    coll, shapes = collection
    bad = (0, 1)
    net, _ = one_way_network(coll, shapes, bad, trusted=[bad])
    czo = ConsistentZoomOut(iso=False, k_init=10, k_final=20, step=10).fit(shapes, net)
    first = czo.history[0].weights
    assert all(h.weights[bad] == 1.0 for h in czo.history)
    lowest = min(first, key=first.get)
    assert first[lowest] < 0.5 and lowest != bad and (0 in lowest or 1 in lowest)


def test_same_seed_same_result(collection, refined):
    _, shapes = collection
    maps, _, results = refined
    net = MapNetwork.from_shapes(shapes, maps)
    again = ConsistentZoomOut(iso=True, **SCHEDULE).fit(shapes, net)
    for a, b in zip(again.embeddings, results[True].embeddings, strict=True):
        np.testing.assert_array_equal(a, b)


def latent_gap_between_two_sample_sets(collection, maps, **params) -> float:
    """Largest difference of the CCLB fitted with the shapes' samples and with others."""
    _, shapes = collection
    other = [Shape(s.mesh, s.basis, np.sort(s.samples[::-1][:400])) for s in shapes]
    fits = [
        ConsistentZoomOut(**params).fit(sh, MapNetwork.from_shapes(sh, maps))
        for sh in (shapes, other)
    ]
    return max(np.abs(a - b).max() for a, b in zip(*(f.cclb for f in fits), strict=True))


def test_the_first_iteration_does_not_depend_on_the_samples(collection, refined):
    # One dimension: the given dense maps are encoded on every vertex, so two sample sets
    # give the same latent bases (a sample-dependent start flipped TOSCA_r centaur3 for
    # some seeds).  One reading: "select" chooses by the maps between the samples.
    gap = latent_gap_between_two_sample_sets(
        collection, refined[0], k_init=20, k_final=20, latent_truncation="hybrid"
    )
    assert gap < 1e-10


@pytest.mark.parametrize("dense_last", [True, False])
def test_dense_last_encodes_the_last_dimension_from_dense_maps(collection, refined, dense_last):
    # Two dimensions: with dense_last no step sees the samples, so two sample sets agree.
    gap = latent_gap_between_two_sample_sets(
        collection,
        refined[0],
        k_init=20,
        k_final=25,
        step=5,
        dense_last=dense_last,
        latent_truncation="hybrid",
    )
    assert (gap < 1e-10) == dense_last


def test_hybrid_truncation_is_canonical_then_consistent_at_the_last_two(
    collection, refined, monkeypatch
):
    _, shapes = collection
    net = MapNetwork.from_shapes(shapes, refined[0])
    # Two iterations: both are among the last two, so hybrid is the consistent reading.
    two = dict(k_init=20, k_final=25, step=5, final_iterations=0)
    a, b = (
        ConsistentZoomOut(latent_truncation=t, **two).fit(shapes, net)
        for t in ("hybrid", "consistent")
    )
    for Ya, Yb in zip(a.cclb, b.cclb, strict=True):
        np.testing.assert_array_equal(Ya, Yb)
    # Longer: the truncation of each iteration (the last two are the final iteration's).
    seen = spy_truncations(monkeypatch)
    for truncation, expected in (
        ("hybrid", [False, False, False, True, True]),
        ("canonical", [False] * 5),
        ("consistent", [True] * 5),
    ):
        seen.clear()
        ConsistentZoomOut(
            latent_truncation=truncation, k_init=20, k_final=35, step=5, final_iterations=1
        ).fit(shapes, net)
        assert seen == list(zip((20, 25, 30, 35, 35), expected, strict=True))
    with pytest.raises(ValueError, match="latent_truncation"):
        ConsistentZoomOut(latent_truncation="first")


def test_a_smaller_pool_bounds_the_latent_threads_and_keeps_the_bits(
    collection, refined, monkeypatch
):
    # --jobs 1 (a one-thread pool): the iterative latent solves get one thread, the two
    # readings run in turn, and the maps are those of the default pool to the last bit.
    _, shapes = collection
    net = MapNetwork.from_shapes(shapes, refined[0])
    schedule = dict(k_init=20, k_final=30, step=5, final_iterations=1, dense_max=0)
    threads = []
    inner = consistent_module.latent_eigenvectors

    def spy(*args, **kwargs):
        threads.append(kwargs["n_threads"])
        return inner(*args, **kwargs)

    monkeypatch.setattr(consistent_module, "latent_eigenvectors", spy)
    default = ConsistentZoomOut(**schedule).fit(shapes, net)
    cores = n_cores()
    assert threads and set(threads) <= {cores, max(1, cores // 2)}
    threads.clear()
    with ThreadPoolExecutor(1) as pool:
        alone = ConsistentZoomOut(executor=pool, **schedule).fit(shapes, net)
    assert threads and set(threads) == {1}
    assert alone.params["selected_truncation"] == default.params["selected_truncation"]
    for Ya, Yb in zip(alone.cclb, default.cclb, strict=True):
        np.testing.assert_array_equal(Ya, Yb)


def spy_truncations(monkeypatch) -> list[tuple[int, bool]]:
    """Record ``(k, consistent)`` of every latent basis computed from now on."""
    seen = []
    inner = ConsistentZoomOut._latent_bases

    def spy(self, fmaps, weights, shapes, k, start, consistent, tol, early, threads=None):
        seen.append((k, consistent))
        return inner(self, fmaps, weights, shapes, k, start, consistent, tol, early, threads)

    monkeypatch.setattr(ConsistentZoomOut, "_latent_bases", spy)
    return seen


@pytest.mark.parametrize("dense_max", [2000, 0])
def test_select_runs_both_readings_on_the_samples_and_keeps_the_more_bijective(
    collection, refined, monkeypatch, dense_max
):
    # dense_max=0: the iterative latent solver, the readings side by side with one thread
    # each and the chosen one alone on all the cores, with the same bits; 2000: the dense
    # solver, the readings in turn.
    _, shapes = collection
    net = MapNetwork.from_shapes(shapes, refined[0])
    schedule = dict(k_init=20, k_final=35, step=5, final_iterations=2, dense_max=dense_max)
    alone = {
        t: ConsistentZoomOut(latent_truncation=t, **schedule).fit(shapes, net)
        for t in ("hybrid", "consistent")
    }
    seen = spy_truncations(monkeypatch)
    res = ConsistentZoomOut(**schedule).fit(shapes, net)
    chosen = res.params["selected_truncation"]
    scores = res.params["selection_bijectivity"]
    assert res.params["latent_truncation"] == "select"
    assert set(scores) == {"hybrid", "consistent"} and scores[chosen] == min(scores.values())
    assert all(0 <= v < 0.1 for v in scores.values())
    # Both readings on the samples (20, 25, 30; in either order at each k when side by
    # side), the chosen one alone from the first iteration encoded on every vertex (35,
    # then twice more).
    both = [(k, c) for k in (20, 25, 30) for c in (False, True)]
    rest = alone[chosen]
    tail = [(35, chosen == "consistent"), (35, True), (35, True)]
    assert [sorted(seen[t : t + 2]) for t in (0, 2, 4)] == [both[:2], both[2:4], both[4:]]
    assert seen[6:] == tail
    # The chosen run is the one of its reading alone, to the last bit.
    for Ya, Yb in zip(res.cclb, rest.cclb, strict=True):
        np.testing.assert_array_equal(Ya, Yb)
    assert [r.k for r in res.history] == [r.k for r in rest.history]
    assert "select" in res.history[2].seconds
    # Beyond select_max_shapes the hybrid runs alone, as latent_truncation="hybrid".
    seen.clear()
    big = ConsistentZoomOut(select_max_shapes=len(shapes) - 1, **schedule).fit(shapes, net)
    assert big.params["selected_truncation"] == "hybrid" and not big.params["selection_bijectivity"]
    assert len(seen) == len(big.history) == 6
    for Ya, Yb in zip(big.cclb, alone["hybrid"].cclb, strict=True):
        np.testing.assert_array_equal(Ya, Yb)
    for bad in (1, 2.5, True):
        with pytest.raises(ValueError, match="select_max_shapes"):
            ConsistentZoomOut(select_max_shapes=bad)


def test_latent_tolerance_is_tight_only_at_the_last_two_iterations_and_dtype_is_passed(
    collection, refined, monkeypatch
):
    import czo.sync.consistent as module

    _, shapes = collection
    net = MapNetwork.from_shapes(shapes, refined[0])
    seen, dtypes, wanted, iterations = [], [], [], []
    inner = module.latent_eigenvectors

    def spy(fmaps, weights, n, k, m, *, tol, dtype, converge, **kwargs):
        seen.append(tol)
        dtypes.append(dtype)
        wanted.append((k, m, converge))
        out = inner(fmaps, weights, n, k, m, tol=tol, dtype=dtype, converge=converge, **kwargs)
        iterations.append(out.iterations)
        return out

    monkeypatch.setattr(module, "latent_eigenvectors", spy)
    schedule = dict(k_init=20, k_final=35, step=5, final_iterations=1, dense_max=0)
    early = ConsistentZoomOut(latent_truncation="hybrid", latent_tol=1e-5, **schedule)
    res = early.fit(shapes, net)
    assert seen == [3e-4, 3e-4, 3e-4, 1e-5, 1e-5]
    # The history keeps each iteration's LOBPCG iterations (what the solves returned).
    assert [h.latent_iterations for h in res.history] == iterations
    assert min(iterations) > 0
    assert early.get_params()["latent_tol_early"] == 3e-4
    # The early solves (canonical reading, all k wanted) converge the floor(0.9 k) pairs an
    # iteration keeps; the last two (consistent reading) converge all they want.
    assert wanted == [(20, 20, 18), (25, 25, 22), (30, 30, 27), (35, 31, None), (35, 31, None)]
    seen.clear()
    dtypes.clear()
    wanted.clear()
    ConsistentZoomOut(latent_truncation="hybrid", latent_tol_early=None, **schedule).fit(
        shapes, net
    )
    assert seen == [1e-4] * 5
    assert [c for _, _, c in wanted] == [None] * 5
    # "auto" below FLOAT32_MIN_SIZE (n k here is at most 10 x 35): float32 before the last
    # TIGHT_LAST solves, float64 for them and for early tolerances below FLOAT32_MIN_TOL.
    assert dtypes == [np.float32] * 3 + [np.float64] * 2
    dtypes.clear()
    ConsistentZoomOut(latent_truncation="hybrid", latent_tol_early=1e-6, **schedule).fit(
        shapes, net
    )
    assert dtypes == [np.float64] * 5
    for chosen, kwargs in (
        (np.float32, dict(latent_dtype="float32")),
        (np.float64, dict(latent_dtype="float64")),
    ):
        dtypes.clear()
        ConsistentZoomOut(latent_truncation="hybrid", **kwargs, **schedule).fit(shapes, net)
        assert set(dtypes) == {chosen}
    monkeypatch.setattr(module, "FLOAT32_MIN_SIZE", len(shapes) * 30)
    dtypes.clear()
    ConsistentZoomOut(latent_truncation="hybrid", **schedule).fit(shapes, net)
    # k = 20, 25 early (float32), 30 early, then 35, 35 (the last two) at n k >= 300.
    assert dtypes == [np.float32] * 5
    monkeypatch.setattr(module, "FLOAT32_MIN_SIZE", len(shapes) * 35)
    dtypes.clear()
    ConsistentZoomOut(latent_truncation="hybrid", latent_tol_early=1e-6, **schedule).fit(
        shapes, net
    )
    assert dtypes == [np.float64] * 3 + [np.float32] * 2  # from n k = 10 x 35 on
    for bad in ("float16", np.float32, None):
        with pytest.raises(ValueError, match="latent_dtype"):
            ConsistentZoomOut(latent_dtype=bad)
    for name in ("latent_tol", "latent_tol_early"):
        for bad in (0, -1e-3, True, "1e-3"):
            with pytest.raises(ValueError, match=name):
                ConsistentZoomOut(**{name: bad})
    with pytest.raises(ValueError, match="latent_tol"):
        ConsistentZoomOut(latent_tol=None)


def test_sample_bijectivity_is_the_mean_return_distance_both_ways():
    from czo.sync.consistent import _sample_bijectivity

    emb_a, emb_b = np.array([[0.0], [1.0]]), np.array([[0.0], [0.1]])
    points_a = np.array([[0.0, 0, 0], [1, 0, 0]])
    points_b = np.array([[0.0, 0, 0], [0, 2, 0]])
    # a -> b is the identity, b -> a sends both to a_0: a_1 returns at a_0 (distance 1),
    # b_1 comes back at b_0 (distance 2).
    assert _sample_bijectivity(emb_a, emb_b, points_a, points_b) == pytest.approx((0.5 + 1) / 2)
    assert _sample_bijectivity(emb_a, emb_a, points_a, points_a) == 0


def test_final_iterations_repeat_the_last_dimension_and_are_validated(collection, refined):
    _, shapes = collection
    net = MapNetwork.from_shapes(shapes, refined[0])
    res = ConsistentZoomOut(k_init=20, k_final=30, step=5, final_iterations=2).fit(shapes, net)
    assert [r.k for r in res.history] == [20, 25, 30, 30, 30]
    assert res.params["final_iterations"] == 2
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError, match="final_iterations"):
            ConsistentZoomOut(final_iterations=bad)


def test_symmetrize_keeps_the_map_closer_to_identity():
    near = np.eye(3) + 0.01
    far = np.eye(3) * -1.0
    out = symmetrize({(0, 1): far, (1, 0): near, (1, 2): near}, "identity")
    np.testing.assert_array_equal(out[(0, 1)], near.T)
    np.testing.assert_array_equal(out[(1, 0)], near)
    np.testing.assert_array_equal(out[(2, 1)], near.T)  # one-way edge gets its reverse


def test_symmetrize_by_orthogonality_ignores_eigenfunction_signs():
    # An exact isometry whose shapes' first eigenfunctions have opposite signs, against a
    # noisy map with the same signs: only the orthogonality defect prefers the isometry.
    rng = np.random.default_rng(0)
    signs = np.diag([1.0, -1.0, 1.0, -1.0])
    noisy = np.eye(4) + 0.2 * rng.standard_normal((4, 4))
    fmaps = {(0, 1): signs, (1, 0): noisy}
    out = symmetrize(fmaps, "orthogonality")
    np.testing.assert_array_equal(out[(0, 1)], signs)
    np.testing.assert_array_equal(out[(1, 0)], signs.T)
    out = symmetrize(fmaps)  # default: "identity", Algorithm 1 as printed
    np.testing.assert_array_equal(out[(1, 0)], noisy)
    np.testing.assert_array_equal(out[(0, 1)], noisy.T)
    with pytest.raises(ValueError, match="orthogonality"):
        symmetrize(fmaps, "closest")
    with pytest.raises(ValueError, match="symmetrize_by"):
        ConsistentZoomOut(symmetrize_by="closest")


def test_pairwise_czo_beats_zoomout_both_ways(collection):
    coll, shapes = collection
    rng = np.random.default_rng(3)
    p01, p10 = coll.noisy_map(0, 1, 0.06, rng), coll.noisy_map(1, 0, 0.06, rng)
    r01, r10, _ = pairwise_czo(shapes[0], shapes[1], p01, p10, **SCHEDULE)
    s0, s1 = shapes[:2]
    z01 = zoomout(
        p01, s0.basis, s1.basis, samples_i=s0.samples, samples_j=s1.samples, **SCHEDULE
    ).p2p_ij
    z10 = zoomout(
        p10, s1.basis, s0.basis, samples_i=s1.samples, samples_j=s0.samples, **SCHEDULE
    ).p2p_ij
    # Measured: init 0.040, ZoomOut 0.026, pairwise CZO 0.017 (both directions alike).
    assert mean_error(coll, 0, 1, r01) < 0.8 * mean_error(coll, 0, 1, z01)
    assert mean_error(coll, 1, 0, r10) < 0.8 * mean_error(coll, 1, 0, z10)
    bij_czo = bijectivity_error(coll.meshes[0], r01, r10).mean()
    assert bij_czo < 0.8 * bijectivity_error(coll.meshes[0], z01, z10).mean()


def test_sample_maps_soft_by_default_hard_on_request_both_recover(collection, refined, monkeypatch):
    coll, shapes = collection
    maps, _, results = refined
    net = MapNetwork.from_shapes(shapes, maps)
    calls = []
    soft = consistent_module.sinkhorn_soft_maps

    def counted(*args, **kwargs):
        calls.append(1)
        return soft(*args, **kwargs)

    monkeypatch.setattr(consistent_module, "sinkhorn_soft_maps", counted)
    hard = ConsistentZoomOut(iso=True, sample_maps="nearest", **SCHEDULE).fit(shapes, net)
    assert not calls  # the hard reading never builds soft maps
    assert hard.params["sample_maps"] == "nearest"
    assert results[True].params["sample_maps"] == "sinkhorn"
    init = np.mean([mean_error(coll, *e, m) for e, m in maps.items()])
    for res in (hard, results[True]):
        assert np.mean([mean_error(coll, *e, res.p2p(*e)) for e in maps]) < init / 3
    assert not np.array_equal(hard.p2p(0, 1), results[True].p2p(0, 1))
    with pytest.raises(ValueError, match="sample_maps"):
        ConsistentZoomOut(sample_maps="soft")


def test_schedule_and_size_validation(collection):
    _, shapes = collection
    net = MapNetwork.from_shapes(shapes[:2], {(0, 1): np.zeros(shapes[0].n_vertices, int)})
    with pytest.raises(ValueError, match="k_final"):
        ConsistentZoomOut(k_final=80).fit(shapes[:2], net)
    with pytest.raises(ValueError, match="latent_fraction"):
        ConsistentZoomOut(latent_fraction=0)
    with pytest.raises(ValueError):
        ConsistentZoomOut(k_init=30, k_final=20)


@pytest.mark.slow
def test_dask_executor_gives_the_same_result(collection):
    distributed = pytest.importorskip("distributed")
    coll, shapes = collection
    maps, _ = sparse_noisy_network(coll)
    net = MapNetwork.from_shapes(shapes, maps)
    small = dict(k_init=10, k_final=20, step=5)
    ref = ConsistentZoomOut(**small).fit(shapes, net)
    with distributed.Client(
        processes=False, n_workers=1, threads_per_worker=2, dashboard_address=None
    ) as client:
        res = ConsistentZoomOut(executor=client.get_executor(), **small).fit(shapes, net)
    for a, b in zip(ref.embeddings, res.embeddings, strict=True):
        np.testing.assert_array_equal(a, b)


def test_output_maps_in_float32_match_the_exact_float64_search(collection, refined):
    coll, _ = collection
    maps, _, results = refined
    res = results[True]
    for e in list(maps)[:6]:
        fast, exact = res.p2p(*e), res.p2p(*e, dtype=np.float64)
        assert np.mean(fast == exact) >= 0.999
        assert mean_error(coll, *e, fast) == pytest.approx(mean_error(coll, *e, exact), abs=2e-4)
    # The float64 search is the exact minimiser of Eq. (5).
    i, j = next(iter(maps))
    d = ((res.embeddings[i][:50, None, :] - res.embeddings[j][None, :, :]) ** 2).sum(-1)
    np.testing.assert_array_equal(
        res.p2p(i, j, vertices=np.arange(50), dtype=np.float64), d.argmin(axis=1)
    )


def test_searches_on_every_vertex_of_large_shapes_are_pruned_to_the_same_maps(
    monkeypatch, tmp_path
):
    # Shapes above PRUNE_MIN_POINTS: the searches on every vertex (dense_last and the final
    # iterations) run pruned by the shapes' patches; without patches (the small-shape path,
    # one score matrix both ways) the refinement is the same up to float32 near-ties.
    import czo.maps.knn as knn
    import czo.sync.consistent as consistent

    coll = make_collection(4, 3600, seed=4)
    assert min(m.n_vertices for m in coll.meshes) >= knn.PRUNE_MIN_POINTS
    shapes = prepare_shapes(coll.meshes, 30, n_samples=400, cache=False)
    maps, _ = sparse_noisy_network(coll, bad_fraction=0.0)
    net = MapNetwork.from_shapes(shapes, maps)
    czo = ConsistentZoomOut(
        iso=True, k_init=10, k_final=30, step=10, final_iterations=1, latent_truncation="hybrid"
    )
    calls = []
    real = knn.nearest_neighbors_pruned
    monkeypatch.setattr(
        knn, "nearest_neighbors_pruned", lambda *a, **k: calls.append(1) or real(*a, **k)
    )
    pruned = czo.fit(shapes, net)
    assert len(calls) == 2 * 2 * len({tuple(sorted(e)) for e in maps})  # 2 dense steps, 2 ways
    # The result keeps the patches, also through its file: its dense maps are pruned too.
    assert pruned.patches is not None and all(p is not None for p in pruned.patches)
    meta = ResultMeta.from_meshes(coll.meshes, [None] * len(coll.meshes), net.edges)
    back = load_result(save_result(pruned, tmp_path / "r.npz", meta))
    for got, want in zip(back.patches, pruned.patches, strict=True):
        np.testing.assert_array_equal(got.order, want.order)
        np.testing.assert_array_equal(got.reps, want.reps)
    monkeypatch.setattr(consistent, "mesh_patches", lambda mesh: None)
    calls.clear()
    full = czo.fit(shapes, net)
    assert not calls
    for e in maps:
        assert (pruned.p2p(*e) == full.p2p(*e)).mean() > 0.999
    err = np.mean([mean_error(coll, *e, pruned.p2p(*e)) for e in maps])
    assert err == pytest.approx(
        np.mean([mean_error(coll, *e, full.p2p(*e)) for e in maps]), rel=1e-3
    )
