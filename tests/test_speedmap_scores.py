"""Forecast scores (stack/speedmap/scores.py) against hand computations and numerical integrals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from stack.speedmap import scores

EDGES2 = np.array([0.0, 1.0, 2.0])


def test_nll_is_minus_log_of_the_bin_holding_the_speed() -> None:
    pmf = np.array([[0.2, 0.8], [0.2, 0.8], [0.2, 0.8]])
    got = scores.nll(pmf, np.array([1.5, 0.3, 7.0]), EDGES2)  # 7 m/s clamps to the last bin
    np.testing.assert_allclose(got, [-math.log(0.8), -math.log(0.2), -math.log(0.8)])


def test_crps_by_hand() -> None:
    # all mass uniform on [0, 1], y = 0.5: ∫0^.5 x² + ∫.5^1 (1−x)² = 2 · 0.125/3
    # uniform on [0, 2], y = 1.5: ∫0^1.5 (x/2)² + ∫1.5^2 (1 − x/2)² = 1.5³/12 + 2 · 0.25³/3
    pmf = np.array([[1.0, 0.0], [0.5, 0.5]])
    got = scores.crps(pmf, np.array([0.5, 1.5]), EDGES2)
    np.testing.assert_allclose(got, [0.25 / 3, 1.5**3 / 12 + 2 * 0.25**3 / 3], rtol=1e-12)


def test_crps_matches_a_numerical_integral() -> None:
    rng = np.random.default_rng(3)
    edges = np.linspace(0.0, 5.0, 11)
    pmf = rng.dirichlet(np.ones(10), size=6)
    y = np.array([0.0, 0.3, 2.5, 2.77, 4.99, 5.0])
    x = np.linspace(0.0, 5.0, 200_001)
    cdf_at_edges = np.concatenate([np.zeros((6, 1)), np.cumsum(pmf, axis=1)], axis=1)
    for i in range(6):
        f = np.interp(x, edges, cdf_at_edges[i])
        integrand = (f - (x >= y[i])) ** 2
        want = float(np.sum((integrand[1:] + integrand[:-1]) * np.diff(x)) / 2)
        assert scores.crps(pmf[i : i + 1], y[i : i + 1], edges)[0] == pytest.approx(
            want, abs=5e-5
        )  # the step at y costs the trapezoid dx/2


def test_pit_of_one_sample_and_of_a_calibrated_pair() -> None:
    pmf = np.array([[0.5, 0.5]])
    # one sample in bin 0: its PIT is uniform on [0, 0.5] → F̄(u) = min(2u, 1); KS = 0.5 at u = 0.5
    cdf = scores.pit_cdf(pmf, np.array([0.4]), EDGES2)
    np.testing.assert_allclose(cdf, np.minimum(2 * scores.PIT_GRID, 1.0))
    assert scores.ks_distance(cdf) == pytest.approx(0.5)
    np.testing.assert_allclose(scores.pit_histogram(cdf), [0.2] * 5 + [0.0] * 5, atol=1e-12)
    # one sample in each bin: F̄(u) = u exactly
    both = scores.pit_cdf(np.repeat(pmf, 2, 0), np.array([0.4, 1.2]), EDGES2)
    assert scores.ks_distance(both) == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(scores.reliability(both, (0.1, 0.5)), [0.1, 0.5])
    # weights: the bin-1 sample weighs 3 → F̄(0.5) = 1/4
    weighted = scores.pit_cdf(np.repeat(pmf, 2, 0), np.array([0.4, 1.2]), EDGES2, np.array([1.0, 3.0]))
    assert np.interp(0.5, scores.PIT_GRID, weighted) == pytest.approx(0.25)


def test_pit_of_samples_drawn_from_the_forecast_is_uniform() -> None:
    rng = np.random.default_rng(0)
    edges = np.linspace(0.0, 5.0, 11)
    pmf = rng.dirichlet(np.ones(10), size=20_000)
    bins = (rng.random((20_000, 1)) > np.cumsum(pmf, 1)).sum(1)
    y = edges[bins] + rng.random(20_000) * 0.5
    assert scores.ks_distance(scores.pit_cdf(pmf, y, edges)) < 0.02
    # a forecast shifted one bin too fast is not: its PIT piles up low
    fast = np.roll(pmf, 1, axis=1)
    assert scores.ks_distance(scores.pit_cdf(fast, y, edges)) > 0.05


def test_empirical_mean_and_cvar_per_group() -> None:
    values = np.array([4.0, 1.0, 3.0, 2.0, 10.0, 20.0])
    group = np.array([0, 0, 0, 0, 1, 1])
    w = np.ones(6)
    np.testing.assert_allclose(scores.group_mean(values, group, w, 3)[:2], [2.5, 15.0])
    assert np.isnan(scores.group_mean(values, group, w, 3)[2])
    # α = 0.25 of group 0 is the lowest sample; α = 0.375 takes 1 and half of 2: (1 + 0.5·2) / 1.5
    np.testing.assert_allclose(scores.group_cvar(values, group, w, 2, 0.25), [1.0, 10.0])
    np.testing.assert_allclose(scores.group_cvar(values, group, w, 2, 0.375)[0], 4.0 / 3.0)
    # weights: sample 1.0 weighs 0 → the lowest quarter of group 0 (weight 3) is 0.75 of the 2.0
    w0 = np.array([1.0, 0.0, 1.0, 1.0, 1.0, 1.0])
    np.testing.assert_allclose(scores.group_cvar(values, group, w0, 2, 0.25)[0], 2.0)
    assert scores.group_cvar(values, group, w, 2, 1.0)[1] == pytest.approx(15.0)
