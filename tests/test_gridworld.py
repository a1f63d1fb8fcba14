"""Grid-world experiment (stack/experiments/gridworld.py): planner, sampler, and the paper's trade-off."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace

import numpy as np
import pytest

from stack.config import ConfigError, load_dataclass
from stack.experiments import gridworld
from stack.experiments.gridworld import (
    DIRT,
    VEGETATION,
    GridWorldConfig,
    parse_map,
    plan_min_time,
    run_experiment,
    sample_speeds,
    speed_pmfs,
)
from stack.speedmap import risk


def test_parse_map_puts_the_last_line_at_row_zero():
    world = parse_map("""
        Gvv
        ddS
    """)
    assert world.classes.tolist() == [[DIRT, DIRT, DIRT], [DIRT, VEGETATION, VEGETATION]]
    assert world.start == (0, 2) and world.goal == (1, 0)
    with pytest.raises(ValueError, match="exactly one S"):
        parse_map("dd\nGd")
    with pytest.raises(ValueError, match="unknown cell characters"):
        parse_map("Sx\nGd")


def test_search_finds_the_cheapest_4_connected_path():
    cost = np.ones((3, 5))
    cost[1, 0:4] = 10.0  # an expensive wall between start and goal rows ...
    cost[1, 4] = 1.0  # ... with a gap at the right end
    path, planned = plan_min_time(cost, (0, 0), (2, 0))
    steps = np.abs(np.diff(np.array(path), axis=0)).sum(axis=1)
    assert (steps == 1).all() and path[0] == (0, 0) and path[-1] == (2, 0)
    assert planned == pytest.approx(cost[tuple(np.array(path[1:]).T)].sum())
    assert planned == pytest.approx(10.0) and (1, 4) in path  # the 10-cell detour beats 10 + 1 straight down
    cost[1, 0] = 8.0
    path, planned = plan_min_time(cost, (0, 0), (2, 0))
    assert planned == pytest.approx(9.0) and path == [(0, 0), (1, 0), (2, 0)]  # now straight through wins

    blocked = np.ones((3, 3))
    blocked[1, :] = np.inf
    assert plan_min_time(blocked, (0, 0), (2, 2)) == ([], float("inf"))


def test_sampled_speeds_follow_the_class_pmfs():
    config = GridWorldConfig()
    pmf, edges = speed_pmfs(config)
    np.testing.assert_allclose(pmf.sum(axis=1), 1.0)
    classes = np.array([[DIRT, VEGETATION]], dtype=np.int8)
    speeds = sample_speeds(pmf, edges, classes, 200_000, np.random.default_rng(5))
    for k in (DIRT, VEGETATION):
        draws = np.sort(speeds[:, 0, k])
        assert draws.mean() == pytest.approx(float(risk.mean(pmf[k], edges)), abs=0.005)
        lower_tail = draws[: int(0.1 * draws.size)].mean()  # empirical CVaR_0.1 (lower tail)
        assert lower_tail == pytest.approx(float(risk.cvar(pmf[k], edges, 0.1)), abs=0.005)
    # the kind of distributions of the paper: vegetation bimodal (stuck or through), dirt unimodal
    vegetation_stuck = pmf[VEGETATION, edges[1:] <= 0.2].sum()
    assert vegetation_stuck == pytest.approx(config.vegetation_stuck_probability, abs=0.01)
    assert pmf[DIRT, edges[1:] <= 0.2].sum() < 1e-6
    assert risk.mean(pmf[VEGETATION], edges) > risk.mean(pmf[DIRT], edges)
    assert risk.cvar(pmf[VEGETATION], edges, 0.1) < risk.cvar(pmf[DIRT], edges, 0.1)


def test_seeded_run_reproduces_the_papers_trade_off():
    result = run_experiment(GridWorldConfig(), seed=0)
    by_beta = {p.beta: p for p in result["planners"]}
    mean = {b: p.times_s.mean() for b, p in by_beta.items()}
    std = {b: p.times_s.std(ddof=1) for b, p in by_beta.items()}
    assert all(p.times_s.shape == (1000,) for p in by_beta.values())
    # the planners take different routes: into the bushes, a short overgrown stretch, all dirt
    assert by_beta[0.0].vegetation_cells > by_beta[0.5].vegetation_cells > by_beta[1.0].vegetation_cells == 0
    # β in (0, 1) is fastest on average; β = 1 is the steadiest; the mean-speed planner is worst
    assert mean[0.5] < mean[1.0] < mean[0.0]
    assert std[1.0] < std[0.5] < std[0.0]
    assert result["claim"]["holds"] and result["claim"]["best_mean_beta"] == 0.5
    # the gap in means is far beyond the sampling noise of 1000 trials
    assert mean[1.0] - mean[0.5] > 5 * np.hypot(std[1.0], std[0.5]) / np.sqrt(1000)
    again = run_experiment(GridWorldConfig(), seed=0)
    np.testing.assert_array_equal(again["planners"][1].times_s, by_beta[0.5].times_s)


def test_without_a_stuck_mode_the_mean_planner_is_no_longer_worse():
    """The trade-off comes from the stuck mode, not from the map: remove it and β = 0 wins."""
    config = replace(GridWorldConfig(), vegetation_stuck_probability=0.0, trials=300)
    result = run_experiment(config, seed=1)
    means = {p.beta: p.times_s.mean() for p in result["planners"]}
    assert means[0.0] <= min(means.values()) + 1e-9
    assert not result["claim"]["holds"]


def test_cli_writes_table_json_and_figure(tmp_path, capsys):
    parser = argparse.ArgumentParser()
    gridworld.add_arguments(parser)
    args = parser.parse_args(["--out", str(tmp_path), "--trials", "200", "--json"])
    assert gridworld.run(args) == 0
    printed = json.loads(capsys.readouterr().out)
    stored = json.loads((tmp_path / "results.json").read_text())
    assert printed == stored
    assert [p["beta"] for p in stored["planners"]] == [0.0, 0.5, 1.0]
    assert {"mean_time_s", "std_time_s", "path", "vegetation_cells"} <= set(stored["planners"][0])
    assert (tmp_path / "gridworld.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"

    args = parser.parse_args(["--out", str(tmp_path / "t"), "--trials", "50", "--no-figure"])
    assert gridworld.run(args) == 0
    table = capsys.readouterr().out
    assert "mean s" in table and "std s" in table and "claim" in table
    assert not (tmp_path / "t" / "gridworld.png").exists()


def test_bad_config_names_the_field(tmp_path):
    bad = tmp_path / "gw.yaml"
    bad.write_text("speed_floor: 0\n")
    with pytest.raises(ConfigError) as err:
        load_dataclass(GridWorldConfig, bad)
    assert "speed_floor" in str(err.value) and str(bad) in str(err.value)
    with pytest.raises(ConfigError, match="beta"):
        load_dataclass(GridWorldConfig, None, {"betas": [0.0, 1.5]})
