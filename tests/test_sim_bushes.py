"""Bushes on real pybullet: rigid ones stop the robot (and the odometry drifts), soft ones slow it."""

import math

import numpy as np
import pytest

from sim.simulator import Simulator
from sim.trials import bush_trial, isolated_bushes, straight_run

SPEED = 3.0  # m/s commanded


@pytest.fixture(scope="module")
def trials():
    sim = Simulator("worlds/bush_field.yaml", seed=0, perception="none")
    bushes = isolated_bushes(sim.world, clearance=5.0)
    results = [bush_trial(sim, int(i), SPEED) for i in bushes[:24]]
    dirt = straight_run(sim, 3.0, 20.0, math.pi / 2, SPEED / sim.vehicle_config.wheel_radius, 3.0)
    sim.close()
    return results, float(dirt[-25:].mean())


def test_enough_of_both_kinds(trials):
    results, _ = trials
    assert sum(r.rigid for r in results) >= 4 and sum(not r.rigid for r in results) >= 8


def test_rigid_bush_stops_robot_and_odometry_drifts(trials):
    for r in (r for r in trials[0] if r.rigid):
        assert abs(r.contact_speed) < 0.1 * SPEED
        assert r.odometry_distance - r.true_distance > 3.0, r  # wheels spin, odometry keeps counting
        assert r.odometry_drift > 3.0


def test_soft_bush_slows_but_lets_through(trials):
    results, dirt_speed = trials
    assert abs(dirt_speed - SPEED) < 0.05 * SPEED
    soft = np.array([r.contact_speed for r in results if not r.rigid])
    assert (soft < 0.85 * dirt_speed).all() and (soft > 0.35 * SPEED).all(), soft
    assert 0.4 * SPEED < np.median(soft) < 0.8 * SPEED
    assert all(r.true_distance > 6.0 for r in results if not r.rigid)  # drove through


def test_vegetation_speed_is_bimodal(trials):
    speeds = np.array([r.contact_speed for r in trials[0]]) / SPEED
    stuck, through = speeds < 0.1, speeds > 0.35
    assert stuck.sum() >= 4 and through.sum() >= 8
    assert (stuck | through).all()  # nothing in between: two separate modes
    assert 0.15 < stuck.mean() < 0.5
