"""Data-collection driver: teleop-like random wheel commands that stay inside an area.

A random walk over speed (targets drawn uniformly in [0, max_speed], reached with a limited
acceleration, so every commanded-speed bin gets data) and curvature (an Ornstein-Uhlenbeck process),
steered back toward the area centre near the boundary, and backing out when stuck (e.g. on a rigid
bush). Pure: `command(t, pose)` with a seeded generator; no simulator import.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Annotated

import numpy as np

from sim.config import POSITIVE_RANGE, Bounds
from stack.config import PosFloat, check_config


@dataclass(frozen=True)
class DriverConfig:
    """Tuning of the data-collection driver (SI units)."""

    max_speed: PosFloat = 5.4  # m/s, targets drawn in [0, max_speed] (wheel limit caps at 5)
    speed_hold: Annotated[tuple[float, float], POSITIVE_RANGE] = (1.5, 4.0)  # s a target speed is held (uniform)
    acceleration: PosFloat = 2.0  # m/s^2 ramp toward the target speed
    curvature_std: float = 0.2  # 1/m, stationary std of the curvature random walk
    curvature_tau: PosFloat = 2.0  # s, correlation time of the curvature
    max_curvature: PosFloat = 0.5  # 1/m
    margin: float = 10.0  # m from the area edge where the driver turns back
    return_speed: float = 2.0  # m/s cap while turning back toward the centre
    stuck_time: PosFloat = 3.0  # s without progress (while commanding > 0.5 m/s) = stuck; an operator
    # keeps pushing a while, and those samples are the stuck mode
    stuck_distance: float = 0.4  # m
    reverse_time: PosFloat = 1.2  # s backing out
    reverse_speed: float = 1.0  # m/s
    turn_time: float = 1.2  # s turning in place after backing out (random direction)
    turn_wheel_speed: float = 5.0  # rad/s per wheel while turning in place


class DataCollectionDriver:
    """Random smooth wheel commands in rad/s; `command(t, pose)` with pose = (x, y, yaw) in the world."""

    def __init__(
        self,
        area: Bounds,
        wheel_radius: float,
        track_width: float,
        max_wheel_speed: float,
        seed: int = 0,
        config: DriverConfig | None = None,
    ):
        self.area = tuple(float(v) for v in area)
        self.wheel_radius, self.track_width, self.max_wheel_speed = wheel_radius, track_width, max_wheel_speed
        self.config = config or DriverConfig()
        check_config(self.config)
        self.rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0xD21E]))
        self.speed = 0.0
        self.target = 0.0
        self.next_target_time = 0.0
        self.curvature = 0.0
        self.last_t: float | None = None
        self.reverse_until = -math.inf
        self.reverse_curvature = 0.0
        self.history: deque[tuple[float, float, float, float]] = deque()  # (t, x, y, commanded speed)
        self.mode = "drive"

    def _edge_distance(self, x: float, y: float) -> float:
        a = self.area
        return min(x - a[0], a[2] - x, y - a[1], a[3] - y)

    def _stuck(self, t: float, x: float, y: float) -> bool:
        c = self.config
        while self.history and self.history[0][0] < t - c.stuck_time:
            self.history.popleft()
        if not self.history or t - self.history[0][0] < 0.9 * c.stuck_time:
            return False
        moving = all(h[3] > 0.5 for h in self.history)
        return moving and math.hypot(x - self.history[0][1], y - self.history[0][2]) < c.stuck_distance

    def command(self, t: float, pose: tuple[float, float, float] | np.ndarray) -> tuple[float, float]:
        """Wheel angular velocities (left, right) in rad/s for time t (s) at the true pose (x, y, yaw)."""
        c = self.config
        x, y, yaw = float(pose[0]), float(pose[1]), float(pose[2])
        dt = 0.0 if self.last_t is None else max(0.0, t - self.last_t)
        self.last_t = t
        if t >= self.next_target_time:
            self.target = float(self.rng.uniform(0.0, c.max_speed))
            self.next_target_time = t + float(self.rng.uniform(*c.speed_hold))
        noise = float(self.rng.standard_normal())
        self.curvature += (
            -self.curvature / c.curvature_tau * dt + c.curvature_std * math.sqrt(2.0 * dt / c.curvature_tau) * noise
        )
        self.curvature = max(-c.max_curvature, min(c.max_curvature, self.curvature))

        if t < self.reverse_until:
            self.mode = "reverse"
            speed, curvature = -c.reverse_speed, 0.0
            self.speed = 0.0
            self.history.clear()
        elif t < self.reverse_until + c.turn_time:
            self.mode = "turn"
            self.speed = 0.0
            self.history.clear()
            w = math.copysign(c.turn_wheel_speed, self.reverse_curvature)
            return -w, w
        else:
            if self._stuck(t, x, y):
                self.reverse_until = t + c.reverse_time
                self.reverse_curvature = float(self.rng.choice([-1.0, 1.0])) * c.max_curvature
                self.history.clear()
                return self.command(t, pose)
            target, curvature = self.target, self.curvature
            edge = self._edge_distance(x, y)
            self.mode = "drive"
            if edge < c.margin:
                a = self.area
                to_centre = math.atan2((a[1] + a[3]) / 2 - y, (a[0] + a[2]) / 2 - x)
                error = (to_centre - yaw + math.pi) % (2 * math.pi) - math.pi
                if abs(error) > math.pi / 2:
                    # facing away from the centre near the edge: slow down, then turn in place
                    self.mode = "return"
                    self.curvature = 0.0
                    self.speed = max(0.0, self.speed - 3.0 * c.acceleration * dt)
                    if self.speed > 0.3:
                        speed, curvature = self.speed, math.copysign(c.max_curvature, error)
                    else:
                        w = math.copysign(c.turn_wheel_speed, error)
                        return -w, w
                    return self._wheels(speed, curvature)
                if abs(error) > math.pi / 6:
                    self.mode = "return"
                    target = min(target, c.return_speed)
                    curvature = math.copysign(c.max_curvature, error)
                    self.curvature = 0.0
            step = c.acceleration * dt
            self.speed += max(-step, min(step, target - self.speed))
            speed = self.speed
            self.history.append((t, x, y, speed))
        return self._wheels(speed, curvature)

    def _wheels(self, speed: float, curvature: float) -> tuple[float, float]:
        half = curvature * self.track_width / 2.0
        left = speed * (1.0 - half) / self.wheel_radius
        right = speed * (1.0 + half) / self.wheel_radius
        peak = max(abs(left), abs(right))
        if peak > self.max_wheel_speed:
            left, right = left * self.max_wheel_speed / peak, right * self.max_wheel_speed / peak
        return left, right
