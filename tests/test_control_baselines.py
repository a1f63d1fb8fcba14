"""Baselines: A* on the risk-adjusted map with a pure-pursuit follower; planner selection by config."""

from __future__ import annotations

import math

import numpy as np

from stack.config import load_vehicle_geometry
from stack.control.baselines import RISK_BASELINES, AStarController, astar, best_layer_speeds, make_controller
from stack.control.config import AStarConfig, load_controller_config
from stack.control.interface import ControlStatus
from stack.control.mppi import MppiController

GEOMETRY = load_vehicle_geometry()
RES, S_MAX, DT = 0.5, 5.0, 0.05


def field_with_wall() -> tuple[np.ndarray, np.ndarray]:
    """40 m × 30 m, 3 layers of 3 m/s dirt, a zero-speed wall across the straight line (x 19..21, y 6..24)."""
    x, y = np.meshgrid((np.arange(80) + 0.5) * RES, (np.arange(60) + 0.5) * RES)
    wall = (x > 19) & (x < 21) & (y > 6) & (y < 24)
    speed_map = np.full((3, 60, 80), 3.0, dtype=np.float32)
    speed_map[:, wall] = 0.0
    return speed_map, wall


def simulate(state: np.ndarray, wheels: tuple[float, float], duration: float, substeps: int = 10) -> np.ndarray:
    r, track = GEOMETRY.wheel_radius, GEOMETRY.track_width
    v, omega = r * (wheels[0] + wheels[1]) / 2, r * (wheels[1] - wheels[0]) / track
    x, y, yaw = state
    for _ in range(substeps):
        h = duration / substeps
        x, y, yaw = x + v * math.cos(yaw) * h, y + v * math.sin(yaw) * h, yaw + omega * h
    return np.array([x, y, yaw])


def test_astar_finds_the_time_optimal_grid_path_around_an_obstacle():
    time_per_cell = np.ones((9, 9))
    time_per_cell[1:8, 4] = np.inf  # wall with gaps at rows 0 and 8
    path = astar(time_per_cell, (4, 0), (4, 8), min_time_per_cell=1.0)
    assert path[0] == (4, 0) and path[-1] == (4, 8)
    assert all(math.isfinite(time_per_cell[r, c]) for r, c in path)
    assert all(max(abs(a[0] - b[0]), abs(a[1] - b[1])) == 1 for a, b in zip(path, path[1:]))
    assert any(r in (0, 8) for r, c in path if c == 4)  # through a gap
    blocked = time_per_cell.copy()
    blocked[:, 4] = np.inf
    assert astar(blocked, (4, 0), (4, 8), 1.0) is None


def test_astar_prefers_a_longer_fast_route_over_a_short_slow_one():
    time_per_cell = np.ones((5, 11))
    time_per_cell[1:, 3:8] = 20.0  # slow block; row 0 is a fast detour
    path = astar(time_per_cell, (3, 0), (3, 10), min_time_per_cell=1.0)
    assert all(time_per_cell[r, c] == 1.0 for r, c in path)


def test_best_layer_speed_and_its_commanded_speed():
    speed_map = np.array([[[0.4]], [[1.2]], [[0.9]], [[-1.0]]], dtype=np.float32)  # K=4, one cell
    best, commanded = best_layer_speeds(speed_map, S_MAX)
    assert best[0, 0] == np.float32(1.2)
    assert commanded[0, 0] == (1 + 0.5) / 4 * S_MAX


def test_astar_controller_reaches_a_goal_around_a_wall():
    speed_map, wall = field_with_wall()
    controller = AStarController(AStarConfig(), GEOMETRY)
    controller.set_map(speed_map, (0.0, 0.0), RES, S_MAX)
    controller.set_goal((35.0, 15.0))
    state = np.array([5.0, 15.0, 0.0])
    positions, commands = [state[:2]], []
    for _ in range(int(40.0 / DT)):
        command = controller.command(state)
        if command.status != ControlStatus.OK:
            break
        commands.append(command.wheels)
        state = simulate(state, command.wheels, DT)
        positions.append(state[:2])
    assert command.status == ControlStatus.GOAL_REACHED
    positions = np.array(positions)
    rows, cols = (positions[:, 1] / RES).astype(int), (positions[:, 0] / RES).astype(int)
    assert not wall[rows, cols].any()
    assert np.abs(np.array(commands)).max() <= GEOMETRY.max_wheel_speed + 1e-9
    assert len(commands) * DT < 25.0
    plan = controller.optimal_trajectory()
    assert plan is not None and plan.shape[1] == 3


def test_astar_controller_stops_when_no_path_exists():
    speed_map = np.full((1, 20, 20), 2.0, dtype=np.float32)
    speed_map[:, :, 10] = 0.0  # full-height wall
    controller = AStarController(AStarConfig(), GEOMETRY)
    controller.set_map(speed_map, (0.0, 0.0), 1.0, S_MAX)
    controller.set_goal((15.0, 10.0))
    command = controller.command((3.0, 10.0, 0.0))
    assert command.is_stop and command.status == ControlStatus.NO_PATH


def test_planner_is_selected_by_config_and_risk_baselines_are_map_settings():
    config = load_controller_config()
    assert isinstance(make_controller(config, GEOMETRY, seed=0), MppiController)
    config = load_controller_config(overrides={"planner": "astar"})
    controller = make_controller(config, GEOMETRY)
    assert isinstance(controller, AStarController)
    assert controller.guard.pose_timeout == config.stale.pose_timeout
    assert RISK_BASELINES == {"mean_only": 0.0, "cvar_only": 1.0}
