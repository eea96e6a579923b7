"""Eq. (1) on the samples from one factorisation per shape (czo.sync.encode)."""

import numpy as np
import pytest

from czo.errors import MeshError
from czo.maps.convert import pinv_lstsq
from czo.sync.encode import (
    SampledBasis,
    basis_pinv,
    embed,
    embed_samples,
    encode_edge,
    encode_on_samples,
    factor_pinv,
    factor_solve,
    sample_factor,
)

N, K, S = 500, 30, 120


def _basis(seed: int, blind_column: int | None = None) -> SampledBasis:
    rng = np.random.default_rng(seed)
    evecs = rng.standard_normal((N, K))
    samples = np.sort(rng.choice(N, S, replace=False))
    if blind_column is not None:
        evecs[samples, blind_column] = 0.0  # an eigenfunction that no sample sees
    return SampledBasis(f"shape_{seed}", evecs, np.full(N, 1.0 / N), samples)


def test_factor_pinv_equals_lstsq_pinv_at_every_k():
    data = _basis(0)
    factor = sample_factor(data)
    assert factor.q is not None
    np.testing.assert_array_equal(factor.rows, data.evecs[data.samples])
    # Q has orthonormal columns and Q R = A.
    np.testing.assert_allclose(factor.q.T @ factor.q, np.eye(K), rtol=0, atol=1e-13)
    np.testing.assert_allclose(
        factor.q @ np.linalg.inv(factor.r_inv), factor.rows, rtol=0, atol=1e-12
    )
    for k in (1, 2, 7, 19, K):
        expected = pinv_lstsq(data.evecs[data.samples, :k])
        got = factor_pinv(factor, k)
        assert got.shape == (k, S)
        np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        np.testing.assert_allclose(got, basis_pinv(data, k), rtol=0, atol=1e-12)
        # The least-squares inverse: identity on the sampled basis.
        np.testing.assert_allclose(got @ factor.rows[:, :k], np.eye(k), rtol=0, atol=1e-12)


def test_factor_solve_is_the_least_squares_solution_at_every_k():
    rng = np.random.default_rng(4)
    rhs = rng.standard_normal((S, 9))
    for blind in (None, K - 1):  # the Q R path, and the refactorising one below K
        data = _basis(0, blind_column=blind)
        factor = sample_factor(data)
        for k in (1, 7, K - 1):
            expected = np.linalg.lstsq(data.evecs[data.samples, :k], rhs, rcond=None)[0]
            np.testing.assert_allclose(factor_solve(factor, k, rhs), expected, rtol=0, atol=1e-11)


def test_a_basis_the_samples_do_not_determine_fails_at_the_same_k():
    data = _basis(1, blind_column=K - 1)
    factor = sample_factor(data)
    assert factor.q is None and factor.r_inv is None
    # The first K - 1 functions are still determined: the same pseudo-inverse as before.
    np.testing.assert_allclose(
        factor_pinv(factor, K - 1), basis_pinv(data, K - 1), rtol=0, atol=1e-12
    )
    with pytest.raises(MeshError, match=r"shape 'shape_1'.*condition number .* > 100") as new:
        factor_pinv(factor, K)
    with pytest.raises(MeshError) as old:
        basis_pinv(data, K)
    assert str(new.value) == str(old.value)


def test_encoding_and_embedding_on_samples_match_the_vertex_forms():
    src, dst = _basis(2), _basis(3)
    fs, fd = sample_factor(src), sample_factor(dst)
    rng = np.random.default_rng(4)
    images = rng.integers(0, S, S)  # sample of dst for each sample of src
    for k in (5, K):
        pinv = factor_pinv(fs, k)
        np.testing.assert_allclose(
            encode_on_samples(pinv, fd, images, k),
            encode_edge(pinv, dst, dst.samples[images], k),
            rtol=0,
            atol=1e-13,
        )
        Y = rng.standard_normal((k, k - 1))
        np.testing.assert_allclose(embed_samples(fs, Y), embed(src, Y), rtol=0, atol=1e-13)
