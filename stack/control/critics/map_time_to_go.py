"""Time-to-go over the risk-adjusted map (stack/control/costtogo.py) at the end of each rollout.

The critic owns the shortest-time field: it is rebuilt lazily, on the first batch after the map or the
goal changed, on cells `coarsening` times coarser than the map. Rollouts that end outside the field, or
while there is no field, get the paper's straight-line term.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from stack.control.costtogo import TimeToGoLookup, coarsen_best_speed, time_to_go_field
from stack.control.critics import Critic, PlanningInputs, register
from stack.control.critics.paper import straight_time_to_go


@dataclass
class MapTimeToGoParams:
    coarsening: int | None = None  # field cells per map cell side; None = mppi.time_to_go_coarsening

    def validate(self) -> None:
        if self.coarsening is not None and self.coarsening < 1:
            raise ValueError("coarsening: must be >= 1")


@register
class MapTimeToGo(Critic):
    """Shortest time to the goal over the map from p_T unless the rollout reached the goal (seconds)."""

    name = "map_time_to_go"
    Params = MapTimeToGoParams

    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.inputs: PlanningInputs | None = None
        self.lookup: TimeToGoLookup | None = None

    def update(self, inputs: PlanningInputs) -> None:
        self.inputs, self.lookup = inputs, None

    def field(self) -> TimeToGoLookup | None:
        """The field for the current map and goal (None without either)."""
        inputs = self.inputs
        if inputs is None or inputs.goal is None:
            return None
        if self.lookup is None:
            factor = max(1, self.params.coarsening or self.mppi.time_to_go_coarsening)
            best, _ = coarsen_best_speed(inputs.layers, factor)
            resolution = inputs.resolution * factor
            field = time_to_go_field(
                best, inputs.origin_xy, resolution, inputs.goal, self.mppi.goal_tolerance, self.mppi.s_default
            )
            self.lookup = TimeToGoLookup(
                field, inputs.origin_xy, resolution, inputs.goal, self.mppi.s_default, self.dtype, self.device
            )
        return self.lookup

    def cost(self, batch) -> torch.Tensor:
        lookup = self.field()
        if lookup is None:
            return straight_time_to_go(batch, self.weight)
        traj = batch.traj
        return lookup(traj.x[:, -1], traj.y[:, -1]) * batch.terminal_active * self.weight
