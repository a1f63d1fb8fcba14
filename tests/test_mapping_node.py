"""The mapping module over real Zenoh: scans + odometry in, semantic grid out; bad input survives."""

from __future__ import annotations

import math
import threading

import numpy as np

from stack.mapping.node import MappingNode
from stack.msgs.geometry import class_points_to_msg, labelled_points_to_msg, pose_msg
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


def _segmented_scan(p_dirt_left: float, p_dirt_right: float) -> tuple[np.ndarray, np.ndarray]:
    xyz, labels = _ground_scan(0, 1)
    p_dirt = np.where(xyz[:, 1] > 0, p_dirt_left, p_dirt_right)
    return xyz, np.stack([p_dirt, 1 - p_dirt], axis=1).astype(np.float32)


def test_segmentation_is_fused_and_bad_probabilities_are_refused_keeping_the_map(robot):
    """Class probabilities become a posterior grid; a scan with NaN, negative, non-normalised or
    wrong-class-count probabilities is refused whole (counted) and the map stays as it was; the map does
    not depend on the truth the diagnostics read, which only feeds mapping/map_quality."""
    maps, quality = [], []
    mapping = MappingNode(
        robot=robot, overrides={"node.rate_hz": 20.0, "node.source": "segmentation", "node.diagnostics": True}
    )
    thread = threading.Thread(target=mapping.run, daemon=True)
    thread.start()
    sim = FakeSim(robot=robot)
    sim.subscribe("mapping/semantic_map", lambda m, _: maps.append(m))
    sim.subscribe("mapping/map_quality", lambda m, _: quality.append(m))
    sim_thread = threading.Thread(target=sim.run, daemon=True)
    sim_thread.start()
    try:
        xyz, probs = _segmented_scan(0.9, 0.2)
        for i in range(3):
            stamp = (i + 1) * 100_000_000
            sim.odom.publish(pose_msg(0.0, 0.0, 0.0, "odom", stamp), stamp)
            sim.segmentation.publish(class_points_to_msg(xyz, probs, ["dirt", "vegetation"], "base_link", stamp), stamp)
        assert wait_until(lambda: mapping.counters()["scans"] == 3, 5), mapping.counters()
        grid_before = mapping.grid.probabilities().copy()
        labels = mapping.grid.labels()
        res, (ox, oy) = mapping.grid.resolution, mapping.grid.origin
        left, right = (int((2.0 - oy) / res), int((5.0 - ox) / res)), (int((-2.0 - oy) / res), int((5.0 - ox) / res))
        assert labels[left] == 0 and labels[right] == 1 and labels[int((-15.0 - oy) / res), right[1]] == -1
        p_left = float(grid_before[0][left])
        assert 0.9 < p_left < 0.99  # three views of 0.9 at weight 0.5: more confident than one view, below the clamp
        # bad probability layers: refused whole, counted, the map unchanged
        bad = [probs.copy() for _ in range(3)]
        bad[0][0, 0] = np.nan
        bad[1][0] = [-0.5, 1.5]
        bad[2][:, 0] *= 0.5
        for k, values in enumerate(bad):
            stamp = (10 + k) * 100_000_000
            sim.odom.publish(pose_msg(0.0, 0.0, 0.0, "odom", stamp), stamp)
            sim.segmentation.publish(
                class_points_to_msg(xyz, values, ["dirt", "vegetation"], "base_link", stamp), stamp
            )
        three = np.concatenate([probs * 0.5, probs[:, :1] * 0.0 + 0.5], axis=1)
        sim.segmentation.publish(
            class_points_to_msg(xyz, three, ["dirt", "vegetation", "mud"], "base_link", 14 * 10**8), 14 * 10**8
        )
        assert wait_until(lambda: mapping.counters()["bad_scans"] == 4, 5), mapping.counters()
        assert mapping.stats()["sim/segmentation"]["rejected"] == 4
        np.testing.assert_array_equal(mapping.grid.probabilities(), grid_before)
        # the diagnostics: against an all-dirt truth, the map's vegetation half is wrong
        from stack.msgs.layers import label_grid_to_msg

        truth = np.zeros((200, 200), dtype=np.int8)  # 80 m of dirt around the origin
        assert not quality
        sim.truth_map.publish(label_grid_to_msg(truth, (-40.0, -40.0), 0.4, stamp_ns=15 * 10**8), 15 * 10**8)
        for stamp in (15 * 10**8, 16 * 10**8):
            sim.ground_truth.publish(pose_msg(0.0, 0.0, 0.0, "world", stamp), stamp)
            sim.odom.publish(pose_msg(0.0, 0.0, 0.0, "odom", stamp), stamp)
        assert wait_until(lambda: len(quality) > 0, 5)
        q = quality[-1]
        assert q.cells_known > 100 and q.accuracy == q.cells_correct / q.cells_known
        assert 0.4 < q.accuracy < 0.6 and q.known_per_class[1] == 0 and 0 < q.seen_fraction < 0.2
        np.testing.assert_array_equal(mapping.grid.probabilities(), grid_before)  # the truth changed nothing
    finally:
        for node in (mapping, sim):
            node.stop()
        thread.join(5)
        sim_thread.join(5)
        mapping.close()
        sim.close()


def test_poses_without_scans_warn_which_perception_the_source_needs(robot, caplog):
    mapping = MappingNode(robot=robot, overrides={"node.source": "segmentation"})
    thread = threading.Thread(target=mapping.run, daemon=True)
    thread.start()
    sim = FakeSim(robot=robot)
    sim_thread = threading.Thread(target=sim.run, daemon=True)
    sim_thread.start()
    try:
        with caplog.at_level("WARNING", logger="bw.mapping"):
            for second in range(8):
                stamp = second * 10**9
                sim.odom.publish(pose_msg(0.0, 0.0, 0.0, "odom", stamp), stamp)
                threading.Event().wait(0.05)
            assert wait_until(lambda: "no scan on sim/segmentation" in caplog.text, 5), caplog.text
        assert "needs sim.perception realistic" in caplog.text
    finally:
        for node in (mapping, sim):
            node.stop()
        thread.join(5)
        sim_thread.join(5)
        mapping.close()
        sim.close()
