"""Time-to-go over the speed map: the fastest time from each cell to the goal, for the end of a rollout.

The paper ends each rollout with φ = ‖p_goal − p_T‖ / s_default: straight-line distance at a small
default speed. That term dominates the stage costs (each metre closer saves 1/s_default = 2 s, while
crossing risky vegetation instead of dirt costs well under 1 s per metre), so a 5 s horizon heads
straight at the goal whatever the terrain — in our test area, through the vegetation blocks at every β.
The paper names a better cost-to-go as future work; this is the classic one: a shortest-time field
over the risk-adjusted map (each cell's best layer speed), the goal region at 0 and, for a goal beyond
the local map, the border cells seeded with the paper's straight-line term from there on. Rollouts that
end outside the map fall back to the straight-line term.

The field is computed by vectorised Bellman–Ford relaxation on a coarsened grid (8-neighbour moves):
a loop over relaxation sweeps (≈ the grid diameter), never over cells.
"""

from __future__ import annotations

import math

import numpy as np
import torch

SQRT2 = math.sqrt(2.0)


def time_to_go_field(
    best_speed: np.ndarray,
    origin_xy: tuple[float, float],
    resolution: float,
    goal_xy: tuple[float, float],
    goal_tolerance: float,
    s_default: float,
    speed_eps: float = 0.05,
    max_sweeps: int = 400,
) -> np.ndarray:
    """Shortest time (s) from every cell centre of an H×W speed grid (m/s, ≤ 0 = unknown) to the goal."""
    h, w = best_speed.shape
    cols = origin_xy[0] + (np.arange(w) + 0.5) * resolution
    rows = origin_xy[1] + (np.arange(h) + 0.5) * resolution
    cx, cy = np.meshgrid(cols, rows)
    straight = np.hypot(cx - goal_xy[0], cy - goal_xy[1])
    inverse = 1.0 / np.maximum(best_speed, speed_eps)  # s per m; unknown cells are very slow
    field = np.full((h, w), np.inf)
    field[straight <= goal_tolerance] = 0.0
    border = np.zeros((h, w), dtype=bool)
    border[0, :] = border[-1, :] = border[:, 0] = border[:, -1] = True
    # beyond the map nothing is known: from a border cell on, the paper's straight-line estimate
    field = np.where(border, np.minimum(field, straight / s_default), field)
    step = resolution
    moves = [
        (-1, 0, step),
        (1, 0, step),
        (0, -1, step),
        (0, 1, step),
        (-1, -1, step * SQRT2),
        (-1, 1, step * SQRT2),
        (1, -1, step * SQRT2),
        (1, 1, step * SQRT2),
    ]
    # cost of the move from each cell to its neighbour: half the length at each cell's speed
    inverse_padded = np.pad(inverse, 1, constant_values=np.inf)
    edge_costs = [
        0.5 * length * (inverse + inverse_padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]) for dr, dc, length in moves
    ]
    padded = np.full((h + 2, w + 2), np.inf)
    candidate = np.empty((h, w))
    for _ in range(max_sweeps):
        padded[1:-1, 1:-1] = field
        best = field.copy()
        for (dr, dc, _), cost in zip(moves, edge_costs):
            np.add(padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w], cost, out=candidate)
            np.minimum(best, candidate, out=best)
        if np.array_equal(best, field):
            break
        field = best
    return np.where(np.isfinite(field), field, straight / s_default)


class TimeToGoLookup:
    """φ(p) on a time-to-go field (torch gather); outside the field: ‖p_goal − p‖ / s_default."""

    def __init__(
        self,
        field: np.ndarray,
        origin_xy: tuple[float, float],
        resolution: float,
        goal_xy: tuple[float, float],
        s_default: float,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
    ):
        self.rows, self.cols = field.shape
        self.table = torch.as_tensor(field.reshape(-1), dtype=dtype, device=device)
        self.origin_x, self.origin_y = float(origin_xy[0]), float(origin_xy[1])
        self.resolution = float(resolution)
        self.goal_x, self.goal_y = float(goal_xy[0]), float(goal_xy[1])
        self.s_default = float(s_default)

    def __call__(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        col = torch.floor((x - self.origin_x) / self.resolution)
        row = torch.floor((y - self.origin_y) / self.resolution)
        inside = (col >= 0) & (col < self.cols) & (row >= 0) & (row < self.rows)
        index = (row.clamp(0, self.rows - 1) * self.cols + col.clamp(0, self.cols - 1)).long()
        inside_value = self.table.index_select(0, index.reshape(-1)).reshape(index.shape)
        straight = torch.hypot(x - self.goal_x, y - self.goal_y) / self.s_default
        return torch.where(inside, inside_value, straight)


def coarsen_best_speed(speed_map: np.ndarray, factor: int) -> tuple[np.ndarray, float]:
    """K×H×W risk-adjusted map → H'×W' best-layer speed, block-averaged by `factor` (unknown as 0)."""
    best = np.where(np.isfinite(speed_map), speed_map, -1.0).max(axis=0)
    best = np.where(best > 0, best, 0.0)
    if factor <= 1:
        return best, 1.0
    h, w = best.shape
    h2, w2 = h // factor, w // factor
    blocks = best[: h2 * factor, : w2 * factor].reshape(h2, factor, w2, factor)
    # the harmonic mean keeps time additive: a block's crossing time is the mean of its cells' times
    inverse = (1.0 / np.maximum(blocks, 1e-3)).mean(axis=(1, 3))
    return 1.0 / inverse, float(factor)
