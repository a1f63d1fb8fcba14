"""The paper's min-time cost (Cai et al. 2022, eq. 5): stage time + straight-line time-to-go.

q_t = s_t·Δ / S(M, p_{t+1}, s_t) · (1 − done(x_{0:t}))     stage time of step t
φ   = ‖p_goal − p_T‖ / s_default · (1 − done(x_{0:T}))       time-to-go at the horizon
"""

from __future__ import annotations

import torch

from stack.control.critics import Critic, register


@register
class StageTime(Critic):
    """Σ_t s_t·Δ / S(M, p_{t+1}, s_t) over steps before the goal is reached (seconds)."""

    name = "stage_time"

    def cost(self, batch) -> torch.Tensor:
        traj = batch.traj
        per_step = batch.speed_map.inverse_speed(traj.x, traj.y, traj.speed).mul_(traj.speed)
        per_step.masked_fill_(~batch.stage_active, 0.0)
        return per_step.sum(dim=1).mul_(self.weight * batch.dt)


def straight_time_to_go(batch, weight: float) -> torch.Tensor:
    """‖p_goal − p_T‖ / s_default unless the rollout reached the goal (seconds)."""
    traj = batch.traj
    distance = torch.hypot(traj.x[:, -1] - batch.goal_x, traj.y[:, -1] - batch.goal_y)
    return distance * batch.terminal_active * (weight / batch.s_default)


@register
class TimeToGo(Critic):
    """The paper's terminal term φ = ‖p_goal − p_T‖ / s_default (seconds)."""

    name = "time_to_go"

    def cost(self, batch) -> torch.Tensor:
        return straight_time_to_go(batch, self.weight)
