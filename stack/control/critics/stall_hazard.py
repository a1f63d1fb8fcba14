"""Path-level stall risk: the probability of stalling somewhere along each rollout.

The speed-map module sends, beside the K speed layers, K stall-hazard layers λ(p, s) in stalls per
metre driven (the model's λ(class, commanded speed) mixed over the cell's class probabilities). With
stalls a Poisson process in distance, the chance that a rollout stalls before the goal (or the horizon) is

    P = 1 − exp(−Σ_t λ(p_{t+1}, s_t) · s_t·Δ · (1 − done(x_{0:t})))

so the planner weighs the whole exposure over the horizon, not one cell's speed. Two ways to turn P
into seconds (`critic_params.stall_hazard.mode`):
  - `expected` (default): expected time lost, P · failure_cost_s (a stall costs a recovery or the trial);
  - `chance`: the chance constraint P ≤ δ as a penalty: rollouts within it cost nothing, the others
    violation_cost_s · (1 + (P − δ)/(1 − δ)) (larger excess, larger cost, so MPPI still has a direction).
Vectorised over rollouts and steps: one gather per step, like the stage-time critic.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch

from stack.control.critics import Critic, PlanningInputs, register

HAZARD_LAYER = "stall_hazard"


@dataclass
class StallHazardParams:
    mode: Literal["expected", "chance"] = "expected"
    failure_cost_s: float = 30.0  # s, time a stall costs (backing out and replanning, or the trial)
    delta: float = 0.05  # chance mode: allowed stall probability over a rollout
    violation_cost_s: float = 100.0  # chance mode: cost of a rollout over the bound
    unknown_hazard: float = 0.0  # stalls per m for cells without a hazard (unknown or off the map)

    def validate(self) -> None:
        if not 0.0 < self.delta < 1.0:
            raise ValueError("delta: must be in (0, 1)")
        for name in ("failure_cost_s", "violation_cost_s", "unknown_hazard"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0")


def stall_probability(hazard_per_m: torch.Tensor, speed: torch.Tensor, active: torch.Tensor, dt: float) -> torch.Tensor:
    """P (N,) = 1 − exp(−Σ_t λ_t·s_t·Δ over active steps), from λ (N, T) per m and s (N, T) m/s."""
    exposure = (hazard_per_m * speed).masked_fill_(~active, 0.0).sum(dim=1).mul_(dt)
    return -torch.expm1(-exposure)


@register
class StallHazard(Critic):
    """Seconds charged for the stall probability of each rollout (see the module docstring)."""

    name = "stall_hazard"
    Params = StallHazardParams
    reads_layers = (HAZARD_LAYER,)

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.lookup = None

    def update(self, inputs: PlanningInputs) -> None:
        from stack.control.costs import SpeedMapLookup  # (costs imports this package)

        hazard = inputs.extra_layers.get(HAZARD_LAYER)
        self.lookup = (
            None
            if hazard is None
            else SpeedMapLookup(
                hazard,
                inputs.origin_xy,
                inputs.resolution,
                inputs.s_max,
                unknown_speed=self.params.unknown_hazard,
                dtype=self.dtype,
                device=self.device,
            )
        )

    def probability(self, batch) -> torch.Tensor:
        """(N,) stall probability of each rollout (0 without hazard layers)."""
        traj = batch.traj
        if self.lookup is None:
            return torch.zeros(traj.x.shape[0], dtype=traj.x.dtype, device=traj.x.device)
        hazard = self.lookup.speed(traj.x, traj.y, traj.speed).to(traj.speed.dtype)
        return stall_probability(hazard, traj.speed, batch.stage_active, batch.dt)

    def cost(self, batch) -> torch.Tensor:
        p = self.params
        probability = self.probability(batch)
        if p.mode == "expected":
            return probability * (self.weight * p.failure_cost_s)
        excess = (probability - p.delta).div_(1.0 - p.delta)
        return torch.where(probability > p.delta, 1.0 + excess, torch.zeros_like(excess)) * (
            self.weight * p.violation_cost_s
        )
