"""Sinkhorn-balanced soft maps between samples (czo.maps.soft) and their encoding."""

import numpy as np
import pytest
import scipy.sparse as sp

from czo.maps.knn import mutual_nearest_neighbors
from czo.maps.soft import CUTOFF, sinkhorn_soft_maps
from czo.sync.encode import SampledBasis, encode_on_samples, factor_pinv, sample_factor


def _grid(n_side: int, seed: int, jitter: float) -> np.ndarray:
    """Points of a jittered square grid in the plane, lifted to 6 smooth coordinates."""
    rng = np.random.default_rng(seed)
    u, v = np.meshgrid(np.linspace(0, 1, n_side), np.linspace(0, 1, n_side))
    p = np.stack([u.ravel(), v.ravel()], axis=1) + jitter * rng.standard_normal((n_side**2, 2))
    return np.hstack([p, np.sin(p), np.cos(2 * p)])


def test_a_permuted_copy_gives_the_permutation_both_ways():
    a = _grid(15, 0, 0.01)
    perm = np.random.default_rng(1).permutation(len(a))
    p_ab, p_ba = sinkhorn_soft_maps(a, a[perm])
    inverse = np.argsort(perm)
    np.testing.assert_array_equal(p_ab.toarray(), np.eye(len(a))[inverse])
    np.testing.assert_array_equal(p_ba.toarray(), np.eye(len(a))[perm])


def test_rows_are_distributions_on_near_samples_and_narrow_kernels_are_the_nearest_maps():
    a, b = _grid(20, 2, 0.01), _grid(20, 3, 0.01)
    p_ab, p_ba = sinkhorn_soft_maps(a, b)
    for p, n_rows, n_cols in ((p_ab, len(a), len(b)), (p_ba, len(b), len(a))):
        assert sp.issparse(p) and p.shape == (n_rows, n_cols)
        assert (p.data >= 0).all()
        np.testing.assert_allclose(np.asarray(p.sum(axis=1)).ravel(), 1.0, rtol=0, atol=1e-12)
    # Soft: some rows spread, each over a few samples (of 400), near its nearest.
    counts = np.diff(p_ab.indptr)
    assert counts.max() > 1 and np.median(counts) <= 20
    d2 = ((a[:, None, :] - b[None, :, :]) ** 2).sum(-1)
    best = d2.min(axis=1)
    eps = 0.2 * np.median(best)
    rows, cols = p_ab.nonzero()
    far = d2[rows, cols] - best[rows] > CUTOFF * eps
    assert (
        not far.any()
        or (d2[rows[far], cols[far]] <= d2.min(axis=0)[cols[far]] + CUTOFF * eps).all()
    )
    # A narrow kernel is the hard map of Eq. (5) from S_a.  The map back comes from the
    # same plan: a sample of S_b spreads over the samples of S_a that map to it, and one
    # that none maps to takes its nearest.
    nn_ab, nn_ba = mutual_nearest_neighbors(a, b, dtype=np.float64)
    q_ab, q_ba = sinkhorn_soft_maps(a, b, eps_scale=1e-6)
    np.testing.assert_array_equal(np.asarray(q_ab.argmax(axis=1)).ravel(), nn_ab)
    for j in range(len(b)):
        onto = np.flatnonzero(nn_ab == j)
        support = q_ba[j].indices
        if onto.size:
            assert np.isin(support, onto).all()
        else:
            np.testing.assert_array_equal(support, [nn_ba[j]])


def test_sinkhorn_scalings_even_out_the_mass_each_target_sample_receives():
    # Targets crowded on one side of the sources: nearest maps pile onto the edge ones.
    a = _grid(20, 4, 0.0)
    b = a.copy()
    b[:, :2] = 0.6 * b[:, :2] + 0.2
    b[:, 2:] = np.hstack([np.sin(b[:, :2]), np.cos(2 * b[:, :2])])
    plain, _ = sinkhorn_soft_maps(a, b, eps_scale=1.0, n_scalings=0)
    balanced, _ = sinkhorn_soft_maps(a, b, eps_scale=1.0, n_scalings=10)
    spread = [np.asarray(p.sum(axis=0)).ravel().std() for p in (plain, balanced)]
    assert spread[1] < 0.5 * spread[0]


def test_a_sample_far_from_all_others_keeps_a_hard_image():
    a, b = _grid(10, 5, 0.01), _grid(10, 6, 0.01)
    b[0] += 1e3  # its kernel weights underflow to zero
    _, p_ba = sinkhorn_soft_maps(a, b)
    np.testing.assert_allclose(np.asarray(p_ba.sum(axis=1)).ravel(), 1.0, rtol=0, atol=1e-12)
    d2 = ((b[0] - a) ** 2).sum(axis=1)
    assert p_ba[0].nnz == 1 and p_ba[0].indices[0] == d2.argmin()


def test_bad_input_is_refused():
    a = _grid(5, 7, 0.0)
    with pytest.raises(ValueError, match="do not match"):
        sinkhorn_soft_maps(a, a[:, :3])
    with pytest.raises(ValueError, match="no samples"):
        sinkhorn_soft_maps(a[:0], a)
    bad = a.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="finite"):
        sinkhorn_soft_maps(a, bad)
    for eps in (0, -1.0, np.inf, "0.2"):
        with pytest.raises(ValueError, match="eps_scale"):
            sinkhorn_soft_maps(a, a, eps_scale=eps)
    for n in (-1, 2.5, True):
        with pytest.raises(ValueError, match="n_scalings"):
            sinkhorn_soft_maps(a, a, n_scalings=n)


def _basis(seed: int, n: int = 300, k: int = 12, s: int = 80) -> SampledBasis:
    rng = np.random.default_rng(seed)
    samples = np.sort(rng.choice(n, s, replace=False))
    return SampledBasis(f"shape_{seed}", rng.standard_normal((n, k)), np.full(n, 1 / n), samples)


def test_encoding_a_soft_map_averages_the_images_and_a_hard_one_is_unchanged():
    src, dst = _basis(8), _basis(9)
    fs, fd = sample_factor(src), sample_factor(dst)
    rng = np.random.default_rng(10)
    s = len(src.samples)
    first, second = rng.integers(0, s, s), rng.integers(0, s, s)
    k = 10
    pinv = factor_pinv(fs, k)
    one_hot = sp.csr_matrix((np.ones(s), (np.arange(s), first)), shape=(s, s))
    np.testing.assert_allclose(
        encode_on_samples(pinv, fd, one_hot, k),
        encode_on_samples(pinv, fd, first, k),
        rtol=0,
        atol=1e-13,
    )
    half = 0.5 * one_hot + 0.5 * sp.csr_matrix((np.ones(s), (np.arange(s), second)), shape=(s, s))
    np.testing.assert_allclose(
        encode_on_samples(pinv, fd, half.tocsr(), k),
        0.5 * (encode_on_samples(pinv, fd, first, k) + encode_on_samples(pinv, fd, second, k)),
        rtol=0,
        atol=1e-13,
    )
    with pytest.raises(ValueError, match="soft map of shape"):
        encode_on_samples(pinv, fd, one_hot[:, :-1], k)
