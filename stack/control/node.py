"""Controller module: estimated pose (`pose_topic`: estimation/pose in the launch files, sim/odom without
an estimator) + risk-adjusted speed map (speedmap/speed_map) + goal
(mission/goal) → wheel commands (control/wheel_cmd) at 20 Hz (realtime) or once per tick (lockstep).

Thin adapter over the planners in stack/control (MPPI by default, A* + pure pursuit as a baseline).
A stale pose or map stops the robot and the controller state says why; the goal reached → stop.
The `reset` service forgets everything of the last run (planner warm start and random stream, goal,
pose, map), so the next trial starts as from a fresh node.
"""

from __future__ import annotations

import math
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from stack.config import load_vehicle_geometry
from stack.control.baselines import make_controller
from stack.control.config import ControllerConfig
from stack.control.interface import ControlStatus
from stack.control.recovery import Recovery
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import InsaneMessage, finite_coord, stamp_ns
from stack.msgs.geometry import pose_from_msg
from stack.msgs.scene import lines_update
from stack.msgs.trialtime import TrialSeconds
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received

POSE_TOPICS = ("sim/odom", "estimation/pose")
TRIAL_PARAMS = ("pose_topic", "recovery.enabled", "mppi.critics")  # a trial's reset may set these


class ControllerNode(Node):
    module = "control"
    Params = ControllerConfig
    trial_reset = False

    def setup(self) -> None:
        # one MPPI batch is too small to gain from threads (bench mppi), and trials run side by side
        torch.set_num_threads(int(os.environ.get("BW_TORCH_THREADS", "1")))
        self.geometry = load_vehicle_geometry()
        self.reset_state()
        self.bad_maps = 0
        self.cmd_pub = self.publisher("wheel_cmd")
        self.state_pub = self.publisher("state")
        self.traj_pub = self.publisher("trajectory")
        self.rollout_pub = self.publisher("rollouts")
        for topic in POSE_TOPICS:  # both: a trial may switch (reset {pose_topic}); the other one is ignored
            self.subscribe(topic, self._pose_handler(topic))
        self.subscribe("speedmap/speed_map", self.on_map)
        self.subscribe("mission/goal", self.on_goal)
        self.subscribe("estimation/state", self.on_estimator_state)  # stalls (used with recovery on)
        self.service("reset", self.on_reset)
        if not self.lockstep:
            self.every(1.0 / self.p.rate_hz, self.control_step)

    def reset_state(self) -> None:
        """A new planner (seeded from the node name, as at start) and no pose, map or goal."""
        self.controller = make_controller(self.p, self.geometry, seed=int.from_bytes(self.name.encode()[:4], "little"))
        g = self.geometry
        self.recovery = Recovery(self.p.recovery, g.wheel_radius, g.track_width, g.max_wheel_speed)
        self.pose: tuple[float, float, float] | None = None
        self.pose_stamp: float | None = None
        self.map_stamp: float | None = None
        self.last_visual = -1e18
        self.seconds = TrialSeconds()  # stamps as the trial's seconds (stack/msgs/trialtime.py)

    def on_reset(self, request: dict) -> dict:
        """A new trial; {pose_topic, recovery.enabled, mppi.critics} where given (parameter events) apply."""
        unknown = sorted(set(request) - set(TRIAL_PARAMS))
        if unknown:
            return {"ok": False, "error": f"reset takes {list(TRIAL_PARAMS)}, not {unknown}"}
        self.trial_reset = True  # these planner parameters apply now: the planner is rebuilt below
        try:
            for name in TRIAL_PARAMS:
                if name in request and request[name] != self.params.get(name):
                    ok, reason = self.set_param(name, request[name], source="trial")
                    if not ok:
                        return {"ok": False, "error": reason}
        finally:
            self.trial_reset = False
        self.reset_state()
        return {"ok": True}

    def _pose_handler(self, topic: str) -> Callable[[Any, Received], None]:
        """on_pose for `topic` while it is the configured pose topic; the other pose topic is ignored."""

        def handle(msg: Any, info: Received) -> None:
            if topic == self.p.pose_topic:
                self.on_pose(msg, info)

        return handle

    def on_pose(self, msg, info: Received) -> None:
        stamp = stamp_ns(msg.timestamp, f"{self.p.pose_topic} timestamp")
        pose = pose_from_msg(msg)
        if not np.all(np.isfinite(pose)):
            raise InsaneMessage(f"pose {pose} is not finite")
        finite_coord(pose[0], "pose x"), finite_coord(pose[1], "pose y")
        self.pose, self.pose_stamp = pose, self.seconds(self.received_stamp(stamp))

    def on_map(self, msg, info: Received) -> None:
        try:
            stamp = stamp_ns(msg.timestamp, "speed map timestamp")
            self.controller.set_map_from_msg(msg)  # the planner ignores 'ood'
        except ValueError:
            self.bad_maps += 1
            raise  # counted and logged (once per period) as a rejection on the topic
        self.map_stamp = self.seconds(self.received_stamp(stamp))

    def on_goal(self, msg: bw.Goal, info: Received) -> None:
        # frame "none" clears the goal (the mission has none); any other goal must be a real place
        goal = None if msg.frame_id == "none" else (finite_coord(msg.x, "goal x"), finite_coord(msg.y, "goal y"))
        if goal != self.controller.goal:
            self.controller.set_goal(goal)
            self.controller.reset()
            self.recovery.reset()

    def on_estimator_state(self, msg: bw.EstimatorState, info: Received) -> None:
        pose = (finite_coord(msg.x, "estimator x"), finite_coord(msg.y, "estimator y"), msg.yaw)
        if not math.isfinite(msg.yaw):
            raise InsaneMessage(f"estimator yaw {msg.yaw} is not finite")
        if self.recovery.on_stall_count(msg.stall_count, self.seconds(msg.stamp_ns), pose):
            self.log.info("stall %d detected at (%.1f, %.1f): backing out", self.recovery.count, pose[0], pose[1])

    def control_step(self, stamp_ns: int | None = None) -> None:
        stamp = self.now_ns() if stamp_ns is None else stamp_ns
        t0 = time.perf_counter()
        state = self.pose if self.pose is not None else (0.0, 0.0, 0.0)
        now = self.seconds(stamp)
        command = self.recovery_command(state, now)
        if command is None:
            command = self.controller.command(state, now, self.pose_stamp, self.map_stamp)
        # the planner computes in float32: clip in float64 so the limits hold exactly on the wire
        limit = self.geometry.max_wheel_speed
        left, right = (float(np.clip(w, -limit, limit)) for w in command.wheels)
        self.cmd_pub.publish(bw.WheelCommand(stamp_ns=stamp, left=left, right=right), stamp)
        moving = not command.is_stop
        label = str(command.status) if command.status == ControlStatus.RECOVERING or not moving else "driving"
        self.state_pub.publish(
            bw.ControllerStatus(
                stamp_ns=stamp, state=label, reason=command.reason, compute_ms=(time.perf_counter() - t0) * 1e3
            ),
            stamp,
        )
        if self.p.visual_rate_hz > 0 and stamp - self.last_visual >= 1e9 / self.p.visual_rate_hz:
            self.last_visual = stamp
            self.publish_visuals(stamp)

    def recovery_command(self, state: tuple[float, float, float], now: float):
        """The back-out command while recovering from a stall (a stale pose stops it too); None otherwise."""
        if not self.p.recovery.enabled or self.pose is None:
            return None
        self.recovery.record(state)
        command = self.recovery.command(state, now)
        if self.recovery.finished:  # backed out: plan afresh (the old plan led into the stall)
            self.recovery.finished = False
            self.controller.reset()
        if command is not None:
            stale = self.controller.guard.check(now, self.pose_stamp, self.map_stamp or now)
            return stale or command
        return None

    def publish_visuals(self, stamp: int) -> None:
        traj = self.controller.optimal_trajectory()
        if traj is not None:
            self.traj_pub.publish(
                lines_update("mppi_trajectory", "odom", [traj], stamp, (0.1, 0.4, 1.0, 1.0), 0.08), stamp
            )
        rollouts = self.controller.rollouts()
        if rollouts is not None and len(rollouts):
            self.rollout_pub.publish(
                lines_update("mppi_rollouts", "odom", list(rollouts), stamp, (1.0, 0.6, 0.1, 0.35), 0.02), stamp
            )

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.control_step(stamp_ns)

    def on_param_change(self, name: str, old, new) -> None:
        if self.trial_reset and name in TRIAL_PARAMS:
            return  # the reset that set it rebuilds the planner
        # The planner is built at start; a different planner is a module swap (`bushwhack swap control ...`).
        raise ValueError(f"{name}: planner parameters apply at start; restart or swap the module")


if __name__ == "__main__":
    sys.exit(node_main(ControllerNode))
