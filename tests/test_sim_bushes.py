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
    # calibrated (bushwhack world physics): at 3 m/s the motors cover the drag, the robot loses a few %
    results, dirt_speed = trials
    assert abs(dirt_speed - SPEED) < 0.05 * SPEED
    soft = np.array([r.contact_speed for r in results if not r.rigid])
    assert (soft < 0.98 * dirt_speed).all() and (soft > 0.9 * SPEED).all(), soft
    assert all(r.true_distance > 6.0 for r in results if not r.rigid)  # drove through


def test_soft_bush_at_full_speed_slows_without_stalling():
    """At 5 m/s a soft bush's drag is about the traction limit: the robot slows, the wheels slip a
    little, and it drives through; it does not stall as on a rigid bush."""
    full = 5.0
    with Simulator("worlds/bush_field.yaml", seed=0, perception="none") as sim:
        # room to drive 4 s at full speed east of the bush: the world's border is a wall now (sim/boundary.py)
        room = sim.world.bushes.position[:, 0] + full * 4.0 < sim.world.size[0] - 1.0
        candidates = isolated_bushes(sim.world, clearance=5.0)
        soft = [int(i) for i in candidates if not sim.world.bushes.rigid[i] and room[i]][:6]
        results = [bush_trial(sim, i, full) for i in soft]
    ratio = np.array([r.contact_speed for r in results]) / full
    assert ((ratio > 0.75) & (ratio < 0.97)).all(), ratio
    assert all(r.true_distance > 10.0 for r in results)
    slip = np.array([(r.odometry_distance - r.true_distance) / r.odometry_distance for r in results])
    assert (slip < 0.2).all(), slip  # a stall would be a slip near 1


def test_vegetation_speed_is_bimodal(trials):
    speeds = np.array([r.contact_speed for r in trials[0]]) / SPEED
    stuck, through = speeds < 0.1, speeds > 0.35
    assert stuck.sum() >= 4 and through.sum() >= 8
    assert (stuck | through).all()  # nothing in between: two separate modes
    assert 0.15 < stuck.mean() < 0.5


def test_soft_bushes_left_out_of_the_physics_change_nothing():
    """Without the window or Bullet's lidar the soft bushes are not built as bodies (a large share of
    each physics step): trajectories through soft bushes stay bit for bit those with them built."""
    import pybullet as p

    from sim.config import load_vehicle_config, replace

    cfg = load_vehicle_config("vehicle/warthog.yaml")
    with_bodies = replace(cfg, sensors=replace(cfg.sensors, lidar=replace(cfg.sensors.lidar, backend="bullet")))
    runs = []
    for vehicle in (with_bodies, cfg):
        sim = Simulator("worlds/bush_field.yaml", vehicle, seed=0, perception="none")
        soft = [int(i) for i in isolated_bushes(sim.world, clearance=5.0) if not sim.world.bushes.rigid[i]][:3]
        trials = [bush_trial(sim, i, SPEED) for i in soft]
        runs.append(
            (
                p.getNumBodies(physicsClientId=sim.client),
                [(t.contact_speed, t.true_distance, t.odometry_drift) for t in trials],
            )
        )
        sim.close()
    (bodies_with, a), (bodies_without, b) = runs
    assert bodies_with - bodies_without == int((~sim.world.bushes.rigid.astype(bool)).sum()) > 0
    assert all(np.isfinite(t[0]) and t[0] < SPEED for t in a), a  # they did drive through soft bushes
    assert a == b
