"""The paper's min-time cost as composable critics over a batch of rollouts, and the speed-map lookup.

Cost of a rollout with states x_0..x_T and controls v_0..v_{T-1} (step t drives x_t → x_{t+1}):
    C = φ(x_T) + Σ_t q_t
    q_t = s_t·Δ / S(M, p_{t+1}, s_t) · (1 − done(x_{0:t}))     stage time of step t
    φ   = ‖p_goal − p_T‖ / s_default · (1 − done(x_{0:T}))       time-to-go at the horizon
s_t = |v_t| is the speed driven during step t and p_{t+1} the cell it arrives in; done(x_{0:t}) is 1
once any state up to x_t lies within the goal tolerance, so the step that enters the goal still
counts and nothing after it does. S comes from the risk-adjusted map; unknown or out-of-map cells
give `unknown_speed` (default 0) and S is floored at `speed_eps`, so costs stay large but finite.

The critics themselves are objects in stack/control/critics/ (one file each, registered by name,
owning their parameters and precomputed state); the config gives them weights (`critics: {name: weight}`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
import torch

from stack.control.critics import CriticSet
from stack.control.dynamics import Trajectories


def _as_work_array(speed_map: np.ndarray | torch.Tensor, dtype: torch.dtype) -> np.ndarray:
    """The map as a numpy array to build the tables from, without a copy where that is exact: a float32
    map for a float32 planner stays float32 (what the speed-map module sends); anything else is float64."""
    array = speed_map.detach().cpu().numpy() if torch.is_tensor(speed_map) else np.asarray(speed_map)
    if array.dtype == np.float32 and dtype == torch.float32:
        return array
    return np.asarray(array, np.float64)


def _padded_speeds(speeds: np.ndarray, unknown_speed: float) -> tuple[np.ndarray, np.ndarray]:
    """(K×(H+2)×(W+2) speeds with a one-cell border, unknown cells and border = unknown_speed; the
    K×H×W mask of known cells: finite and ≥ 0). Leaves `speeds` as it is (it may be a read-only view)."""
    with np.errstate(invalid="ignore"):
        known = np.isfinite(speeds) & (speeds >= 0)
    layers, rows, cols = speeds.shape
    padded = np.full((layers, rows + 2, cols + 2), unknown_speed, dtype=speeds.dtype)
    np.copyto(padded[:, 1:-1, 1:-1], speeds, where=known)
    return padded, known


def _inverse_speeds(padded: np.ndarray, known: np.ndarray, speed_eps: float, unknown_speed: float) -> np.ndarray:
    """1 / max(S, eps) over the padded map, in its dtype, with the bits of doing it in float64 and rounding.

    For float32 v, float32's 1/v is correctly rounded, and 1/v rounded to float64 and then to float32 is
    that same number (53 ≥ 2·24 + 2 bits: double rounding is innocuous for a division), so a float64
    round trip was no work. The floor is min(1/v, 1/eps) with 1/eps from float64: rounding is monotone,
    so that is 1/eps exactly where v < eps and 1/v elsewhere, with no mask."""
    work = padded.dtype.type
    with np.errstate(divide="ignore"):
        inverse = np.reciprocal(padded)  # v = 0 → inf → floored below
    np.minimum(inverse, work(1.0 / speed_eps), out=inverse)
    if work(unknown_speed) != unknown_speed:  # not exact in float32: unknown cells from float64 too
        unknown = np.ones(padded.shape, dtype=bool)
        unknown[:, 1:-1, 1:-1] = ~known
        inverse[unknown] = work(1.0 / max(unknown_speed, speed_eps))
    return inverse


class SpeedMapLookup:
    """S(M, p, s) on a K×H×W risk-adjusted speed map, stored as inverse speed for a cheap gather.

    Rows run along y and columns along x; `origin_xy` is the world position of cell (0,0)'s corner.
    Layer k covers commanded speeds [k/K·s_max, (k+1)/K·s_max] (0-based; clamped to K−1 above s_max).
    The map is padded with a one-cell border holding the out-of-map value, so a lookup is a clamp of
    the cell coordinates and one gather, with no masks.
    """

    def __init__(
        self,
        speed_map: np.ndarray | torch.Tensor,
        origin_xy: tuple[float, float],
        resolution: float,
        s_max: float,
        unknown_speed: float = 0.0,
        speed_eps: float = 0.001,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device = "cpu",
    ):
        speeds = _as_work_array(speed_map, dtype)
        if speeds.ndim == 2:
            speeds = speeds[None]
        if speeds.ndim != 3 or min(speeds.shape) < 1:
            raise ValueError(f"speed map must be K×H×W, got shape {tuple(speeds.shape)}")
        if not resolution > 0 or not s_max > 0:
            raise ValueError("resolution and s_max must be > 0")
        self.layers, self.rows, self.cols = (int(n) for n in speeds.shape)
        # the tables are built in numpy (its masks and selections are several times faster than torch's
        # on CPU at these sizes) and handed to torch without a copy
        padded, self._known = _padded_speeds(speeds, float(unknown_speed))
        self._padded = padded
        self._dtype, self._device = dtype, torch.device(device)
        self.unknown_speed = float(unknown_speed)
        if padded.size >= 2**24 and dtype == torch.float32:
            dtype_index = torch.float64  # flat indices must stay exact
        else:
            dtype_index = dtype
        self._index_dtype = dtype_index
        self.origin_x, self.origin_y = float(origin_xy[0]), float(origin_xy[1])
        self.resolution, self.s_max = float(resolution), float(s_max)
        self.speed_eps = float(speed_eps)
        # cell coordinate + 1 (the border) = position * scale + offset, clamped to [0, W+1] / [0, H+1]
        self._scale = 1.0 / self.resolution
        self._col_offset = 1.0 - self.origin_x * self._scale
        self._row_offset = 1.0 - self.origin_y * self._scale
        self._row_stride = float(self.cols + 2)
        self._layer_stride = float((self.rows + 2) * (self.cols + 2))

    # Each table is built on first use: the stall-hazard lookup reads only speeds, the stage time only
    # inverse speeds.
    @functools.cached_property
    def speed_flat(self) -> torch.Tensor:
        """K·(H+2)·(W+2) speeds (m/s) of the padded map, flat; unknown cells hold unknown_speed."""
        return torch.from_numpy(self._padded.reshape(-1)).to(device=self._device, dtype=self._dtype)

    @functools.cached_property
    def inverse_speed_flat(self) -> torch.Tensor:
        """1 / max(speed_flat, eps) (s/m), flat."""
        inverse = _inverse_speeds(self._padded, self._known, self.speed_eps, self.unknown_speed)
        return torch.from_numpy(inverse.reshape(-1)).to(device=self._device, dtype=self._dtype)

    def cell_index(self, x: torch.Tensor, y: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """Flat index into the padded map (int64, shape of x) for positions (m) and speeds (m/s)."""
        x, y, speed = (t.to(self._index_dtype) for t in (x, y, speed))
        col = (x * self._scale).add_(self._col_offset).clamp_(0.0, self.cols + 1).floor_()
        row = (y * self._scale).add_(self._row_offset).clamp_(0.0, self.rows + 1).floor_()
        layer = (speed * (self.layers / self.s_max)).clamp_(0.0, self.layers - 1).floor_()
        index = layer.mul_(self._layer_stride).add_(row.mul_(self._row_stride)).add_(col)
        return index.long()

    def _gather(self, table: torch.Tensor, x: torch.Tensor, y: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        index = self.cell_index(x, y, speed)
        return table.index_select(0, index.reshape(-1)).reshape(index.shape)

    def speed(self, x: torch.Tensor, y: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """S(M, p, s) in m/s (unknown/outside → unknown_speed, no eps floor)."""
        return self._gather(self.speed_flat, x, y, speed)

    def inverse_speed(self, x: torch.Tensor, y: torch.Tensor, speed: torch.Tensor) -> torch.Tensor:
        """1 / max(S(M, p, s), eps) in s/m."""
        return self._gather(self.inverse_speed_flat, x, y, speed)


@dataclass
class RolloutBatch:
    """Everything a critic may look at for N rollouts of T steps."""

    traj: Trajectories  # states after each step (N, T), speeds (N, T)
    wheels: torch.Tensor  # (N, T, 2) rad/s, the (clamped) sampled controls
    dt: float
    goal_x: float
    goal_y: float
    stage_active: torch.Tensor  # (N, T) bool, 1 − done(x_{0:t})
    terminal_active: torch.Tensor  # (N,) bool, 1 − done(x_{0:T})
    speed_map: SpeedMapLookup
    s_default: float


def goal_activity(
    traj: Trajectories, goal_x: float, goal_y: float, tolerance: float, max_travel: float = math.inf
) -> tuple[torch.Tensor, torch.Tensor]:
    """(stage_active (N, T), terminal_active (N,)): False from the first state within tolerance on.

    `max_travel` (m, the farthest any rollout can get) lets a goal out of reach skip the test exactly.
    """
    start_x, start_y = (float(c) for c in traj.start[:2].tolist())
    start_distance = math.hypot(start_x - goal_x, start_y - goal_y)
    if start_distance <= tolerance:  # x_0 already there
        inactive = torch.zeros_like(traj.x, dtype=torch.bool)
        return inactive, inactive[:, -1]
    if start_distance > max_travel + tolerance:  # nobody gets there
        active = torch.ones_like(traj.x, dtype=torch.bool)
        return active, active[:, -1]
    dx = traj.x - goal_x
    dy = traj.y - goal_y
    near = dx.square_().add_(dy.square_()) <= tolerance * tolerance  # near x_{t+1}
    if not bool(near.any()):  # nobody got there after all: as above, without the running test
        active = torch.ones_like(near)
        return active, active[:, -1]
    reached = torch.cumsum(near, dim=1, dtype=torch.int32) > 0  # any of x_1..x_{t+1}
    stage_active = torch.ones_like(reached)
    stage_active[:, 1:] = ~reached[:, :-1]  # none of x_1..x_t
    return stage_active, ~reached[:, -1]


def total_cost(batch: RolloutBatch, critics: CriticSet | dict[str, float]) -> torch.Tensor:
    """Summed cost (N,) of the critics (a CriticSet, or a {name: weight} table of stateless critics)."""
    if isinstance(critics, dict):
        critics = CriticSet.from_weights(critics, dtype=batch.wheels.dtype)
    return critics.cost(batch)
