"""Sensors on real pybullet: semantic lidar, semantic patch, rates, odometry, labels for training."""

import math

import numpy as np
import pytest

from sim.config import load_vehicle_config
from sim.simulator import Simulator


@pytest.fixture(scope="module")
def sim():
    s = Simulator("worlds/default.yaml", seed=0, perception="both")
    yield s
    s.close()


def test_lidar_sees_rigid_and_soft_bushes_and_labels_ground(sim):
    sim.place(25.0, 25.0, 0.3)
    scan = sim.lidar_scan()
    world = sim.world
    assert scan.points_world.shape == scan.points_base.shape == (len(scan), 3)
    assert len(scan) > 0.5 * sim.lidar.ray_count
    seen = np.unique(scan.bush_index[scan.bush_index >= 0])
    assert world.bushes.rigid[seen].any() and (~world.bushes.rigid[seen]).any()
    veg = world.classes.index("vegetation")
    assert (scan.labels[scan.bush_index >= 0] == veg).all()
    ground = scan.bush_index < 0
    assert np.array_equal(scan.labels[ground], world.class_at(scan.points_world[ground, :2]))
    assert set(np.unique(scan.labels[ground])) == {0, veg}
    # ground hits lie on the terrain, bush hits on a bush surface
    assert np.abs(scan.points_world[ground, 2] - world.height_at(scan.points_world[ground, :2])).max() < 0.05
    b = world.bushes
    hit = scan.bush_index[~ground]
    radial = np.hypot(*(scan.points_world[~ground, :2] - b.position[hit]).T)
    assert (radial <= b.radius[hit] + 1e-6).all()
    # range limit, and base-frame points are the world points seen from the robot
    gt = sim.ground_truth()
    origin_world = gt.position + np.asarray(scan.sensor_origin) @ np.eye(3)  # robot is nearly level
    assert (np.linalg.norm(scan.points_world - origin_world, axis=1) <= sim.lidar.cfg.max_range + 0.5).all()
    yaw = gt.yaw
    dx, dy = (scan.points_world[:, :2] - gt.position[:2]).T
    assert np.allclose(scan.points_base[:, 0], math.cos(yaw) * dx + math.sin(yaw) * dy, atol=0.1)


def test_lidar_occlusion_bush_hides_what_is_behind(sim):
    b = sim.world.bushes
    i = int(np.flatnonzero(b.rigid & (b.radius > 0.5) & (b.height > 1.4))[0])  # taller than the sensor
    sim.place(float(b.position[i, 0] - 4.0), float(b.position[i, 1]), 0.0)
    scan = sim.lidar_scan()
    ahead = (np.abs(scan.points_base[:, 1]) < 0.1) & (scan.points_base[:, 0] > 0)  # azimuth-0 rays
    on_bush = ahead & (scan.bush_index == i)
    assert on_bush.sum() >= 2  # the low-elevation rays straight ahead hit the bush
    front = 4.0 - float(b.radius[i])
    assert scan.points_base[ahead, 0].max() < front + 0.1  # nothing seen beyond the bush's front


def test_fast_lidar_matches_bullet_rays():
    a = Simulator("worlds/default.yaml", seed=0, perception="none")
    b = Simulator(
        "worlds/default.yaml",
        load_vehicle_config(overrides={"sensors.lidar.backend": "bullet"}),
        seed=0,
        perception="none",
    )
    try:
        for pose in [(20.0, 20.0, 0.5), (80.0, 15.0, 1.0)]:
            a.place(*pose)
            b.place(*pose)
            fast, exact = a.lidar_scan(), b.lidar_scan()
            assert abs(len(fast) - len(exact)) <= 0.01 * len(exact)
            d = np.linalg.norm(fast.points_world[:, None, :] - exact.points_world[None, :, :], axis=-1)
            nearest = d.argmin(axis=1)
            close = d[np.arange(len(fast)), nearest] < 0.01
            assert close.mean() > 0.98  # the rest graze a bush edge (Bullet's collision margin)
            assert (fast.bush_index[close] == exact.bush_index[nearest[close]]).all()
    finally:
        a.close()
        b.close()


def test_patch_gives_ground_truth_classes_around_robot(sim):
    sim.place(25.0, 25.0, 0.0)
    patch = sim.patch_scan()
    cfg = sim.vehicle_config.sensors.patch
    side = round(2 * cfg.half_size / cfg.resolution)
    assert abs(len(patch) - side * side) <= 4 * side
    assert np.array_equal(patch.labels, sim.world.class_at(patch.points_world[:, :2]))
    assert np.abs(patch.points_world[:, :2] - sim.ground_truth().position[:2]).max() <= cfg.half_size + cfg.resolution
    sim.place(1.0, 1.0, 0.0)  # at the world corner: cells outside the world are left out
    assert (sim.patch_scan().labels >= 0).all()


def test_each_sensor_runs_at_its_rate_with_ns_stamps(sim):
    sim.place(25.0, 25.0, 0.0)
    t0 = sim.time_ns
    out = sim.step(1.0, command=(5.0, 5.0))
    s = sim.vehicle_config.sensors
    assert len(out.ground_truth) == round(s.ground_truth_rate_hz)
    assert len(out.odometry) == round(s.odometry_rate_hz)
    assert len(out.speed_samples) == round(s.speed_label_rate_hz)
    assert [x.source for x in out.scans].count("lidar") == round(s.lidar.rate_hz)
    assert [x.source for x in out.scans].count("patch") == round(s.patch.rate_hz)
    stamps = [g.stamp_ns for g in out.ground_truth]
    assert all(isinstance(t, int) for t in stamps) and stamps == sorted(stamps)
    assert t0 < stamps[0] and stamps[-1] == sim.time_ns
    assert np.diff(stamps).tolist() == [20_000_000] * (len(stamps) - 1)


def test_speed_samples_and_odometry_on_open_ground(sim):
    sim.place(59.5, 5.0, math.pi / 2)  # dirt
    out = sim.step(3.0, command=(10.0, 10.0))
    last = out.speed_samples[-1]
    r = sim.vehicle_config.wheel_radius
    assert last.commanded_speed == pytest.approx(r * 10.0)
    assert last.realized_speed == pytest.approx(r * 10.0, rel=0.05)
    assert last.ground_class == 0 and last.commanded_yaw_rate == 0.0
    gt, od = out.ground_truth[-1], out.odometry[-1]
    assert od.frame == "odom"
    travelled = math.hypot(gt.position[0] - 59.5, gt.position[1] - 5.0)
    assert math.hypot(od.x - gt.position[0], od.y - gt.position[1]) < 0.05 * travelled  # little slip
    assert abs(od.forward_speed - gt.forward_speed) < 0.1
    assert gt.orientation.shape == (4,) and abs(np.linalg.norm(gt.orientation) - 1) < 1e-6
