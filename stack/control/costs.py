"""The paper's min-time cost as composable critics over a batch of rollouts, and the speed-map lookup.

Cost of a rollout with states x_0..x_T and controls v_0..v_{T-1} (step t drives x_t → x_{t+1}):
    C = φ(x_T) + Σ_t q_t
    q_t = s_t·Δ / S(M, p_{t+1}, s_t) · (1 − done(x_{0:t}))     stage time of step t
    φ   = ‖p_goal − p_T‖ / s_default · (1 − done(x_{0:T}))       time-to-go at the horizon
s_t = |v_t| is the speed driven during step t and p_{t+1} the cell it arrives in; done(x_{0:t}) is 1
once any state up to x_t lies within the goal tolerance, so the step that enters the goal still
counts and nothing after it does. S comes from the risk-adjusted map; unknown or out-of-map cells
give `unknown_speed` (default 0) and S is floored at `speed_eps`, so costs stay large but finite.

A critic is `f(batch, weight) -> (N,) tensor`; register it in CRITICS and give it a weight in the
config (`critics: {name: weight}`) to add a term.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from stack.control.dynamics import Trajectories


class SpeedMapLookup:
    """S(M, p, s) on a K×H×W risk-adjusted speed map, stored as inverse speed for a cheap gather.

    Rows run along y and columns along x; `origin_xy` is the world position of cell (0,0)'s corner.
    Layer k covers commanded speeds [k/K·s_max, (k+1)/K·s_max] (0-based; clamped to K−1 above s_max).
    """

    def __init__(self, speed_map: np.ndarray | torch.Tensor, origin_xy: tuple[float, float],
                 resolution: float, s_max: float, unknown_speed: float = 0.0, speed_eps: float = 0.001,
                 dtype: torch.dtype = torch.float32, device: str | torch.device = "cpu"):
        speeds = speed_map if torch.is_tensor(speed_map) else torch.from_numpy(np.array(speed_map, np.float64))
        if speeds.ndim == 2:
            speeds = speeds.unsqueeze(0)
        if speeds.ndim != 3 or min(speeds.shape) < 1:
            raise ValueError(f"speed map must be K×H×W, got shape {tuple(speeds.shape)}")
        if not resolution > 0 or not s_max > 0:
            raise ValueError("resolution and s_max must be > 0")
        speeds = speeds.to(device=device, dtype=torch.float64)
        known = torch.isfinite(speeds) & (speeds >= 0)
        speeds = torch.where(known, speeds, torch.full_like(speeds, unknown_speed))
        self.layers, self.rows, self.cols = (int(n) for n in speeds.shape)
        self.origin_x, self.origin_y = float(origin_xy[0]), float(origin_xy[1])
        self.resolution, self.s_max = float(resolution), float(s_max)
        self.speed_eps = float(speed_eps)
        outside = torch.tensor([unknown_speed], dtype=torch.float64, device=device)
        flat = torch.cat([speeds.reshape(-1), outside])
        self.speed_flat = flat.to(dtype)                                  # (K·H·W + 1,), last = outside
        self.inverse_speed_flat = (1.0 / flat.clamp_min(speed_eps)).to(dtype)
        self.outside_index = self.layers * self.rows * self.cols

    def cell_index(self, x: torch.Tensor, y: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Flat index into the map for positions and speeds of any common shape; outside → outside_index."""
        inv_res = 1.0 / self.resolution
        col = torch.floor((x - self.origin_x) * inv_res)
        row = torch.floor((y - self.origin_y) * inv_res)
        layer = torch.floor(speed * (self.layers / self.s_max)).clamp_(0, self.layers - 1)
        inside = (col >= 0) & (col < self.cols) & (row >= 0) & (row < self.rows)
        index = (layer * self.rows + row) * self.cols + col
        index = torch.where(inside, index, torch.full_like(index, self.outside_index))
        return index.long()

    def speed(self, x: torch.Tensor, y: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """S(M, p, s) in m/s (unknown/outside → unknown_speed, no eps floor)."""
        return self.speed_flat[self.cell_index(x, y, speed)]

    def inverse_speed(self, x: torch.Tensor, y: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """1 / max(S(M, p, s), eps) in s/m."""
        return self.inverse_speed_flat[self.cell_index(x, y, speed)]


@dataclass
class RolloutBatch:
    """Everything a critic may look at for N rollouts of T steps."""

    traj: Trajectories              # states (N, T+1), speeds (N, T)
    wheels: torch.Tensor            # (N, T, 2) rad/s, the (clamped) sampled controls
    dt: float
    goal_x: float
    goal_y: float
    stage_active: torch.Tensor      # (N, T) bool, 1 − done(x_{0:t})
    terminal_active: torch.Tensor   # (N,) bool, 1 − done(x_{0:T})
    speed_map: SpeedMapLookup
    s_default: float


def goal_activity(traj: Trajectories, goal_x: float, goal_y: float,
                  tolerance: float) -> tuple[torch.Tensor, torch.Tensor]:
    """(stage_active (N, T), terminal_active (N,)): False from the first state within tolerance on."""
    near = (traj.x - goal_x).square_() + (traj.y - goal_y).square_() <= tolerance * tolerance
    reached = torch.cumsum(near, dim=1, dtype=torch.int32) > 0       # reached[:, t] = done(x_{0:t})
    active = ~reached
    return active[:, :-1], active[:, -1]


def stage_time(batch: RolloutBatch, weight: float) -> torch.Tensor:
    """Σ_t s_t·Δ / S(M, p_{t+1}, s_t) over steps before the goal is reached (seconds)."""
    traj = batch.traj
    inverse = batch.speed_map.inverse_speed(traj.x[:, 1:], traj.y[:, 1:], traj.speed)
    per_step = traj.speed * inverse * batch.stage_active
    return per_step.sum(dim=1).mul_(weight * batch.dt)


def time_to_go(batch: RolloutBatch, weight: float) -> torch.Tensor:
    """‖p_goal − p_T‖ / s_default unless the rollout reached the goal (seconds)."""
    traj = batch.traj
    distance = torch.hypot(traj.x[:, -1] - batch.goal_x, traj.y[:, -1] - batch.goal_y)
    return distance * batch.terminal_active * (weight / batch.s_default)


def control_effort(batch: RolloutBatch, weight: float) -> torch.Tensor:
    """Σ_t (ωl² + ωr²)·Δ: discourages needless wheel speed (off by default)."""
    return batch.wheels.square().sum(dim=(1, 2)).mul_(weight * batch.dt)


def smoothness(batch: RolloutBatch, weight: float) -> torch.Tensor:
    """Σ_t ‖u_{t+1} − u_t‖²: discourages jerky wheel commands (off by default)."""
    return (batch.wheels[:, 1:] - batch.wheels[:, :-1]).square().sum(dim=(1, 2)).mul_(weight)


Critic = Callable[[RolloutBatch, float], torch.Tensor]

CRITICS: dict[str, Critic] = {
    "stage_time": stage_time,
    "time_to_go": time_to_go,
    "control_effort": control_effort,
    "smoothness": smoothness,
}


def total_cost(batch: RolloutBatch, weights: dict[str, float]) -> torch.Tensor:
    """Weighted sum of the configured critics → (N,)."""
    cost = torch.zeros(batch.wheels.shape[0], dtype=batch.wheels.dtype, device=batch.wheels.device)
    for name, weight in weights.items():
        if weight != 0.0:
            cost += CRITICS[name](batch, weight)
    return cost
