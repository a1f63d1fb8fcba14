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
import warnings
from dataclasses import dataclass

import numpy as np
import torch

from stack.control.critics import CriticSet
from stack.control.dynamics import Trajectories


def _tensor_view(array: np.ndarray) -> torch.Tensor:
    """A float32 map as a tensor without a copy (read only: nothing writes to it); other dtypes in float64."""
    array = np.asarray(array)
    if array.dtype != np.float32:  # (also a byte-swapped float32) as before: float64
        return torch.from_numpy(np.array(array, np.float64))
    if array.flags.writeable:
        return torch.from_numpy(array)
    with warnings.catch_warnings():  # torch warns that a read-only array could be written: this one is not
        warnings.simplefilter("ignore", UserWarning)
        return torch.from_numpy(array)


def _float_at_least(value: float, dtype: torch.dtype) -> float:
    """The smallest number of `dtype` that is >= value (so `v < it` in dtype means v < value exactly)."""
    if dtype == torch.float64:
        return value
    rounded = torch.tensor(value, dtype=dtype)
    if float(rounded) < value:
        rounded = torch.nextafter(rounded, torch.tensor(math.inf, dtype=dtype))
    return float(rounded)


def _inverse_speed(padded: torch.Tensor, known: torch.Tensor, speed_eps: float, unknown_speed: float) -> torch.Tensor:
    """1 / max(S, eps) over the padded map in its dtype, with the same bits as in float64 and then rounded.

    For a float32 cell v ≥ eps, float32's 1/v is correctly rounded, and rounding 1/v to float64 first and
    then to float32 gives that same number (53 ≥ 2·24 + 2 bits: double rounding is innocuous for a
    division), so the float64 round trip was no work. Floored and unknown cells get 1/eps and
    1/max(unknown_speed, eps) from float64, and `v < eps` is decided exactly, whatever eps is."""
    inverse = torch.reciprocal(padded)
    below = padded < _float_at_least(float(speed_eps), padded.dtype)
    inverse.masked_fill_(below, 1.0 / float(speed_eps))
    inverse.masked_fill_(~known, 1.0 / max(float(unknown_speed), float(speed_eps)))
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
        speeds = speed_map if torch.is_tensor(speed_map) else _tensor_view(speed_map)
        if speeds.ndim == 2:
            speeds = speeds.unsqueeze(0)
        if speeds.ndim != 3 or min(speeds.shape) < 1:
            raise ValueError(f"speed map must be K×H×W, got shape {tuple(speeds.shape)}")
        if not resolution > 0 or not s_max > 0:
            raise ValueError("resolution and s_max must be > 0")
        self.layers, self.rows, self.cols = (int(n) for n in speeds.shape)
        # A float32 map for a float32 planner (what the speed-map module sends) is worked on in float32;
        # anything else in float64 and cast at the end, as before. The tables hold the same bits either
        # way: see _inverse_speed.
        exact = speeds.dtype == torch.float32 and dtype == torch.float32
        work_dtype = torch.float32 if exact else torch.float64
        # the border is NaN, so it is unknown like the map's own unknown cells (negative or not finite)
        padded = torch.nn.functional.pad(speeds.to(device=device, dtype=work_dtype), (1, 1, 1, 1), value=math.nan)
        self._known = torch.isfinite(padded) & (padded >= 0)
        self._padded = padded.masked_fill_(~self._known, float(unknown_speed))
        self._dtype = dtype
        self.unknown_speed = float(unknown_speed)
        if padded.numel() >= 2**24 and dtype == torch.float32:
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
        return self._padded.reshape(-1).to(self._dtype)

    @functools.cached_property
    def inverse_speed_flat(self) -> torch.Tensor:
        """1 / max(speed_flat, eps) (s/m), flat."""
        inverse = _inverse_speed(self._padded, self._known, self.speed_eps, self.unknown_speed)
        return inverse.reshape(-1).to(self._dtype)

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
    reached = torch.cumsum(near, dim=1, dtype=torch.int32) > 0  # any of x_1..x_{t+1}
    stage_active = torch.ones_like(reached)
    stage_active[:, 1:] = ~reached[:, :-1]  # none of x_1..x_t
    return stage_active, ~reached[:, -1]


def total_cost(batch: RolloutBatch, critics: CriticSet | dict[str, float]) -> torch.Tensor:
    """Summed cost (N,) of the critics (a CriticSet, or a {name: weight} table of stateless critics)."""
    if isinstance(critics, dict):
        critics = CriticSet.from_weights(critics, dtype=batch.wheels.dtype)
    return critics.cost(batch)
