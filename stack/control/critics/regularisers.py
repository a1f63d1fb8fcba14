"""Control regularisers (off by default): wheel effort and command smoothness."""

from __future__ import annotations

import torch

from stack.control.critics import Critic, register


@register
class ControlEffort(Critic):
    """Σ_t (ωl² + ωr²)·Δ: discourages needless wheel speed."""

    name = "control_effort"

    def cost(self, batch) -> torch.Tensor:
        return batch.wheels.square().sum(dim=(1, 2)).mul_(self.weight * batch.dt)


@register
class Smoothness(Critic):
    """Σ_t ‖u_{t+1} − u_t‖²: discourages jerky wheel commands."""

    name = "smoothness"

    def cost(self, batch) -> torch.Tensor:
        return (batch.wheels[:, 1:] - batch.wheels[:, :-1]).square().sum(dim=(1, 2)).mul_(self.weight)
