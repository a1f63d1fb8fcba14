"""Benchmark statistics against values computed by hand."""

import math

import numpy as np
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


def test_p_values_at_the_resampling_floor_say_so():
    from stack.experiments.stats import p_floor, p_text

    assert p_floor(10000) == 1 / 10001
    assert p_text(1 / 10001, 10000) == "p ≤ 1/10001"
    assert p_text(0.0123, 10000) == "p 0.0123"
    assert p_text(2 / 10001, 10000) == "p 0.0002"  # one resample as extreme: above the floor, printed as is
    assert p_text(2e-5) == "p 2e-05"  # an exact p (McNemar) has no floor
    assert p_text(None) == "-"


def _two_world_records():
    # world A: the setting always succeeds in 10 s, the reference always fails (40 s); world B: both succeed in 20 s
    # each world has one route with two simulator seeds
    worlds = ["A", "A", "B", "B"]
    routes = ["r", "r", "r", "r"]
    return (
        [True, True, True, True],
        [False, False, True, True],
        [10.0, 10.0, 20.0, 20.0],
        [40.0, 40.0, 20.0, 20.0],
        worlds,
        routes,
    )


def test_cluster_bootstrap_over_two_worlds_by_hand():
    from stack.experiments.stats import cluster_bootstrap

    result = cluster_bootstrap(*_two_world_records(), resamples=10000, seed=3)
    # drawing 2 of the worlds {A, B}: AA (¼) diff 1, ratio 10/40; AB (½) diff ½, ratio 30/60; BB (¼) diff 0, ratio 1
    assert result["success_diff"] == 0.5 and result["time_ratio"] == pytest.approx(30 / 60)
    assert result["success_diff_ci95"] == [0.0, 1.0]
    assert result["time_ratio_ci95"] == pytest.approx([0.25, 1.0])
    assert result["success_diff_se"] == pytest.approx(math.sqrt(0.125), abs=0.01)  # var = ¼·¼ + ¼·¼
    assert (result["worlds"], result["routes"], result["resamples"]) == (2, 2, 10000)
    assert cluster_bootstrap(*_two_world_records(), resamples=10000, seed=3) == result  # seeded


def test_two_stage_cluster_bootstrap_variance_matches_the_formula():
    from stack.experiments.stats import cluster_bootstrap

    # W worlds of R routes, 2 seeds per route, equal sizes: the resampled mean difference has variance
    # (1/W)·(Var_w(world means) + mean_w(within-world route variance) / R) (populations, ddof 0)
    rng = np.random.default_rng(11)
    n_worlds, n_routes = 6, 4
    p_world = rng.uniform(0.2, 0.9, n_worlds)
    success, worlds, routes = [], [], []
    for w in range(n_worlds):
        for r in range(n_routes):
            for _ in range(2):
                success.append(bool(rng.random() < p_world[w]))
                worlds.append(f"w{w}")
                routes.append(f"r{r}")
    reference = [False] * len(success)
    route_means = np.array(success, dtype=float).reshape(n_worlds, n_routes, 2).mean(axis=2)
    expected = (route_means.mean(axis=1).var() + route_means.var(axis=1).mean() / n_routes) / n_worlds
    times = [10.0 if s else 40.0 for s in success]
    result = cluster_bootstrap(success, reference, times, [40.0] * len(times), worlds, routes, 20000, seed=0)
    assert result["success_diff"] == pytest.approx(np.mean(success))
    assert result["success_diff_se"] == pytest.approx(math.sqrt(expected), rel=0.03)
    assert (result["worlds"], result["routes"]) == (n_worlds, n_worlds * n_routes)


def test_cluster_bootstrap_with_identical_worlds_is_a_point_and_refuses_bad_input():
    from stack.experiments.stats import cluster_bootstrap

    # every route of every world: setting succeeds, reference fails, times 10 vs 40 → every resample equal
    n = 12
    worlds = [f"w{i // 4}" for i in range(n)]
    routes = [f"r{i // 2 % 2}" for i in range(n)]
    result = cluster_bootstrap([True] * n, [False] * n, [10.0] * n, [40.0] * n, worlds, routes, resamples=500)
    assert result["success_diff_ci95"] == [1.0, 1.0] and result["time_ratio_ci95"] == [0.25, 0.25]
    assert (result["worlds"], result["routes"]) == (3, 6)
    with pytest.raises(ValueError, match="equal non-empty lengths"):
        cluster_bootstrap([True], [True, False], [1.0], [1.0], ["w"], ["r"])
    with pytest.raises(ValueError, match="positive reference mean"):
        cluster_bootstrap([True], [True], [1.0], [0.0], ["w"], ["r"])


def test_paired_time_ratio_reports_its_floor():
    from stack.experiments.stats import paired_time_ratio

    many = paired_time_ratio([5.0] * 100, [10.0] * 100, resamples=10000)
    assert many["p"] == many["p_floor"] == 1 / 10001 and many["resamples"] == 10000
