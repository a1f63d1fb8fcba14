"""Vehicle dynamics on real pybullet (DIRECT): straight driving, turning in place, command clamping."""

import logging
import math

import numpy as np
import pytest

from sim.simulator import Simulator
from sim.trials import straight_run, turn_in_place
from sim.vehicle import RateLimitedWarning, clamp_wheel_command

# On dirt in the default world: the dirt buffer between the training and the test area.
DIRT_X = 59.5


@pytest.fixture(scope="module")
def sim():
    s = Simulator("worlds/default.yaml", seed=0, perception="none")
    yield s
    s.close()


@pytest.mark.parametrize("wheel_speed", [5.0, 10.0, 16.0])
def test_straight_on_dirt_reaches_commanded_speed(sim, wheel_speed):
    speeds = straight_run(sim, DIRT_X, 5.0, math.pi / 2, wheel_speed, duration=4.0)
    expected = sim.vehicle_config.wheel_radius * wheel_speed
    steady = speeds[-50:]  # the last second, after the transient
    assert abs(steady.mean() - expected) < 0.05 * expected
    assert np.abs(steady - expected).max() < 0.08 * expected
    assert sim.world.class_at(sim.ground_truth().position[:2]) == 0


def test_turn_in_place_is_under_rotated(sim):
    # achieved/commanded yaw rate, measured 0.58 (2 rad/s), 0.68 (5 rad/s), 0.67 (10 rad/s)
    ratios = [turn_in_place(sim, DIRT_X, 30.0, w) for w in (2.0, 5.0, 10.0)]
    for ratio in ratios:
        assert 0.5 <= ratio <= 0.85, ratios


def test_bad_wheel_commands_are_clamped(sim, caplog):
    limit = sim.vehicle_config.max_wheel_speed
    assert clamp_wheel_command(float("nan"), 3.0, limit) == (0.0, 3.0, True)
    assert clamp_wheel_command(float("inf"), float("-inf"), limit) == (limit, -limit, True)
    assert clamp_wheel_command(1e9, -1e9, limit) == (limit, -limit, True)
    assert clamp_wheel_command("x", 1.0, limit) == (0.0, 0.0, True)
    assert clamp_wheel_command(2.0, -3.0, limit) == (2.0, -3.0, False)
    sim.place(DIRT_X, 10.0, math.pi / 2)
    with caplog.at_level(logging.WARNING, logger="sim.vehicle"):
        for bad in [(math.nan, math.nan), (math.inf, -math.inf), (1e12, 1e12)] * 20:
            out = sim.step(0.05, command=bad)
            left, right = sim.command
            assert math.isfinite(left) and math.isfinite(right)
            assert abs(left) <= limit and abs(right) <= limit
            assert all(np.isfinite(g.position).all() for g in out.ground_truth)
    warnings = [r for r in caplog.records if "clamped" in r.getMessage()]
    assert 1 <= len(warnings) < 60  # rate-limited (how often: test_bad_command_warnings_are_rate_limited)
    assert sim.vehicle.bad_command_count == 60
    assert abs(sim.ground_truth().forward_speed) <= sim.vehicle_config.max_speed * 1.05


def test_step_rejects_partial_physics_steps(sim):
    with pytest.raises(ValueError):
        sim.step(0.0123)
    t0 = sim.time_ns
    out = sim.step(0.05)
    assert out.time_ns == sim.time_ns == t0 + 50_000_000
    assert isinstance(sim.time, float)


def test_bad_command_warnings_are_rate_limited(caplog):
    now = [100.0]
    limiter = RateLimitedWarning(logging.getLogger("sim.vehicle"), interval=1.0, clock=lambda: now[0])
    with caplog.at_level(logging.WARNING, logger="sim.vehicle"):
        for _ in range(5):
            limiter.warn("bad %d", 1)
            now[0] += 0.3  # five warnings over 1.5 s: the first, then the one 1.2 s on
    messages = [r.getMessage() for r in caplog.records]
    assert messages == ["bad 1", "bad 1 (3 similar warnings suppressed)"]
    assert limiter.count == 5 and limiter.suppressed == 0
