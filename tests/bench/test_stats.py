"""Tests of app/bench/stats.py against published and hand-computed values."""

from __future__ import annotations

import math

import pytest

from app.bench.stats import (
    Z95,
    calibration_bins,
    expected_calibration_error,
    paired_comparison,
    roc_auc,
    sign_test_p,
    wilson_interval,
)


@pytest.mark.parametrize(
    ("k", "n", "lo", "hi"),
    [
        # Newcombe (1998), Stat. Med. 17:857, Table I, method 3 (Wilson score, no correction)
        (81, 263, 0.2553, 0.3662),
        (15, 148, 0.0624, 0.1605),
        (0, 20, 0.0, 0.1611),
        (1, 29, 0.0061, 0.1718),
        # symmetric about 1/2; an all-success sample reaches 1
        (5, 10, 0.2366, 0.7634),
        (29, 29, 0.8830, 1.0),
    ],
)
def test_wilson_interval_known_values(k: int, n: int, lo: float, hi: float) -> None:
    got = wilson_interval(k, n)
    assert got == pytest.approx((lo, hi), abs=1e-4)


def test_wilson_interval_edges() -> None:
    assert Z95 == pytest.approx(1.959964, abs=1e-6)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    lo, hi = wilson_interval(3, 7)
    assert 0.0 < lo < 3 / 7 < hi < 1.0
    # narrower with more data at the same rate
    assert wilson_interval(30, 70)[1] - wilson_interval(30, 70)[0] < hi - lo
    with pytest.raises(ValueError):
        wilson_interval(5, 4)


@pytest.mark.parametrize(
    ("wins", "losses", "p"),
    [
        (9, 1, 22 / 1024),  # 2 * (1 + 10) / 2^10
        (1, 9, 22 / 1024),
        (10, 0, 2 / 1024),
        (7, 3, 0.34375),  # 2 * (1 + 10 + 45 + 120) / 1024
        (12, 5, 0.143463134765625),
        (3, 3, 1.0),
        (0, 0, 1.0),
        (1, 0, 1.0),
        (6, 0, 0.03125),
    ],
)
def test_sign_test_known_values(wins: int, losses: int, p: float) -> None:
    assert sign_test_p(wins, losses) == pytest.approx(p, rel=1e-12)


def test_sign_test_agrees_with_the_binomial_test() -> None:
    from scipy.stats import binomtest

    for w, lo in [(30, 18), (2, 11), (50, 50), (0, 7)]:
        assert sign_test_p(w, lo) == pytest.approx(binomtest(w, w + lo, 0.5).pvalue, rel=1e-9)


def test_paired_comparison_counts_the_same_scenes_and_leaves_ties_out() -> None:
    joint = {"a": True, "b": True, "c": False, "d": True, "e": False, "only-joint": True}
    seq = {"a": False, "b": True, "c": True, "d": False, "e": False, "only-seq": False}
    c = paired_comparison(joint, seq)
    assert (c.wins, c.losses, c.ties) == (2, 1, 2)
    assert c.p_value == pytest.approx(sign_test_p(2, 1)) and c.p_value == 1.0


def test_roc_auc_known_values() -> None:
    # pairs (pos, neg): (0.35 > 0.1), (0.35 < 0.4), (0.8 > 0.1), (0.8 > 0.4): 3 of 4
    assert roc_auc([0.1, 0.4, 0.35, 0.8], [False, False, True, True]) == pytest.approx(0.75)
    assert roc_auc([0.1, 0.2, 0.8, 0.9], [0, 0, 1, 1]) == 1.0
    assert roc_auc([0.9, 0.8, 0.2, 0.1], [0, 0, 1, 1]) == 0.0
    assert roc_auc([0.5, 0.5, 0.5], [0, 1, 1]) == 0.5  # ties count one half
    assert roc_auc([0.3, 0.6], [1, 1]) is None and roc_auc([], []) is None


def test_calibration_bins_and_ece() -> None:
    scores = [0.05, 0.15, 0.15, 0.95, 0.95, 0.95, 0.95, 1.0]
    labels = [False, False, True, True, True, True, False, True]
    bins = calibration_bins(scores, labels, n_bins=10)
    assert len(bins) == 10 and sum(b.n for b in bins) == 8
    assert (bins[0].n, bins[1].n, bins[9].n) == (1, 2, 5)  # 1.0 falls in the last bin
    assert bins[1].mean_predicted == pytest.approx(0.15) and bins[1].observed_rate == 0.5
    assert bins[9].mean_predicted == pytest.approx(0.96) and bins[9].observed_rate == 0.8
    assert bins[5].n == 0 and bins[5].mean_predicted is None
    ece = (1 * 0.05 + 2 * 0.35 + 5 * 0.16) / 8
    assert expected_calibration_error(bins) == pytest.approx(ece)
    # a calibrated predictor: every bin's rate equals its prediction
    perfect = calibration_bins([0.25] * 4 + [0.75] * 4, [1, 0, 0, 0, 1, 1, 1, 0])
    assert expected_calibration_error(perfect) == pytest.approx(0.0)
    assert expected_calibration_error(calibration_bins([], [])) is None
    assert math.isclose(sum(b.hi - b.lo for b in bins), 1.0)
