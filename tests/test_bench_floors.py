"""The compute-floor model of ``bench/profile_czo.py`` (``make bench-peers``'s stage profile)."""

import importlib.util
from pathlib import Path

import pytest

_PATH = Path(__file__).resolve().parents[1] / "bench" / "profile_czo.py"
_spec = importlib.util.spec_from_file_location("profile_czo", _PATH)
profile_czo = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(profile_czo)


def test_stage_work_counts_a_two_shape_schedule_by_hand():
    # Two shapes of 10 and 20 vertices, 5 samples, k 10 -> 20, dense first and last encodes.
    work = profile_czo.stage_work([10, 20], 5, [(0, 1), (1, 0)], [(0, 1)], [10, 20], 0)
    assert set(work) == set(profile_czo.STAGES)
    # k = 10 from the given map T_01 (2 N_0 k^2), k = 20 from dense maps both ways.
    assert work["encode (dense)"] == (2 * 10 * 100 + 2 * 10 * 400 + 2 * 20 * 400, 8 * (100 + 600))
    # The dimension before the last is on every vertex (m = 9): embeddings and one pair.
    assert work["encode (samples)"] == work["p2p (samples)"] == (0.0, 0.0)
    assert work["p2p (every vertex)"] == (
        2 * 10 * 10 * 9 + 2 * 20 * 10 * 9 + 2 * 10 * 20 * 9,
        8 * 30 * 9,
    )
    # Output map of the given edge from m = 18 latent functions, plus the embeddings.
    assert work["dense maps"] == (
        2 * 10 * 20 * 18 + 2 * 20 * 20 * 18 + 2 * 10 * 20 * 19,
        8 * 30 * 18,
    )
    assert work["voting"] == (0.0, 0.0)
    # Both directions of the pair given: one score matrix serves both output maps.
    both = profile_czo.stage_work([10, 20], 5, [(0, 1), (1, 0)], [(0, 1), (1, 0)], [10, 20], 0)
    assert both["dense maps"] == work["dense maps"]


def test_stage_floors_take_the_slower_of_arithmetic_and_memory():
    floors = profile_czo.stage_floors(
        {"gemm": (100.0, 10.0), "copy": (1.0, 50.0)}, peak_flops=10.0, bandwidth=5.0
    )
    assert floors == {"gemm": 10.0, "copy": 10.0}
    with pytest.raises(ValueError, match="positive"):
        profile_czo.stage_floors({}, bandwidth=0.0)


def test_stage_of_splits_encode_and_p2p_by_where_they_run():
    # 17 dimensions (20 -> 100 step 5) and 3 final iterations: dense encodes at the first and
    # at every k = 100, the dense nearest neighbours before each of those.
    ks = list(range(20, 101, 5)) + [100] * 3
    assert profile_czo.first_dense(ks) == 16 and profile_czo.first_dense(ks, False) == 20
    names = [profile_czo.stage_of(s, t, ks) for s in ("encode", "p2p") for t in (0, 1, 15, 16, 19)]
    assert (
        names
        == ["encode (dense)", "encode (samples)", "encode (samples)"]
        + ["encode (dense)"] * 2
        + ["p2p (samples)", "p2p (samples)"]
        + ["p2p (every vertex)"] * 3
    )
    assert profile_czo.stage_of("cclb", 3, ks) == "cclb"
    assert profile_czo.stage_of("encode", 16, ks, dense_last=False) == "encode (samples)"


def test_stage_work_of_select_repeats_the_sample_iterations_once():
    # k 10 -> 20 -> 20 (one final iteration): the comparison after k = 10, whose second
    # reading repeats its encoding, voting and latent step, plus both readings' sample maps.
    args = ([10, 20], 5, [(0, 1), (1, 0)], [(0, 1)], [10, 20, 20], 0)
    plain = profile_czo.stage_work(*args)
    both = profile_czo.stage_work(*args, select=True)
    assert plain["select"] == (0.0, 0.0)
    for stage in set(profile_czo.STAGES) - {"select"}:
        assert both[stage] == plain[stage]
    k, m, s = 10, 9, 5.0
    sample_maps = 2 * (2 * 2 * s * k * m + 2 * s * s * m)
    cclb = 2 * 2.0 * k**3 + 4 / 3 * 20**3 + 2.0 * 400 * m + 2 * 4.0 * k * m * m + 9.0 * m**3
    cclb += 2 * (8.0 * k * m * m + 20.0 * m**3)
    assert both["select"][0] == pytest.approx(2 * 10 * 100 + cclb + sample_maps)
