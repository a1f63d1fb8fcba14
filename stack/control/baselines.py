"""Baselines for comparisons, selected by `planner:` in configs/mppi.yaml (see `make_controller`).

- Risk baselines β = 0 (mean speed only) and β = 1 (CVaR only) are *speed-map settings*, not planners:
  set the speed-map module's `beta` and run the same planner; `RISK_BASELINES` names them.
- `AStarController`: a classic non-sampling planner. A* (8-connected) on the risk-adjusted map with
  edge cost = length / speed (time), the cell speed being the best layer's risk-adjusted speed, and a
  pure-pursuit follower that turns the path into wheel commands at that layer's commanded speed.
  Same interface as MppiController (set_map, set_goal, step, command, reset, optimal_trajectory).
"""

from __future__ import annotations

import heapq
import math

import numpy as np

from stack.config import VehicleGeometry
from stack.control.config import AStarConfig, ControllerConfig, StaleConfig
from stack.control.dynamics import DiffDriveModel
from stack.control.interface import Command, ControllerBase, ControlStatus, stop
from stack.control.mppi import MppiController

RISK_BASELINES: dict[str, float] = {"mean_only": 0.0, "cvar_only": 1.0}  # speed-map beta values

_NEIGHBOURS = [(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)]


def best_layer_speeds(speed_map: np.ndarray, s_max: float, unknown_speed: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Per cell: (best risk-adjusted speed over layers, commanded speed of that layer), both H×W in m/s.

    The commanded speed is layer k's centre, (k + 0.5)/K·s_max (0-based k), like the speed-map module.
    """
    speeds = np.asarray(speed_map, dtype=np.float64)
    if speeds.ndim == 2:
        speeds = speeds[None]
    speeds = np.where(np.isfinite(speeds) & (speeds >= 0), speeds, unknown_speed)
    layers = speeds.shape[0]
    best = layers - 1 - speeds[::-1].argmax(axis=0)  # ties → the faster commanded speed
    commanded = (best + 0.5) / layers * s_max
    return speeds.max(axis=0), commanded


def astar(
    traversal_time: np.ndarray, start: tuple[int, int], goal: tuple[int, int], min_time_per_cell: float
) -> list[tuple[int, int]] | None:
    """A* over an 8-connected grid; traversal_time[r, c] = s/cell (inf = blocked) → cell path or None.

    An edge costs length × mean of its two cells' traversal times; diagonal moves may not cut a blocked
    corner. The heuristic (Euclidean cells × the cheapest cell time) is admissible, so the path is
    time-optimal. The search is a priority queue, one expansion at a time by nature.
    """
    rows, cols = traversal_time.shape
    cost = traversal_time.tolist()
    if not math.isfinite(cost[goal[0]][goal[1]]):
        return None
    g_score = {start: 0.0}
    parent: dict[tuple[int, int], tuple[int, int]] = {}
    closed: set[tuple[int, int]] = set()
    heap = [(0.0, 0.0, start)]
    gr, gc = goal
    while heap:
        _, g_here, cell = heapq.heappop(heap)
        if cell in closed:
            continue
        if cell == goal:
            path = [cell]
            while path[-1] in parent:
                path.append(parent[path[-1]])
            return path[::-1]
        closed.add(cell)
        r, c = cell
        t_here = cost[r][c] if math.isfinite(cost[r][c]) else min_time_per_cell  # start may be blocked
        for dr, dc in _NEIGHBOURS:
            nr, nc = r + dr, c + dc
            if not (0 <= nr < rows and 0 <= nc < cols) or (nr, nc) in closed:
                continue
            t_next = cost[nr][nc]
            if not math.isfinite(t_next):
                continue
            if dr and dc and not (math.isfinite(cost[r][nc]) and math.isfinite(cost[nr][c])):
                continue
            step = math.sqrt(2.0) if dr and dc else 1.0
            g_next = g_here + step * 0.5 * (t_here + t_next)
            if g_next < g_score.get((nr, nc), math.inf):
                g_score[(nr, nc)] = g_next
                parent[(nr, nc)] = cell
                h = math.hypot(gr - nr, gc - nc) * min_time_per_cell
                heapq.heappush(heap, (g_next + h, g_next, (nr, nc)))
    return None


def inflate(blocked: np.ndarray, radius_cells: float) -> np.ndarray:
    """Cells within `radius_cells` of a blocked cell (vectorised: one shifted OR per disk offset)."""
    reach = int(math.floor(radius_cells))
    if reach < 1:
        return blocked.copy()
    rows, cols = blocked.shape
    padded = np.pad(blocked, reach, constant_values=False)
    out = np.zeros_like(blocked)
    for dr in range(-reach, reach + 1):
        for dc in range(-reach, reach + 1):
            if dr * dr + dc * dc <= radius_cells * radius_cells:
                out |= padded[reach + dr : reach + dr + rows, reach + dc : reach + dc + cols]
    return out


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


class AStarController(ControllerBase):
    """A* on the risk-adjusted map + pure pursuit → wheel speeds (rad/s)."""

    def __init__(
        self,
        config: AStarConfig,
        geometry: VehicleGeometry,
        stale: StaleConfig | None = None,
        control_period: float = 0.05,
        turn_rate: float = 1.0,
    ):
        stale = stale or StaleConfig()
        super().__init__(stale.pose_timeout, stale.map_timeout, config.goal_tolerance)
        self.config = config
        self.geometry = geometry
        self.model = DiffDriveModel(geometry)
        self.control_period = float(control_period)
        self.turn_rate = float(turn_rate)
        self._replan_every = max(1, round(config.replan_period / self.control_period))
        self._speeds: np.ndarray | None = None
        self._commanded: np.ndarray | None = None
        self._origin = (0.0, 0.0)
        self._resolution = 1.0
        self.path: np.ndarray | None = None  # (N, 2) world xy, ends at the goal
        self._progress = 0
        self._steps_since_plan = 0
        self._needs_plan = True

    def set_map(
        self,
        speed_map: np.ndarray,
        origin_xy: tuple[float, float],
        resolution: float,
        s_max: float,
        extra_layers: dict[str, np.ndarray] | None = None,
    ) -> None:
        """Use a new K×H×W risk-adjusted speed map; the next step replans."""
        self._speeds, self._commanded = best_layer_speeds(speed_map, s_max, self.config.unknown_speed)
        self._origin = (float(origin_xy[0]), float(origin_xy[1]))
        self._resolution = float(resolution)
        self.has_map = True
        self._needs_plan = True

    def set_goal(self, goal_xy: tuple[float, float] | None) -> None:
        super().set_goal(goal_xy)
        self._needs_plan = True

    def reset(self) -> None:
        self.path = None
        self._needs_plan = True

    def _cell(self, x: float, y: float) -> tuple[int, int]:
        assert self._speeds is not None
        rows, cols = self._speeds.shape
        row = int(np.clip(math.floor((y - self._origin[1]) / self._resolution), 0, rows - 1))
        col = int(np.clip(math.floor((x - self._origin[0]) / self._resolution), 0, cols - 1))
        return row, col

    def plan(self, state: np.ndarray) -> np.ndarray | None:
        """Replan from the state to the goal; returns the (N, 2) path (also kept in `self.path`)."""
        assert self._speeds is not None and self.goal is not None
        cfg = self.config
        passable = self._speeds >= cfg.min_passable_speed
        goal_cell = self._cell(*self.goal)
        clear = ~inflate(~passable, cfg.inflation_radius / self._resolution)
        clear[goal_cell] = passable[goal_cell]  # a goal near an obstacle stays reachable
        time_per_cell = np.where(clear, self._resolution / np.maximum(self._speeds, 1e-9), np.inf)
        fastest = float(self._speeds[passable].max()) if passable.any() else 1.0
        cells = astar(time_per_cell, self._cell(state[0], state[1]), goal_cell, self._resolution / fastest)
        self._steps_since_plan = 0
        self._needs_plan = False
        self._progress = 0
        if cells is None:
            self.path = None
            return None
        rc = np.asarray(cells, dtype=np.float64)
        centres = np.stack(
            [
                self._origin[0] + (rc[:, 1] + 0.5) * self._resolution,
                self._origin[1] + (rc[:, 0] + 0.5) * self._resolution,
            ],
            axis=1,
        )
        self.path = np.vstack([centres[1:], np.asarray(self.goal)[None]])
        return self.path

    def _plan(self, state: np.ndarray) -> Command:
        if self._needs_plan or self.path is None or self._steps_since_plan >= self._replan_every:
            self.plan(state)
        self._steps_since_plan += 1
        if self.path is None:
            return stop(ControlStatus.NO_PATH, "A*: no traversable path to the goal")
        return self._pure_pursuit(state)

    def _pure_pursuit(self, state: np.ndarray) -> Command:
        assert self.path is not None and self._commanded is not None
        cfg = self.config
        x, y, yaw = (float(s) for s in state)
        ahead = self.path[self._progress :]
        distances = np.hypot(ahead[:, 0] - x, ahead[:, 1] - y)
        nearest = int(distances.argmin())
        self._progress += nearest
        beyond = np.nonzero(distances[nearest:] >= cfg.lookahead)[0]
        target = ahead[nearest + beyond[0]] if beyond.size else ahead[-1]
        dx, dy = target[0] - x, target[1] - y
        heading_error = _wrap(math.atan2(dy, dx) - yaw)
        if abs(heading_error) > cfg.turn_in_place_angle:
            v, omega = 0.0, math.copysign(self.turn_rate, heading_error)
        else:
            row, col = self._cell(x, y)
            to_goal = self.distance_to_goal(state)
            v = min(cfg.max_speed, float(self._commanded[row, col]), max(to_goal, 0.5))
            curvature = 2.0 * math.sin(heading_error) / max(math.hypot(dx, dy), 1e-6)
            omega = curvature * v
        left, right = self.model.wheel_speeds(v, omega)
        scale = max(1.0, abs(left) / self.geometry.max_wheel_speed, abs(right) / self.geometry.max_wheel_speed)
        return Command(left / scale, right / scale, ControlStatus.OK)

    def optimal_trajectory(self) -> np.ndarray | None:
        """The current path as (N, 3) states with the heading along the path."""
        if self.path is None:
            return None
        delta = np.diff(
            self.path,
            axis=0,
            append=self.path[-1:] + (self.path[-1:] - self.path[-2:-1] if len(self.path) > 1 else 0.0),
        )
        return np.column_stack([self.path, np.arctan2(delta[:, 1], delta[:, 0])])


def make_controller(config: ControllerConfig, geometry: VehicleGeometry, seed: int = 0) -> ControllerBase:
    """The planner named by `config.planner` ("mppi" or "astar"), with the shared stale-input guard."""
    if config.planner == "mppi":
        return MppiController(config.mppi, geometry, seed=seed, stale=config.stale)
    if config.planner == "astar":
        return AStarController(config.astar, geometry, stale=config.stale, control_period=1.0 / config.rate_hz)
    raise ValueError(f"planner: unknown planner '{config.planner}' (known: mppi, astar)")
