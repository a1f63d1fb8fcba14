"""Differential-drive motion model on wheel speeds, batched over rollouts and time steps.

State (x, y, yaw) in m, m, rad; control (ω_left, ω_right) wheel angular velocities in rad/s.
v = r·(ωl + ωr)/2, ω = r·(ωr − ωl)/track. Forward Euler with step Δ:
    yaw_{t+1} = yaw_t + ω_t·Δ,   x_{t+1} = x_t + v_t·cos(yaw_t)·Δ,   y_{t+1} = y_t + v_t·sin(yaw_t)·Δ.
Because yaw_t depends only on earlier controls, the whole horizon integrates with cumulative sums
(exactly the Euler recursion, no Python loop over time).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from stack.config import VehicleGeometry


@dataclass
class Trajectories:
    """Rollouts of N control sequences of T steps from one start state.

    x, y, yaw are (N, T): the states x_1..x_T *after* each step (contiguous, what the costs read);
    v and speed are (N, T): the signed forward speed and s_t = |v_t| during step t; start is (3,).
    """

    start: torch.Tensor
    x: torch.Tensor
    y: torch.Tensor
    yaw: torch.Tensor
    v: torch.Tensor
    speed: torch.Tensor

    def states(self) -> torch.Tensor:
        """(N, T+1, 3) states including the start (for visualisation)."""
        n = self.x.shape[0]
        body = torch.stack([self.x, self.y, self.yaw], dim=-1)
        return torch.cat([self.start.reshape(1, 1, 3).expand(n, 1, 3), body], dim=1)


class DiffDriveModel:
    """Kinematic differential drive with the wheel radius and track of the shared vehicle config."""

    def __init__(self, geometry: VehicleGeometry):
        self.geometry = geometry
        self.wheel_radius = float(geometry.wheel_radius)
        self.track_width = float(geometry.track_width)

    def body_velocity(self, wheels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """wheels[..., 2] (rad/s) → (v m/s, ω rad/s), each of shape wheels.shape[:-1]."""
        left, right = wheels[..., 0], wheels[..., 1]
        v = (left + right).mul_(0.5 * self.wheel_radius)
        omega = (right - left).mul_(self.wheel_radius / self.track_width)
        return v, omega

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """Inverse kinematics: (v, ω) → (ωl, ωr) in rad/s."""
        half = 0.5 * omega * self.track_width
        return (v - half) / self.wheel_radius, (v + half) / self.wheel_radius

    def rollout(self, start: torch.Tensor, wheels: torch.Tensor, dt: float) -> Trajectories:
        """Integrate controls wheels[N, T, 2] (rad/s) from start (x, y, yaw) with Euler steps of dt s."""
        v, omega = self.body_velocity(wheels)
        start = start.reshape(3).to(dtype=v.dtype, device=v.device)
        x0, y0, yaw0 = (float(c) for c in start.tolist())
        turn = omega.mul_(dt)  # Δyaw of each step
        yaw = torch.cumsum(turn, dim=1).add_(yaw0)  # yaw_{t+1}
        heading = yaw - turn  # yaw_t, the heading during step t
        step = v * dt
        x = torch.cumsum(step * torch.cos(heading), dim=1).add_(x0)
        y = torch.cumsum(step.mul_(torch.sin(heading)), dim=1).add_(y0)
        return Trajectories(start=start, x=x, y=y, yaw=yaw, v=v, speed=v.abs())


def integrate_exact(
    state: np.ndarray, wheels: tuple[float, float], duration: float, geometry: VehicleGeometry
) -> np.ndarray:
    """Exact constant-twist (arc) integration of one command for `duration` s: a reference simulator step."""
    r, track = geometry.wheel_radius, geometry.track_width
    v = 0.5 * r * (wheels[0] + wheels[1])
    omega = r * (wheels[1] - wheels[0]) / track
    x, y, yaw = (float(c) for c in state)
    if abs(omega) < 1e-9:
        return np.array([x + v * np.cos(yaw) * duration, y + v * np.sin(yaw) * duration, yaw])
    yaw_next = yaw + omega * duration
    radius = v / omega
    return np.array(
        [x + radius * (np.sin(yaw_next) - np.sin(yaw)), y - radius * (np.cos(yaw_next) - np.cos(yaw)), yaw_next]
    )
