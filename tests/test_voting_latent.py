import warnings
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from scipy.stats import ortho_group

import czo.sync.latent_solver as latent_solver
from czo.errors import NetworkError
from czo.parallel import run_tasks
from czo.sync.latent import (
    canonicalize,
    cclb,
    latent_bases,
    latent_block_matrix,
    latent_eigenvectors,
    orthonormalize_columns,
    solved_densely,
)
from czo.sync.latent_solver import (
    LatentOperator,
    RowBlocks,
    TwoLevelPreconditioner,
    lobpcg_smallest,
    polar_factors,
    tree_clusters,
)
from czo.sync.voting import three_cycles, voting_weights


def consistent_network(n=6, k=8, seed=0, extra=()):
    """Functional maps C_ij = Y_j Y_i^-1 from random orthogonal Y_i: perfectly consistent."""
    rng = np.random.default_rng(seed)
    Y = [ortho_group.rvs(k, random_state=rng) for _ in range(n)]
    edges = [(i, j) for i in range(n) for j in range(n) if i != j]
    return Y, {(i, j): Y[j] @ Y[i].T for i, j in edges}


def test_three_cycles_enumeration_and_bound():
    edges = [(0, 1), (1, 2), (2, 0), (0, 2), (2, 1), (1, 0), (2, 3)]
    cyc = three_cycles(edges)
    assert sorted(map(tuple, cyc)) == [(0, 1, 2), (0, 2, 1)]
    full = [(i, j) for i in range(8) for j in range(8) if i != j]
    all_c = three_cycles(full)
    assert len(all_c) == 2 * 56  # 8 choose 3 triangles, two orientations
    few = three_cycles(full, max_cycles_per_edge=2, seed=0)
    assert len(few) < len(all_c)
    counts = {}
    for a, b, c in few:
        for e in ((a, b), (b, c), (c, a)):
            counts[e] = counts.get(e, 0) + 1
    assert set(counts) == set(full)  # every edge still voted on


def test_voting_downweights_the_corrupted_edge():
    _, fmaps = consistent_network()
    k = 8
    bad = (1, 4)
    fmaps[bad] = ortho_group.rvs(k, random_state=5)
    w = voting_weights(fmaps, max_cycles_per_edge=None)
    assert w[bad] < 0.05
    good = [v for e, v in w.items() if e != bad]
    assert min(good) > 0.5


def test_a_trusted_edge_keeps_weight_one_and_its_cycles_blame_the_others():
    # The corrupted edge is declared trusted (as a landmark map would be): it keeps weight
    # 1, and the cycles through it are explained by their other edges, which lose weight.
    _, fmaps = consistent_network()
    bad = (1, 4)
    fmaps[bad] = ortho_group.rvs(8, random_state=5)
    plain = voting_weights(fmaps, max_cycles_per_edge=None)
    assert voting_weights(fmaps, max_cycles_per_edge=None, trusted=()) == plain
    w = voting_weights(fmaps, max_cycles_per_edge=None, trusted=[bad])
    assert w[bad] == 1.0
    # Each cycle 1 -> 4 -> c -> 1 now blames (4, c) or (c, 1) (the LP picks one of them);
    # without the trust both kept weight > 0.5.
    others = [c for c in range(6) if c not in (1, 4)]
    assert min(min(plain[(4, c)], plain[(c, 1)]) for c in others) > 0.5
    assert max(min(w[(4, c)], w[(c, 1)]) for c in others) < 0.05
    far = [e for e in fmaps if 1 not in e and 4 not in e]
    assert min(w[e] for e in far) > 0.5
    # Every edge trusted: no cycle is left to vote, every weight is 1.
    assert set(voting_weights(fmaps, trusted=list(fmaps)).values()) == {1.0}
    with pytest.raises(NetworkError, match="trusted"):
        voting_weights(fmaps, trusted=[(0, 9)])


def test_no_cycles_gives_uniform_weights():
    fm = {(0, 1): np.eye(3), (1, 0): np.eye(3)}
    assert voting_weights(fm) == {(0, 1): 1.0, (1, 0): 1.0}


def test_latent_bases_of_a_consistent_network():
    Y, fmaps = consistent_network()
    n, k = len(Y), 8
    w = dict.fromkeys(fmaps, 1.0)
    W = latent_block_matrix(fmaps, w, n, k)
    np.testing.assert_allclose(W, W.T, atol=1e-12)
    # The true latent bases are in the null space of W (zero objective).
    np.testing.assert_allclose(W @ np.vstack(Y), 0, atol=1e-9)
    Ys = latent_bases(fmaps, w, n, k)
    stacked = np.vstack(Ys)
    np.testing.assert_allclose(stacked.T @ stacked, n * np.eye(k), atol=1e-9)
    for (i, j), C in fmaps.items():
        np.testing.assert_allclose(C @ Ys[i], Ys[j], atol=1e-8)
    # Unit vectors carried along a spanning tree are consistent latent bases here.
    bounds = np.array([0, n])
    op = LatentOperator(fmaps, w, n, k, bounds)
    carried = TwoLevelPreconditioner(op, fmaps, w, coarse_max=2 * k).transported(np.arange(k))
    for (i, j), C in fmaps.items():
        np.testing.assert_allclose(C @ carried[i], carried[j], atol=1e-10)
    # The large-network solver (block LOBPCG), at a tight tolerance.
    other = latent_bases(fmaps, w, n, k, dense_max=0, tol=1e-10)
    s = np.vstack(other)
    np.testing.assert_allclose(s.T @ s, n * np.eye(k), atol=1e-8)
    for (i, j), C in fmaps.items():
        np.testing.assert_allclose(C @ other[i], other[j], atol=1e-8)


def noisy_network(n=30, k=12, seed=3):
    """Sparse noisy network (ring + chords): no clean spectral gap, as on real data."""
    Y, _ = consistent_network(n=n, k=k, seed=seed)
    rng = np.random.default_rng(seed + 1)
    pairs = {(i, (i + 1) % n) for i in range(n)} | {(i, (i + 7) % n) for i in range(0, n, 2)}
    fmaps = {}
    for i, j in pairs:
        C = Y[j] @ Y[i].T + 0.3 * rng.standard_normal((k, k))
        fmaps[(i, j)], fmaps[(j, i)] = C, C.T + 0.1 * rng.standard_normal((k, k))
    w = {e: float(rng.uniform(0.2, 1.0)) for e in fmaps}
    return fmaps, w


@pytest.mark.slow
def test_large_network_solver_matches_dense_eigh_on_a_noisy_network():
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    W = latent_block_matrix(fmaps, w, n, k)
    vals = np.linalg.eigvalsh(W)
    for m in (k, 9):
        ref = np.vstack(latent_bases(fmaps, w, n, k, m))
        big = np.vstack(latent_bases(fmaps, w, n, k, m, dense_max=0, tol=1e-10))
        np.testing.assert_allclose(big.T @ big, n * np.eye(m), atol=1e-8)
        # Same objective (the m smallest eigenvalues) and the same subspace.
        np.testing.assert_allclose(np.trace(big.T @ W @ big) / n, vals[:m].sum(), rtol=1e-9)
        cosines = np.linalg.svd(ref.T @ big / n, compute_uv=False)
        assert cosines.min() > 1 - 1e-9


def test_warm_start_from_a_smaller_dimension_gives_the_same_eigenvectors():
    # The k = 10 solution, padded with zero rows, starts the k = 12 solve (as in CZO).
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    small = latent_eigenvectors(
        {e: C[:10, :10] for e, C in fmaps.items()}, w, n, 10, dense_max=0, tol=1e-10
    )
    assert small.vectors.shape[:2] == (n, 10) and small.vectors.shape[2] > 10  # extra vectors
    cold = latent_eigenvectors(fmaps, w, n, k, dense_max=0, tol=1e-10)
    warm = latent_eigenvectors(fmaps, w, n, k, dense_max=0, tol=1e-10, start=small)
    vals = np.linalg.eigvalsh(latent_block_matrix(fmaps, w, n, k))
    for sol in (cold, warm):
        np.testing.assert_allclose(sol.values[:k], vals[:k], rtol=1e-9)
    a, b = (np.vstack(s.bases()) for s in (cold, warm))
    assert np.linalg.svd(a.T @ b / n, compute_uv=False).min() > 1 - 1e-9


def test_solved_densely_is_the_solver_latent_eigenvectors_takes():
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    for dense_max in (n * k, n * k - 1):
        sol = latent_eigenvectors(fmaps, w, n, k, 6, dense_max=dense_max, tol=1e-4)
        assert solved_densely(n, k, dense_max) == (dense_max == n * k)
        assert (sol.iterations == 0) == solved_densely(n, k, dense_max)


def test_dense_solver_in_float32_gives_the_float64_eigenvectors_to_its_precision():
    # ConsistentZoomOut's early dense solves (latent_dtype="auto") run in float32.
    n, k, m = 12, 10, 9
    fmaps, w = noisy_network(n, k)
    exact = latent_eigenvectors(fmaps, w, n, k, m)
    single = latent_eigenvectors(fmaps, w, n, k, m, dtype=np.float32)
    assert single.iterations == 0 and single.vectors.dtype == single.values.dtype == np.float64
    vals = np.linalg.eigvalsh(latent_block_matrix(fmaps, w, n, k))
    np.testing.assert_allclose(single.values, vals[:m], rtol=1e-4, atol=1e-5 * vals[-1])
    a, b = (np.vstack(s.bases()) for s in (exact, single))
    np.testing.assert_allclose(b.T @ b, n * np.eye(m), atol=1e-4)
    cosines = np.linalg.svd(a.T @ b / n, compute_uv=False)
    assert 1 - 1e-6 < cosines.min() and not np.array_equal(a, b)


def test_iterative_solver_gives_the_same_bits_on_any_number_of_threads(monkeypatch):
    # Row blocks one per core whatever n_threads, and the coarse factor and solves on one
    # BLAS thread (OpenBLAS's change with its threads): so the two readings of "select",
    # one thread each, give the maps of a reading run alone on all the cores.
    monkeypatch.setattr("czo.sync.latent.n_cores", lambda: 2)
    n, k = 40, 12
    fmaps, w = noisy_network(n, k)
    solve = [
        latent_eigenvectors(fmaps, w, n, k, 10, dense_max=0, tol=1e-5, n_threads=t) for t in (1, 2)
    ]
    assert solve[0].iterations == solve[1].iterations > 0
    np.testing.assert_array_equal(solve[0].values, solve[1].values)
    np.testing.assert_array_equal(solve[0].vectors, solve[1].vectors)


def test_two_level_preconditioner_with_clusters_matches_dense_eigh():
    # coarse_max = 5 k: the spanning tree is cut into clusters of >= 6 shapes.
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    cluster, parent, order = tree_clusters(n, w, 6)
    sizes = np.bincount(cluster)
    assert sizes.sum() == n and (sizes[1:] >= 6).all() and len(sizes) >= 3
    position = np.argsort(order)
    for v in range(n):  # a spanning tree along edges of the network, parents first
        if parent[v] >= 0:
            assert position[parent[v]] < position[v] and (parent[v], v) in fmaps
    roots = [v for v in range(n) if parent[v] < 0 or cluster[parent[v]] != cluster[v]]
    assert sorted(cluster[roots]) == list(range(len(sizes)))  # clusters hang together
    bounds = np.array([0, 11, 30])
    with ThreadPoolExecutor(2) as pool:
        op = LatentOperator(fmaps, w, n, k, bounds, pool)
        W = latent_block_matrix(fmaps, w, n, k)
        X = np.random.default_rng(0).standard_normal((n * k, 5))
        np.testing.assert_allclose(op(X), W @ X, atol=1e-12)
        precond = TwoLevelPreconditioner(op, fmaps, w, coarse_max=5 * k, coarse_share=1.0)
        assert precond.n_clusters == len(np.bincount(tree_clusters(n, w, 6)[0]))
        X0 = np.random.default_rng(1).standard_normal((n * k, k + 4))
        vals, vecs, its = lobpcg_smallest(
            op, X0, k, precond, RowBlocks(k * bounds, pool), tol=1e-10 * op.scale
        )
    ref_vals, ref = np.linalg.eigh(W)
    np.testing.assert_allclose(vals[:k], ref_vals[:k], rtol=1e-9)
    assert np.linalg.svd(ref[:, :k].T @ vecs[:, :k], compute_uv=False).min() > 1 - 1e-9
    assert 0 < its < 300


def test_coarse_matrix_is_the_galerkin_product_and_its_size_follows_the_share():
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    W = latent_block_matrix(fmaps, w, n, k)
    with ThreadPoolExecutor(2) as pool:
        op = LatentOperator(fmaps, w, n, k, np.array([0, 13, 30]), pool)
        precond = TwoLevelPreconditioner(op, fmaps, w, coarse_max=5 * k, coarse_share=1.0)
        # 5% of n k = 18 unknowns: clusters of ceil(360 / 18) = 20 shapes, so at most 2.
        small = TwoLevelPreconditioner(op, fmaps, w, coarse_max=5 * k)
    nc = precond.n_clusters
    assert nc >= 3 and small.n_clusters <= 2
    P = np.zeros((n * k, nc * k))  # P_c: block (i, cluster(i)) = T_i
    for i in range(n):
        c = precond.cluster[i]
        P[i * k : (i + 1) * k, c * k : (c + 1) * k] = precond.T[i]
    factor, lower = precond.factor
    L = np.tril(factor) if lower else np.triu(factor).T
    shift = 1e-8 * op.scale * np.eye(nc * k)
    np.testing.assert_allclose(L @ L.T - shift, P.T @ W @ P, atol=1e-9 * np.abs(W).max())


def _polar(A):
    U, _, Vt = np.linalg.svd(A)
    return U @ Vt


def test_polar_factors_match_the_svd_and_take_it_for_ill_conditioned_maps():
    rng = np.random.default_rng(3)
    k = 20
    well = rng.standard_normal((5, k, k)) + 3 * np.eye(k)
    U, s, Vt = np.linalg.svd(rng.standard_normal((k, k)))
    s[-1] = 1e-6 * s[0]  # cond 1e6: A^T A would lose the last direction
    ill = (U * s) @ Vt
    rank = rng.standard_normal((k, 5)) @ rng.standard_normal((5, k))  # rank 5 of 20
    A = np.concatenate([well, [ill, rank, np.zeros((k, k))]])
    P = polar_factors(A)
    for a in range(len(well) + 1):  # full rank: the one orthogonal polar factor
        np.testing.assert_allclose(P[a] @ P[a].T, np.eye(k), atol=1e-9)
        np.testing.assert_allclose(P[a], _polar(A[a]), atol=1e-9)
    for a in (len(well) + 1, len(well) + 2):  # rank-deficient: the SVD's factor, as before
        np.testing.assert_array_equal(P[a], _polar(A[a]))
    # The part of the polar decomposition that is unique: A = P H with H = (A^T A)^(1/2).
    H = P[len(well) + 1].T @ rank
    np.testing.assert_allclose(P[len(well) + 1] @ H, rank, atol=1e-9)


def test_polar_factors_of_tall_matrices_are_the_thin_svd_ones():
    # The latent bases (k, m), m < k: orthonormal columns, the nearest such matrix.
    rng = np.random.default_rng(8)
    k, m = 20, 14
    well = rng.standard_normal((4, k, m))
    U, s, Vt = np.linalg.svd(rng.standard_normal((k, m)), full_matrices=False)
    s[-1] = 1e-7 * s[0]  # cond 1e7: the SVD path
    A = np.concatenate([well, [(U * s) @ Vt]])
    P = polar_factors(A)
    assert P.shape == A.shape
    for a in range(len(A)):
        Ua, _, Vta = np.linalg.svd(A[a], full_matrices=False)
        np.testing.assert_allclose(P[a], Ua @ Vta, atol=1e-9)
        np.testing.assert_allclose(P[a].T @ P[a], np.eye(m), atol=1e-9)


def test_canonicalisation_does_not_depend_on_the_basis_of_the_latent_space():
    # E is diagonalised in whatever basis the eigensolver returns: Y_i R gives the same Y_i U.
    rng = np.random.default_rng(9)
    n, k, m = 6, 10, 8
    Ys = [rng.standard_normal((k, m)) for _ in range(n)]
    evals = [np.sort(rng.random(k)) * 50 for _ in range(n)]
    R = ortho_group.rvs(m, random_state=3)
    a = canonicalize(Ys, evals)
    b = canonicalize([Y @ R for Y in Ys], evals)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_allclose(x, y, atol=1e-10)
    # The per-shape definition of E, diagonal in the result.
    E = sum(Y.T @ (lam[:, None] * Y) for Y, lam in zip(a, evals, strict=True))
    np.testing.assert_allclose(E, np.diag(np.diag(E)), atol=1e-9 * np.abs(E).max())


@pytest.mark.parametrize("chunk", [4, 1024])
def test_transports_are_polar_factors_carried_down_the_spanning_tree(monkeypatch, chunk):
    # T_v = polar(C_uv T_u) with T = I at each cluster's root, and T_v G_c(v) = the transport
    # from the root of the whole tree, whether the polar factors come in one chunk or in
    # chunks of 4 shapes (parents in the same chunk as their children and in earlier ones).
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    monkeypatch.setattr(latent_solver, "_POLAR_CHUNK", chunk)
    op = LatentOperator(fmaps, w, n, k, np.array([0, n]))
    M = TwoLevelPreconditioner(op, fmaps, w, coarse_max=5 * k, coarse_share=1.0)
    cluster, parent, order = tree_clusters(n, w, 6)  # the preconditioner's clusters
    np.testing.assert_array_equal(M.cluster, cluster)
    local, whole = np.empty((n, k, k)), np.empty((n, k, k))
    local[order[0]] = whole[order[0]] = np.eye(k)
    for v in order[1:]:
        u = parent[v]
        C = fmaps[(u, v)] if (u, v) in fmaps else fmaps[(v, u)].T
        whole[v] = _polar(C @ whole[u])
        local[v] = _polar(C @ local[u]) if cluster[u] == cluster[v] else np.eye(k)
    size = np.bincount(cluster)[cluster][:, None, None]
    np.testing.assert_allclose(M.T * np.sqrt(size), local, atol=1e-10)
    carried = np.matmul(M.T * np.sqrt(size), M._global[cluster])
    np.testing.assert_allclose(carried, whole, atol=1e-10)


def test_lobpcg_stops_at_a_cluster_that_the_cut_splits():
    # Eigenvalues 1..5, then 7 and 7 + 1e-9 straddling the cut at m = 6: the 6th vector is
    # any vector of that pair's plane, so the solver may stop before its residual is below
    # tol, with the 6th column in the plane and the first five converged.
    N, m, tol = 400, 6, 1e-6
    d = np.concatenate(
        [np.arange(1.0, m), [m + 1.0, m + 1.0 + 1e-9], np.linspace(9, 60, N - m - 1)]
    )
    Q = ortho_group.rvs(N, random_state=0)
    A = (Q * d) @ Q.T
    X0 = np.random.default_rng(0).standard_normal((N, m + 4))
    vals, X, _ = lobpcg_smallest(
        lambda Y: A @ Y, X0, m, lambda R: R, RowBlocks(np.array([0, N]), None), tol=tol
    )
    residual = np.linalg.norm(A @ X[:, :m] - X[:, :m] * vals[:m], axis=0)
    assert (residual[: m - 1] <= tol).all() and residual[m - 1] > tol
    np.testing.assert_allclose(vals[:m], d[:m], rtol=1e-9)
    plane = Q[:, m - 1 : m + 1]
    assert np.linalg.norm(plane.T @ X[:, m - 1]) > 1 - 1e-9


def test_lobpcg_converges_only_the_first_columns_asked_for():
    # Eigenvalues 1..5, then 6, 6.002, 6.004 next to the unwanted 6.006, 6.008, ...: without a
    # preconditioner the last three wanted columns converge slowly.  With converge = 5 the
    # solve stops when the first five are converged, earlier, and returns the other three
    # as they stand; converge outside [1, m] is refused.
    N, m, tol = 300, 8, 1e-6
    d = np.concatenate([np.arange(1.0, 6.0), 6 + 0.002 * np.arange(8), np.linspace(9, 40, N - 13)])
    Q = ortho_group.rvs(N, random_state=5)
    A = (Q * d) @ Q.T
    X0 = np.random.default_rng(2).standard_normal((N, m + 4))
    rows = RowBlocks(np.array([0, N]), None)

    def solve(converge):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # converge = m may run long
            return lobpcg_smallest(
                lambda Y: A @ Y, X0, m, lambda R: R, rows, tol=tol, converge=converge
            )

    vals, X, its = solve(5)
    _, _, its_all = solve(None)
    residual = np.linalg.norm(A @ X[:, :m] - X[:, :m] * vals[:m], axis=0)
    assert (residual[:5] <= tol).all() and (residual[5:] > tol).any()
    np.testing.assert_allclose(vals[:5], d[:5], rtol=1e-10)
    assert its < its_all
    for bad in (0, m + 1):
        with pytest.raises(ValueError, match="converge must be in"):
            solve(bad)


def test_lobpcg_converges_a_column_that_converged_residuals_point_at():
    # The start's first five columns are eigenvectors q_1..q_5 tilted towards q_7, each with
    # a residual of 0.8 tol along q_7: converged at once.  Their residuals sum to 1.8 tol in
    # the residual of the column converging to q_7, a part that directions orthogonal to
    # them cannot reduce: a solver that locked them out of the Rayleigh-Ritz problem (hard
    # locking, docs/benchmarks.md, session 17) ran 300 iterations and warned.  Kept in it,
    # every wanted residual ends below tol.
    N, m, tol = 300, 8, 1e-6
    d = np.concatenate([np.arange(1.0, 6.0), [7.0, 8.0, 9.0], np.linspace(12, 50, N - 8)])
    Q = ortho_group.rvs(N, random_state=3)
    A = (Q * d) @ Q.T
    eps = 0.8 * tol / (d[6] - d[:5])
    tilted = Q[:, :5] * np.cos(eps) + np.outer(Q[:, 6], np.sin(eps))
    X0 = np.hstack([tilted, np.random.default_rng(0).standard_normal((N, 7))])
    rows = RowBlocks(np.array([0, N]), None)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        vals, X, its = lobpcg_smallest(
            lambda Y: A @ Y, X0, m, lambda R: np.linalg.solve(A, R), rows, tol=tol
        )
    assert its < 50
    np.testing.assert_allclose(vals[:m], d[:m], rtol=1e-10)
    residual = np.linalg.norm(A @ X[:, :m] - X[:, :m] * vals[:m], axis=0)
    assert (residual <= tol).all()


def test_canonicalisation_diagonalises_E_and_cclb_truncates():
    Y, fmaps = consistent_network(k=10)
    n, k = len(Y), 10
    rng = np.random.default_rng(0)
    evals = [np.sort(rng.random(k)) * 50 for _ in range(n)]
    Ys = canonicalize(latent_bases(fmaps, dict.fromkeys(fmaps, 1.0), n, k), evals)
    E = sum(Yi.T @ (lam[:, None] * Yi) for Yi, lam in zip(Ys, evals, strict=True))
    off = E - np.diag(np.diag(E))
    assert np.abs(off).max() < 1e-8 * np.abs(E).max()
    assert np.all(np.diff(np.diag(E)) >= -1e-9)
    out = cclb(fmaps, dict.fromkeys(fmaps, 1.0), evals, k, fraction=0.9)
    assert out[0].shape == (10, 9)


def _noisy_network(n=8, k=10, noise=0.3, seed=7):
    Y, fmaps = consistent_network(n=n, k=k, seed=seed)
    rng = np.random.default_rng(seed)
    fmaps = {e: C + noise * rng.standard_normal(C.shape) for e, C in fmaps.items()}
    evals = [np.sort(rng.random(k)) * 50 for _ in range(n)]
    return fmaps, dict.fromkeys(fmaps, 1.0), evals


def test_consistent_truncation_spans_the_most_consistent_directions():
    # Reference: the m smallest eigenvectors of W by a dense solver of its own.
    n, k, m = 8, 10, 9
    fmaps, w, evals = _noisy_network(n, k)
    W = latent_block_matrix(fmaps, w, n, k)
    ref = np.linalg.eigh(W)[1][:, :m]
    out = np.vstack(cclb(fmaps, w, evals, k, fraction=0.9, truncation="consistent"))
    assert out.shape == (n * k, m)
    cosines = np.linalg.svd(ref.T @ out / np.sqrt(n), compute_uv=False)
    assert cosines.min() > 1 - 1e-9
    # ... canonicalised among themselves: E is diagonal with ascending entries.
    Ys = [out[i * k : (i + 1) * k] for i in range(n)]
    E = sum(Yi.T @ (lam[:, None] * Yi) for Yi, lam in zip(Ys, evals, strict=True))
    assert np.abs(E - np.diag(np.diag(E))).max() < 1e-8 * np.abs(E).max()
    assert np.all(np.diff(np.diag(E)) >= -1e-9)


def test_canonical_truncation_keeps_the_lowest_canonical_columns_of_all_k():
    n, k, m = 8, 10, 9
    fmaps, w, evals = _noisy_network(n, k)
    full = canonicalize(latent_bases(fmaps, w, n, k), evals)
    out = cclb(fmaps, w, evals, k, fraction=0.9, truncation="canonical")
    for a, b in zip(out, full, strict=True):
        np.testing.assert_allclose(a, b[:, :m], atol=1e-12)
    # On a noisy network the two readings keep different subspaces.
    W = latent_block_matrix(fmaps, w, n, k)
    ref = np.linalg.eigh(W)[1][:, :m]
    cosines = np.linalg.svd(ref.T @ np.vstack(out) / np.sqrt(n), compute_uv=False)
    assert cosines.min() < 0.999
    with pytest.raises(ValueError, match="truncation"):
        cclb(fmaps, w, evals, k, truncation="first")


@pytest.mark.parametrize("sparse", [False, True])
def test_block_matrix_matches_objective(sparse):
    _, fmaps = consistent_network(n=4, k=5, seed=1)
    fmaps[(0, 1)] = fmaps[(0, 1)] + 0.1
    rng = np.random.default_rng(2)
    w = {e: float(rng.random()) for e in fmaps}
    W = latent_block_matrix(fmaps, w, 4, 5, sparse=sparse)
    Yr = rng.standard_normal((20, 3))
    parts = [Yr[i * 5 : (i + 1) * 5] for i in range(4)]
    obj = sum(w[e] * np.linalg.norm(C @ parts[e[0]] - parts[e[1]]) ** 2 for e, C in fmaps.items())
    assert np.trace(Yr.T @ (W @ Yr)) == pytest.approx(obj, rel=1e-10)


def test_edges_outside_cycles_keep_a_neutral_weight():
    # Triangle 0-1-2 plus a pendant shape 3 linked only to 2: its edges are in no cycle.
    _, fm = consistent_network(n=4, k=6, seed=3)
    fm = {e: C for e, C in fm.items() if 3 not in e or {e[0], e[1]} == {2, 3}}
    fm[(0, 1)] = ortho_group.rvs(6, random_state=1)  # the one inconsistent edge
    w = voting_weights(fm, max_cycles_per_edge=None)
    assert w[(2, 3)] == pytest.approx(np.exp(-0.5)) and w[(3, 2)] == pytest.approx(np.exp(-0.5))
    assert w[(0, 1)] < 0.05
    # Most LP distances are 0 here: the consistent edges keep weight 1, nothing collapses.
    assert all(w[e] == pytest.approx(1.0) for e in ((1, 2), (2, 0), (2, 1)))


def test_orthonormalize_columns_is_the_nearest_orthonormal_matrix():
    rng = np.random.default_rng(4)
    Y = rng.standard_normal((12, 9))
    Q = orthonormalize_columns(Y)
    np.testing.assert_allclose(Q.T @ Q, np.eye(9), atol=1e-12)
    # Closer to Y than other orthonormal matrices: the QR factor and random rotations of Q.
    best = np.linalg.norm(Q - Y)
    assert best < np.linalg.norm(np.linalg.qr(Y)[0] - Y)
    for _ in range(20):
        R = np.linalg.qr(np.eye(9) + 0.1 * rng.standard_normal((9, 9)))[0]
        assert best <= np.linalg.norm(Q @ R - Y) + 1e-12
    # Equivariant under a common rotation of the columns, and the identity on Q itself.
    R = np.linalg.qr(rng.standard_normal((9, 9)))[0]
    np.testing.assert_allclose(orthonormalize_columns(Y @ R), Q @ R, atol=1e-12)
    np.testing.assert_allclose(orthonormalize_columns(Q), Q, atol=1e-12)


def test_polar_factors_on_threads_are_the_per_shape_ones_in_order():
    # CZO-iso orthonormalises the latent bases with run_tasks over a thread pool.
    rng = np.random.default_rng(5)
    Ys = [rng.standard_normal((12, m)) for m in (9, 9, 12, 3, 9, 7, 9)]
    one = [orthonormalize_columns(Y) for Y in Ys]
    with ThreadPoolExecutor(3) as three, ThreadPoolExecutor(10) as ten:
        for executor in (None, three, ten):
            got = run_tasks(orthonormalize_columns, Ys, executor)
            assert len(got) == len(Ys)
            for a, b in zip(got, one, strict=True):
                np.testing.assert_array_equal(a, b)


def test_row_block_products_in_place_match_numpy(monkeypatch):
    # Chunks of 3 rows inside blocks of 7 and 6 rows: every chunk boundary is crossed.
    monkeypatch.setattr(RowBlocks, "CHUNK_ROWS", 3)
    rng = np.random.default_rng(0)
    with ThreadPoolExecutor(2) as pool:
        rows = RowBlocks(np.array([0, 7, 13]), pool)
        A = rng.standard_normal((13, 9))
        C = rng.standard_normal((5, 4))
        S = A.copy()
        rows.transform(S, C)  # S[:, :4] = S[:, :5] C, the other columns untouched
        np.testing.assert_allclose(S[:, :4], A[:, :5] @ C, rtol=1e-13)
        np.testing.assert_array_equal(S[:, 4:], A[:, 4:])
        Q = np.linalg.qr(rng.standard_normal((13, 3)))[0]
        H = A[:, :6].copy()
        rows.project_out(H, Q)
        np.testing.assert_allclose(H, A[:, :6] - Q @ (Q.T @ A[:, :6]), atol=1e-13)
        out = np.zeros((13, 8))
        B = rows.orthonormalize(A[:, :5], out=out[:, 2:])  # into a view of a wider array
        np.testing.assert_allclose(B.T @ B, np.eye(5), atol=1e-12)
        np.testing.assert_array_equal(out[:, 2:7], B)
        assert np.linalg.matrix_rank(np.hstack([B, A[:, :5]])) == 5  # same column space


def test_float32_blocks_give_the_dense_eigenvectors_to_float32_accuracy():
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    W = latent_block_matrix(fmaps, w, n, k)
    X = np.random.default_rng(2).standard_normal((n * k, 4))
    op = LatentOperator(fmaps, w, n, k, np.array([0, n]), dtype=np.float32)
    assert op.blocks.dtype == np.float32 and op.diag.dtype == np.float32
    WX = op(X)
    assert WX.dtype == np.float64
    err = np.abs(WX - W @ X).max() / (np.abs(W).max() * np.abs(X).max())
    assert 0 < err < 1e-5  # float32 arithmetic: not exact, within its precision
    vals, vecs = np.linalg.eigh(W)
    sol = latent_eigenvectors(fmaps, w, n, k, 9, dense_max=0, tol=1e-5, dtype=np.float32)
    np.testing.assert_allclose(sol.values[:9], vals[:9], rtol=1e-4)
    X9 = sol.vectors.reshape(n * k, -1)[:, :9]
    assert sol.vectors.dtype == np.float64
    assert np.linalg.svd(vecs[:, :9].T @ X9, compute_uv=False).min() > 1 - 1e-6


def test_float32_solver_on_a_network_narrower_than_its_block():
    # n k = 36 rows, p = 20 columns: [X | P | H] has 60 columns, so most new directions are
    # dependent up to float32 rounding and must be dropped, not orthonormalised.
    n, k = 3, 12
    fmaps, _ = noisy_network(n, k)  # a ring of 3 with noisy maps both ways
    assert len(fmaps) == 6
    w = {e: 1.0 for e in fmaps}
    vals, vecs = np.linalg.eigh(latent_block_matrix(fmaps, w, n, k))
    sol = latent_eigenvectors(fmaps, w, n, k, dense_max=0, tol=1e-5, dtype=np.float32)
    np.testing.assert_allclose(sol.values[:k], vals[:k], rtol=1e-4, atol=1e-5)
    X = sol.vectors.reshape(n * k, -1)[:, :k]
    np.testing.assert_allclose(X.T @ X, np.eye(k), atol=1e-5)
    assert np.linalg.svd(vecs[:, :k].T @ X, compute_uv=False).min() > 1 - 1e-5


def test_iterative_solver_with_a_shape_that_every_edge_weighs_zero():
    # Voting can weigh every edge of a bad shape ~0 (1e-42): its diagonal block is ~0 (0 in
    # float32), its inverse must stay finite and the Ritz vectors orthonormal.
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    w = {e: (1e-42 if 5 in e else x) for e, x in w.items()}
    vals = np.linalg.eigvalsh(latent_block_matrix(fmaps, w, n, k))
    assert vals[k - 1] < 1e-12 < 0.5 < vals[k]  # shape 5 alone gives k zero eigenvalues
    for dtype, tol in ((np.float64, 1e-8), (np.float32, 1e-4)):
        sol = latent_eigenvectors(fmaps, w, n, k, k + 3, dense_max=0, tol=tol, dtype=dtype)
        X = sol.vectors.reshape(n * k, -1)
        np.testing.assert_allclose(X.T @ X, np.eye(X.shape[1]), atol=1e-4)
        np.testing.assert_allclose(sol.values[: k + 3], vals[: k + 3], atol=1e-3)


def test_float32_preconditioner_and_gram_keep_float32_data_and_float64_sums():
    n, k = 30, 12
    fmaps, w = noisy_network(n, k)
    op32 = LatentOperator(fmaps, w, n, k, np.array([0, 13, n]), dtype=np.float32)
    op64 = LatentOperator(fmaps, w, n, k, np.array([0, 13, n]))
    R = np.random.default_rng(4).standard_normal((n * k, 6))
    M32 = TwoLevelPreconditioner(op32, fmaps, w, coarse_max=5 * k, coarse_share=1.0)
    M64 = TwoLevelPreconditioner(op64, fmaps, w, coarse_max=5 * k, coarse_share=1.0)
    assert M32.dinv.dtype == np.float32
    Z32 = M32(R.astype(np.float32))
    assert Z32.dtype == np.float32
    Z64 = M64(R)
    assert 0 < np.abs(Z32 - Z64).max() < 1e-5 * np.abs(Z64).max()
    # Gram of float32 blocks: float64 result, summed by chunks (here 4 of them).
    rows = RowBlocks(np.array([0, 9000, 20000]), None)
    rows.CHUNK_ROWS = 4096
    A = np.random.default_rng(5).random((20000, 3)).astype(np.float32)
    G = rows.gram(A, A)
    exact = A.astype(np.float64).T @ A.astype(np.float64)
    assert G.dtype == np.float64
    np.testing.assert_allclose(G, exact, rtol=1e-6)
