"""Benchmark statistics against values computed by hand."""

import math

import pytest

from stack.experiments.stats import mcnemar_exact, mcnemar_p, mean_time_with_failures, sct, wilson_interval


def test_wilson_interval_by_hand():
    # 8 of 20: p = 0.4, z² = 3.8415; centre = (0.4 + 3.8415/40) / (1 + 3.8415/20) = 0.41611
    # half = z/(1.19207)·sqrt(0.012 + 3.8415/1600) = 1.64418 · 0.120002 = 0.19731
    low, high = wilson_interval(8, 20)
    assert low == pytest.approx(0.2188, abs=1e-4)
    assert high == pytest.approx(0.6134, abs=1e-4)


def test_wilson_interval_at_the_bounds():
    low, high = wilson_interval(0, 10)  # centre = half = (z²/20)/(1 + z²/10)
    assert low == 0.0
    assert high == pytest.approx(3.8415 / 10 / (1 + 3.8415 / 10), abs=1e-4)  # 0.2775
    low, high = wilson_interval(10, 10)
    assert high == pytest.approx(1.0) and low == pytest.approx(1 - 0.2775, abs=1e-4)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes <= trials"):
        wilson_interval(5, 4)


def test_exact_mcnemar_by_hand():
    # b = 1, c = 6: p = 2·(C(7,0) + C(7,1)) / 2^7 = 2·8/128 = 0.125
    assert mcnemar_p(1, 6) == pytest.approx(0.125)
    assert mcnemar_p(6, 1) == pytest.approx(0.125)
    # b = 0, c = 10: p = 2 / 1024
    assert mcnemar_p(0, 10) == pytest.approx(2 / 1024)
    # equal discordant counts: the two tails overlap, p is capped at 1
    assert mcnemar_p(3, 3) == 1.0
    assert mcnemar_p(0, 0) == 1.0


def test_mcnemar_counts_only_discordant_pairs():
    a = [True, True, False, False, True, False, False, False, False]
    b = [True, False, True, True, True, True, True, True, False]
    result = mcnemar_exact(a, b)
    assert (result["a_only"], result["b_only"]) == (1, 5)
    assert result["p"] == pytest.approx(2 * (1 + 6) / 64)
    with pytest.raises(ValueError, match="equal lengths"):
        mcnemar_exact([True], [True, False])


def test_sct_and_mean_time_with_failures():
    assert sct(True, 20.0, 10.0) == pytest.approx(0.5)
    assert sct(True, 8.0, 10.0) == 1.0  # faster than the reference: capped at 1
    assert sct(False, None, 10.0) == 0.0
    with pytest.raises(ValueError):
        sct(True, None, 10.0)
    assert mean_time_with_failures([True, False, True], [10.0, None, 20.0], 40.0) == pytest.approx(70 / 3)
    assert math.isclose(mean_time_with_failures([False], [12.0], 40.0), 40.0)


def test_paired_time_ratio_against_hand_computed_cases():
    from stack.experiments.stats import paired_time_ratio

    # every pair halves: each bootstrap resample has ratio 0.5; sign flips of d = (−10, −20) give |mean| 15 or 5
    half = paired_time_ratio([10.0, 20.0], [20.0, 40.0])
    assert half["ratio"] == 0.5 and half["ci95"] == [0.5, 0.5] and half["pairs"] == 2
    assert half["p"] == pytest.approx(0.5, abs=0.02)  # P(|mean of flipped d| ≥ 15) = 2/4
    same = paired_time_ratio([12.0, 40.0, 7.5], [12.0, 40.0, 7.5])
    assert same["ratio"] == 1.0 and same["p"] == 1.0
    many = paired_time_ratio([5.0] * 100, [10.0] * 100)
    assert many["p"] < 0.001 and many["ci95"] == [0.5, 0.5]
    with pytest.raises(ValueError, match="equal 1-D lengths"):
        paired_time_ratio([1.0], [1.0, 2.0])
