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
    """Rollout states for a batch: every tensor is (N, T+1) with index 0 the start state; v, s are (N, T)."""

    x: torch.Tensor
    y: torch.Tensor
    yaw: torch.Tensor
    v: torch.Tensor       # m/s, signed forward speed during step t
    speed: torch.Tensor   # m/s, s_t = |v_t|


class DiffDriveModel:
    """Kinematic differential drive with the wheel radius and track of the shared vehicle config."""

    def __init__(self, geometry: VehicleGeometry):
        self.geometry = geometry
        self.wheel_radius = float(geometry.wheel_radius)
        self.track_width = float(geometry.track_width)

    def body_velocity(self, wheels: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """wheels[..., 2] (rad/s) → (v m/s, ω rad/s), each of shape wheels.shape[:-1]."""
        left, right = wheels[..., 0], wheels[..., 1]
        v = (0.5 * self.wheel_radius) * (left + right)
        omega = (self.wheel_radius / self.track_width) * (right - left)
        return v, omega

    def wheel_speeds(self, v: float, omega: float) -> tuple[float, float]:
        """Inverse kinematics: (v, ω) → (ωl, ωr) in rad/s."""
        half = 0.5 * omega * self.track_width
        return (v - half) / self.wheel_radius, (v + half) / self.wheel_radius

    def rollout(self, state: torch.Tensor, wheels: torch.Tensor, dt: float) -> Trajectories:
        """Integrate controls wheels[N, T, 2] from state[3] (or [N, 3]) → Trajectories with T+1 states."""
        v, omega = self.body_velocity(wheels)
        n, horizon = v.shape
        state = state.reshape(-1, 3)
        x0, y0, yaw0 = state[:, 0:1], state[:, 1:2], state[:, 2:3]
        yaw = torch.empty((n, horizon + 1), dtype=v.dtype, device=v.device)
        yaw[:, 0:1] = yaw0
        torch.cumsum(omega * dt, dim=1, out=yaw[:, 1:])
        yaw[:, 1:] += yaw0
        heading = yaw[:, :-1]
        step = v * dt
        x = torch.empty_like(yaw)
        y = torch.empty_like(yaw)
        x[:, 0:1] = x0
        y[:, 0:1] = y0
        torch.cumsum(step * torch.cos(heading), dim=1, out=x[:, 1:])
        torch.cumsum(step * torch.sin(heading), dim=1, out=y[:, 1:])
        x[:, 1:] += x0
        y[:, 1:] += y0
        return Trajectories(x=x, y=y, yaw=yaw, v=v, speed=v.abs())


def integrate_exact(state: np.ndarray, wheels: tuple[float, float], duration: float,
                    geometry: VehicleGeometry) -> np.ndarray:
    """Exact constant-twist (arc) integration of one command for `duration` s: a reference simulator step."""
    r, track = geometry.wheel_radius, geometry.track_width
    v = 0.5 * r * (wheels[0] + wheels[1])
    omega = r * (wheels[1] - wheels[0]) / track
    x, y, yaw = (float(c) for c in state)
    if abs(omega) < 1e-9:
        return np.array([x + v * np.cos(yaw) * duration, y + v * np.sin(yaw) * duration, yaw])
    yaw_next = yaw + omega * duration
    radius = v / omega
    return np.array([x + radius * (np.sin(yaw_next) - np.sin(yaw)),
                     y - radius * (np.cos(yaw_next) - np.cos(yaw)), yaw_next])
