"""Recovery from a stall: back out along the recent path, then hand control back to the planner.

Nav2 users expect a robot that is stuck to do something about it (its recovery behaviours: back up,
spin, clear the costmap). Here the state estimator says when the robot is stuck (a stall: wheels
turning, body still); the controller then drives backwards along the path it came by — pure pursuit
on a point `backout_distance` behind it on the recorded path, in reverse — until it has backed that far
(or `timeout_s` passed), and planning resumes from a fresh warm start. Meanwhile the mapping module has
marked the stall place as an obstacle (stack/mapping/memory.py), so the new plan goes around it.
Pure: no middleware; the node feeds poses and the estimator's stall count.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from stack.control.interface import Command, ControlStatus


@dataclass
class RecoveryConfig:
    """Backing out of a stall (configs/mppi.yaml `recovery`)."""

    enabled: bool = False
    backout_distance: float = 2.5  # m to back along the recorded path
    backout_speed: float = 1.0  # m/s while backing out
    timeout_s: float = 6.0  # s; backing out ends after this even if not far enough
    path_spacing: float = 0.2  # m between recorded path points
    path_length: float = 15.0  # m of path kept
    max_curvature: float = 1.0  # 1/m, the reverse pure pursuit's turn limit
    max_recoveries: int = 5  # per goal; beyond, the controller keeps planning (the mission times out)

    def validate(self) -> None:
        for name in ("backout_distance", "backout_speed", "timeout_s", "path_spacing", "path_length", "max_curvature"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if self.max_recoveries < 0:
            raise ValueError("max_recoveries: must be >= 0")


class Recovery:
    """Watches the stall count; while active, `command` backs the robot out (see the module docstring)."""

    def __init__(self, config: RecoveryConfig, wheel_radius: float, track_width: float, max_wheel_speed: float):
        self.config = config
        self.wheel_radius, self.track_width, self.max_wheel_speed = wheel_radius, track_width, max_wheel_speed
        self.reset()

    def reset(self) -> None:
        """Forget the path and any recovery (a new goal or trial)."""
        self.path: deque[tuple[float, float]] = deque(
            maxlen=max(2, int(self.config.path_length / self.config.path_spacing))
        )
        self.stall_count: int | None = None
        self.active = False
        self.started_s = 0.0
        self.start_xy = (0.0, 0.0)
        self.target: tuple[float, float] | None = None
        self.count = 0
        self.finished = False  # set when a back-out ends; the caller resets its planner and clears it

    def record(self, pose: tuple[float, float, float]) -> None:
        """Add the current pose to the path (every `path_spacing` m), unless backing out."""
        if self.active:
            return
        x, y = float(pose[0]), float(pose[1])
        if not self.path or math.hypot(x - self.path[-1][0], y - self.path[-1][1]) >= self.config.path_spacing:
            self.path.append((x, y))

    def on_stall_count(self, stall_count: int, now_s: float, pose: tuple[float, float, float]) -> bool:
        """The estimator's stall count; a rise starts a back-out (True when one starts)."""
        previous, self.stall_count = self.stall_count, int(stall_count)
        if previous is None or stall_count <= previous or not self.config.enabled or self.active:
            return False
        if self.count >= self.config.max_recoveries:
            return False
        self.count += 1
        self.active, self.started_s = True, now_s
        self.start_xy = (float(pose[0]), float(pose[1]))
        self.target = self._target_behind(pose)
        return True

    def _target_behind(self, pose: tuple[float, float, float]) -> tuple[float, float]:
        """The path point `backout_distance` back along the recorded path (straight back without a path)."""
        need = self.config.backout_distance
        x, y = float(pose[0]), float(pose[1])
        walked, last = 0.0, (x, y)
        for point in reversed(self.path):
            walked += math.hypot(point[0] - last[0], point[1] - last[1])
            last = point
            if walked >= need:
                return point
        if walked > 0.5 * need:
            return last
        return x - need * math.cos(pose[2]), y - need * math.sin(pose[2])

    def command(self, pose: tuple[float, float, float], now_s: float) -> Command | None:
        """Reverse wheel command while backing out; None when not recovering (the planner drives)."""
        if not self.active:
            return None
        cfg = self.config
        x, y, yaw = (float(v) for v in pose)
        backed = math.hypot(x - self.start_xy[0], y - self.start_xy[1])
        assert self.target is not None
        to_target = math.hypot(self.target[0] - x, self.target[1] - y)
        if backed >= cfg.backout_distance or to_target < 0.3 or now_s - self.started_s > cfg.timeout_s:
            self.active, self.finished = False, True
            self.path.clear()
            return None
        # target in the body frame; the reverse arc through it (pure pursuit, v < 0: ω = v·κ)
        dx, dy = self.target[0] - x, self.target[1] - y
        c, s = math.cos(yaw), math.sin(yaw)
        tx, ty = c * dx + s * dy, -s * dx + c * dy
        curvature = float(np.clip(2.0 * ty / max(tx * tx + ty * ty, 1e-6), -cfg.max_curvature, cfg.max_curvature))
        v = -cfg.backout_speed
        omega = v * curvature
        left = (v - omega * self.track_width / 2.0) / self.wheel_radius
        right = (v + omega * self.track_width / 2.0) / self.wheel_radius
        scale = max(1.0, abs(left) / self.max_wheel_speed, abs(right) / self.max_wheel_speed)
        return Command(
            left / scale,
            right / scale,
            ControlStatus.RECOVERING,
            f"stall {self.count}: backing out {backed:.1f}/{cfg.backout_distance:.1f} m",
        )
