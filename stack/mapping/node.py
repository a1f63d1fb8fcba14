"""Mapping module: segmented points (sim/segmentation: class probabilities) or labelled hits (sim/lidar or
sim/patch) + estimated pose (`node.pose_topic`:
estimation/pose in the launch files, the wheel odometry sim/odom without an estimator) → rolling
semantic grid (mapping/semantic_map, foxglove.Grid with label and p_<class> fields) in `odom`.

Thin adapter over stack.mapping.grid (ProbabilisticGrid for class probabilities, SemanticGrid for labels).
With `node.diagnostics` it also publishes mapping/map_quality, the map against the simulator's truth
(accuracy, seen fraction); it reads sim/truth_map and sim/ground_truth for that alone, and the map it
publishes does not depend on them. Scans are fused with the estimated pose of the
same stamp, so odometry drift reaches the map as on a real robot. In ground-truth mode the grid is
filled from the simulator's truth map instead (to isolate planning from perception). The `reset`
service empties the grid and forgets poses and scans (a new trial starts from an unknown map).
"""

from __future__ import annotations

import math
import sys
from collections import deque
from collections.abc import Callable
from typing import Any

from stack.mapping.config import MappingConfig
from stack.mapping.grid import ProbabilisticGrid, SemanticGrid, probability_problem
from stack.mapping.memory import StallMemory
from stack.mapping.quality import map_quality, truth_at_cells
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import InsaneMessage, finite_coord, stamp_ns
from stack.msgs.geometry import compose, invert, msg_to_class_points, msg_to_labelled_points, pose_from_msg
from stack.msgs.layers import STALL_MEMORY_FIELD, msg_to_label_grid, semantic_grid_to_msg
from stack.msgs.trialtime import TrialSeconds
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received


class MappingNode(Node):
    module = "mapping"
    Params = MappingConfig

    def setup(self) -> None:
        self.reset_state()
        self.bad_scans = 0
        self.service("reset", self.on_reset)
        self.map_pub = self.publisher("semantic_map")
        self.info_pub = self.publisher("semantic_info")
        self.quality_pub = self.publisher("map_quality") if self.p.node.diagnostics else None
        for topic in ("sim/odom", "estimation/pose"):  # both: a trial may switch (reset {node.pose_topic})
            self.subscribe(topic, self._pose_handler(topic))
        self.subscribe("estimation/state", self.on_estimator_state)  # stalls (used with memory on)
        source = self.p.node.source
        if source in ("lidar", "patch", "segmentation"):
            self.subscribe(f"sim/{source}", self.on_scan)
        if source == "ground_truth" or self.p.node.diagnostics:
            self.subscribe("sim/truth_map", self.on_truth_map)
            self.subscribe("sim/ground_truth", self.on_true_pose)
        if not self.lockstep:
            self.every(1.0 / self.p.node.rate_hz, self.publish_map)

    def reset_state(self) -> None:
        grid_type = ProbabilisticGrid if self.p.node.source == "segmentation" else SemanticGrid
        self.grid: SemanticGrid = grid_type(self.p.grid, list(self.p.node.class_names))
        self.true_poses: deque[tuple[int, tuple[float, float, float]]] = deque(maxlen=200)  # diagnostics only
        self.poses: deque[tuple[int, tuple[float, float, float]]] = deque(maxlen=200)  # (stamp, odom pose)
        self.scans: deque = deque(maxlen=8)  # scans waiting for their pose (lockstep)
        self.true_pose: tuple[float, float, float] | None = None
        self.truth: tuple | None = None
        self.last_publish_ns = -1
        self.first_pose_ns: int | None = None  # for the no-scans warning
        self.scans_seen = False
        self.memory = StallMemory(self.p.memory)
        self.seconds = TrialSeconds()  # the trial's seconds, for the grid's decay and the stall memory

    TRIAL_PARAMS = ("node.pose_topic", "memory.enabled")

    def on_reset(self, request: dict) -> dict:
        """A new trial: an empty grid; {node.pose_topic, memory.enabled} where given (parameter events)."""
        unknown = sorted(set(request) - set(self.TRIAL_PARAMS))
        if unknown:
            return {"ok": False, "error": f"reset takes {list(self.TRIAL_PARAMS)}, not {unknown}"}
        for name in self.TRIAL_PARAMS:
            if name in request and request[name] != self.params.get(name):
                ok, reason = self.set_param(name, request[name], source="trial")
                if not ok:
                    return {"ok": False, "error": reason}
        self.reset_state()
        return {"ok": True}

    # ----- inputs --------------------------------------------------------------------------------
    def _pose_handler(self, topic: str) -> Callable[[Any, Received], None]:
        """on_odom for `topic` while it is the configured pose topic; the other pose topic is ignored."""

        def handle(msg: Any, info: Received) -> None:
            if topic == self.p.node.pose_topic:
                self.on_odom(msg, info)

        return handle

    def on_odom(self, msg, info: Received) -> None:
        self.poses.append((stamp_ns(msg.timestamp, f"{self.p.node.pose_topic} timestamp"), pose_from_msg(msg)))
        self.warn_without_scans(self.poses[-1][0])
        if not self.lockstep:
            self.fuse_ready_scans()

    NO_SCANS_S = 5.0

    def warn_without_scans(self, stamp: int) -> None:
        """Poses but no scan for NO_SCANS_S of their time: most likely the simulator's perception does not
        publish what this mapping fuses (realistic → sim/segmentation, ideal → sim/patch)."""
        if self.scans_seen or self.p.node.source == "ground_truth":
            return
        if self.first_pose_ns is None:
            self.first_pose_ns = stamp
        elif stamp - self.first_pose_ns > self.NO_SCANS_S * 1e9:
            source = self.p.node.source
            needs = {"segmentation": "realistic", "patch": "ideal (or patch)"}.get(source, source)
            self.warn(
                "no_scans",
                f"no scan on sim/{source} in {self.NO_SCANS_S:g} s of poses: node.source {source} needs "
                f"sim.perception {needs}",
            )

    def on_estimator_state(self, msg: bw.EstimatorState, info: Received) -> None:
        if not self.p.memory.enabled:
            return
        pose = (finite_coord(msg.x, "estimator x"), finite_coord(msg.y, "estimator y"), msg.yaw)
        if not math.isfinite(msg.yaw):
            raise InsaneMessage(f"estimator yaw {msg.yaw} is not finite")
        if self.memory.on_stall_count(msg.stall_count, pose, self.seconds(msg.stamp_ns)):
            self.log.info("stall %d at (%.1f, %.1f): marked as an obstacle", msg.stall_count, pose[0], pose[1])

    def on_scan(self, msg, info: Received) -> None:
        try:
            stamp = stamp_ns(msg.timestamp, f"sim/{self.p.node.source} timestamp")
            if self.p.node.source == "segmentation":
                xyz, values, names = msg_to_class_points(msg)
                if names != list(self.p.node.class_names):
                    raise InsaneMessage(
                        f"segmentation classes {names} are not the map's {list(self.p.node.class_names)}"
                    )
                problem = probability_problem(values, len(names))
                if problem:
                    raise InsaneMessage(f"segmentation probabilities refused: {problem}")
            else:
                xyz, values = msg_to_labelled_points(msg)
        except ValueError:
            self.bad_scans += 1
            raise  # counted and logged (once per period) as a rejection on the topic; the map stays as it was
        self.scans.append((stamp, xyz, values))
        self.scans_seen = True
        if not self.lockstep:
            self.fuse_ready_scans()

    def on_true_pose(self, msg, info: Received) -> None:
        x, y, yaw = pose_from_msg(msg)
        if not math.isfinite(yaw):
            raise InsaneMessage(f"true pose yaw {yaw} is not finite")
        self.true_pose = (finite_coord(x, "true pose x"), finite_coord(y, "true pose y"), yaw)
        self.true_poses.append((stamp_ns(msg.timestamp, "sim/ground_truth timestamp"), self.true_pose))

    def on_truth_map(self, msg, info: Received) -> None:
        self.truth = msg_to_label_grid(msg)

    def pose_at(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """The estimated pose with this stamp, else the newest one before it; None until the pose
        stream has reached the stamp (the scan and its pose travel on different subscriptions)."""
        if not self.poses or self.poses[-1][0] < stamp_ns:
            return None
        for stamp, pose in reversed(self.poses):
            if stamp <= stamp_ns:
                return pose
        return self.poses[0][1]

    def fuse_ready_scans(self) -> None:
        while self.scans:
            stamp, xyz, labels = self.scans[0]
            pose = self.pose_at(stamp)
            if pose is None:
                return  # its pose has not arrived yet
            self.scans.popleft()
            if isinstance(self.grid, ProbabilisticGrid):
                self.grid.fuse_probabilities(xyz, labels, pose, stamp_s=self.seconds(stamp))
            else:
                self.grid.fuse(xyz, labels, pose, stamp_s=self.seconds(stamp))

    def fill_from_truth(self) -> None:
        if self.truth is None or self.true_pose is None or not self.poses:
            return
        odom_pose = self.poses[-1][1]
        world_odom = compose(self.true_pose, invert(odom_pose))
        labels, origin, resolution = self.truth
        self.grid.recenter(odom_pose[0], odom_pose[1])
        self.grid.fill_from_truth(labels, origin, resolution, grid_to_truth=world_odom)

    # ----- outputs -------------------------------------------------------------------------------
    def publish_map(self, stamp_ns: int | None = None) -> None:
        stamp = self.now_ns() if stamp_ns is None else stamp_ns
        if self.p.node.source == "ground_truth":
            self.fill_from_truth()
        labels = self.grid.labels()
        extra = {}
        if self.p.memory.enabled:
            extra[STALL_MEMORY_FIELD] = self.memory.layer(
                self.grid.origin, self.grid.resolution, labels.shape, self.seconds(stamp)
            )
        msg = semantic_grid_to_msg(
            labels,
            self.grid.probabilities(),
            list(self.p.node.class_names),
            self.grid.origin,
            self.grid.resolution,
            stamp_ns=stamp,
            frame_id=self.p.node.frame_id,
            extra_fields=extra,
        )
        self.map_pub.publish(msg, stamp)
        self.info_pub.publish(
            bw.SemanticMapInfo(
                stamp_ns=stamp,
                class_names=list(self.p.node.class_names),
                unknown_label=self.p.grid.unknown_label,
                source=self.p.node.source,
            ),
            stamp,
        )
        self.last_publish_ns = stamp
        if self.quality_pub is not None:
            self.publish_quality(labels, stamp)

    def publish_quality(self, labels, stamp: int) -> None:
        """mapping/map_quality: the published map's cells against the truth, placed through the true and
        the estimated pose of the newest stamp both have (nothing until the truth map has arrived)."""
        if self.truth is None or not self.poses or not self.true_poses:
            return
        true_by_stamp = dict(self.true_poses)
        match = next(((t, pose) for t, pose in reversed(self.poses) if t in true_by_stamp), None)
        if match is None:
            return
        world_odom = compose(true_by_stamp[match[0]], invert(match[1]))
        truth_labels, origin, resolution = self.truth
        xs, ys = self.grid.cell_centers()
        result = map_quality(
            labels, truth_at_cells(xs, ys, truth_labels, origin, resolution, world_odom), self.grid.num_classes
        )
        assert self.quality_pub is not None
        self.quality_pub.publish(
            bw.MapQuality(
                stamp_ns=stamp,
                cells_in_world=result.cells_in_world,
                cells_known=result.cells_known,
                cells_correct=result.cells_correct,
                seen_fraction=result.seen_fraction,
                accuracy=result.accuracy,
                class_names=list(self.p.node.class_names),
                known_per_class=list(result.known_per_class),
                correct_per_class=list(result.correct_per_class),
            ),
            stamp,
        )

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.fuse_ready_scans()
        due = self.last_publish_ns < 0 or stamp_ns - self.last_publish_ns >= 1e9 / self.p.node.rate_hz - 1e6
        if due:
            self.publish_map(stamp_ns)

    def on_param_change(self, name: str, old, new) -> None:
        if name.startswith("grid") or name in ("node.class_names",):
            raise ValueError(f"{name} cannot change while running (restart the module with --set)")

    def counters(self) -> dict[str, int]:
        return {**self.grid.counters.as_dict(), "bad_scans": self.bad_scans}


if __name__ == "__main__":
    sys.exit(node_main(MappingNode))
