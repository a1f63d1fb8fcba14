"""The mapping module over real Zenoh: scans + odometry in, semantic grid out; bad input survives."""

from __future__ import annotations

import math
import threading

import numpy as np

from stack.mapping.node import MappingNode
from stack.msgs.geometry import labelled_points_to_msg, pose_msg
from stack.msgs.layers import msg_to_semantic_grid
from tests.conftest import wait_until
from tests.fakes import FakeSim


def _ground_scan(label_left: int, label_right: int) -> tuple[np.ndarray, np.ndarray]:
    """Hits on the ground 2..8 m ahead; y > 0 carries label_left, y < 0 label_right."""
    xs, ys = np.meshgrid(np.linspace(2, 8, 25), np.linspace(-3, 3, 25))
    xyz = np.stack([xs.ravel(), ys.ravel(), np.zeros(xs.size)], axis=1)
    labels = np.where(xyz[:, 1] > 0, label_left, label_right)
    keep = np.abs(xyz[:, 1]) > 0.3
    return xyz[keep], labels[keep]


def test_scans_become_a_semantic_grid_and_bad_input_is_survived(robot):
    maps = []
    mapping = MappingNode(robot=robot, overrides={"node.rate_hz": 20.0})
    thread = threading.Thread(target=mapping.run, daemon=True)
    thread.start()
    sim = FakeSim(robot=robot)
    sim.subscribe("mapping/semantic_map", lambda m, _: maps.append(m))
    sim_thread = threading.Thread(target=sim.run, daemon=True)
    sim_thread.start()
    try:
        xyz, labels = _ground_scan(1, 0)
        for i in range(5):
            stamp = (i + 1) * 100_000_000
            sim.odom.publish(pose_msg(0.0, 0.0, 0.0, "odom", stamp), stamp)
            sim.lidar.publish(labelled_points_to_msg(xyz, labels, "base_link", stamp), stamp)
        # sim/lidar is a newest-wins queue: some of the five scans may be superseded, not lost silently
        assert wait_until(lambda: mapping.counters()["hits_fused"] >= len(xyz), 5), mapping.counters()
        n_before = len(maps)
        assert wait_until(lambda: len(maps) > n_before + 1, 3)
        grid_labels, probs, names, origin, res = msg_to_semantic_grid(maps[-1])
        assert names == ["dirt", "vegetation"] and res == 0.4
        # cell at (5, 2) world is vegetation (label 1), at (5, -2) dirt (label 0); far away unknown
        col = int((5.0 - origin[0]) / res)
        assert grid_labels[int((2.0 - origin[1]) / res), col] == 1
        assert grid_labels[int((-2.0 - origin[1]) / res), col] == 0
        assert grid_labels[int((-15.0 - origin[1]) / res), col] == -1
        assert math.isclose(float(probs[:, int((2.0 - origin[1]) / res), col].sum()), 1.0, abs_tol=1e-5)
        # bad input: a NaN pose, an empty scan and garbage: ignored, counted, still publishing
        sim.odom.publish(pose_msg(float("nan"), 0.0, 0.0, "odom", 10**9), 10**9)
        sim.lidar.publish(labelled_points_to_msg(xyz, labels, "base_link", 10**9), 10**9)
        assert wait_until(lambda: mapping.counters()["scans_nan_pose"] == 1, 5), mapping.counters()
        sim.odom.publish(pose_msg(0.0, 0.0, 0.0, "odom", 11 * 10**8), 11 * 10**8)
        sim.lidar.publish(labelled_points_to_msg(np.zeros((0, 3)), [], "base_link", 11 * 10**8), 11 * 10**8)
        assert wait_until(lambda: mapping.counters()["scans_empty"] == 1, 5), mapping.counters()
        sim.lidar.publish_bytes(b"\x00garbage\xff", 12 * 10**8)
        assert wait_until(lambda: mapping.stats()["sim/lidar"]["decode_errors"] == 1, 5)
        n = len(maps)
        assert wait_until(lambda: len(maps) > n + 2, 3), "mapping must keep publishing"
    finally:
        for node in (mapping, sim):
            node.stop()
        thread.join(5)
        sim_thread.join(5)
        mapping.close()
        sim.close()
