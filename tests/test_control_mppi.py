"""MPPI min-time controller: model, cost, closed-loop behaviour, risk preference, determinism, staleness."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from stack.config import load_vehicle_geometry
from stack.control.config import MppiConfig, load_controller_config
from stack.control.costs import RolloutBatch, SpeedMapLookup, goal_activity, total_cost
from stack.control.dynamics import DiffDriveModel
from stack.control.interface import ControlStatus
from stack.control.mppi import MppiController
from stack.speedmap.risk import risk_adjusted

GEOMETRY = load_vehicle_geometry()
S_MAX, LAYERS, BINS, RES = 5.0, 10, 10, 0.5
EDGES = np.linspace(0.0, S_MAX, BINS + 1)
LAYER_SPEEDS = (np.arange(LAYERS) + 0.5) / LAYERS * S_MAX  # commanded speed of each layer
DT = 0.05


# ---- scenario helpers ---------------------------------------------------------------------------
def terrain_pmfs() -> tuple[np.ndarray, np.ndarray]:
    """(dirt, vegetation) PMFs per layer, K×B: dirt unimodal at 0.7×command; vegetation bimodal
    (15 % stuck near 0 m/s, 85 % at the commanded speed)."""
    dirt = np.zeros((LAYERS, BINS))
    vegetation = np.zeros((LAYERS, BINS))
    width = S_MAX / BINS
    for k, command in enumerate(LAYER_SPEEDS):
        b = min(int(0.7 * command / width), BINS - 1)
        dirt[k, b] += 0.7
        dirt[k, max(b - 1, 0)] += 0.15
        dirt[k, min(b + 1, BINS - 1)] += 0.15
        vegetation[k, 0] += 0.15
        vegetation[k, min(int(command / width), BINS - 1)] += 0.85
    return dirt, vegetation


def cell_centres(cols: int, rows: int) -> tuple[np.ndarray, np.ndarray]:
    xs = (np.arange(cols) + 0.5) * RES
    ys = (np.arange(rows) + 0.5) * RES
    return np.meshgrid(xs, ys)


def dirt_field(with_wall: bool) -> tuple[np.ndarray, np.ndarray]:
    """40 m × 30 m of dirt (β = 0.5); optionally a 14 m wall of zero-speed cells across the straight line."""
    dirt, _ = terrain_pmfs()
    x, y = cell_centres(80, 60)
    speed_map = (
        np.broadcast_to(risk_adjusted(dirt, EDGES, 0.1, 0.5)[:, None, None], (LAYERS, 60, 80)).astype(np.float32).copy()
    )
    wall = (x > 19) & (x < 21) & (y > 8) & (y < 22) if with_wall else np.zeros_like(x, dtype=bool)
    speed_map[:, wall] = 0.0
    return speed_map, wall


def corridor_map(beta: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Vegetation shortcut on the straight line (x 10..30, y 4..15), a dirt corridor beside it (y 15..20)
    and dirt at both ends; zero-speed walls outside y 4..20. Returns (map, vegetation mask, dirt mask)."""
    dirt, vegetation = terrain_pmfs()
    x, y = cell_centres(80, 48)
    is_vegetation = (x > 10) & (x < 30) & (y > 4) & (y < 15)
    is_dirt = (y > 4) & (y < 20) & ~is_vegetation
    speed_map = np.zeros((LAYERS, 48, 80), dtype=np.float32)
    speed_map[:, is_dirt] = risk_adjusted(dirt, EDGES, 0.1, beta)[:, None]
    speed_map[:, is_vegetation] = risk_adjusted(vegetation, EDGES, 0.1, beta)[:, None]
    return speed_map, is_vegetation, is_dirt


def simulate(state: np.ndarray, wheels: tuple[float, float], duration: float, substeps: int = 10) -> np.ndarray:
    """The test's own diff-drive kinematics (fine Euler sub-steps), independent of the controller's model."""
    r, track = GEOMETRY.wheel_radius, GEOMETRY.track_width
    v = r * (wheels[0] + wheels[1]) / 2
    omega = r * (wheels[1] - wheels[0]) / track
    x, y, yaw = state
    h = duration / substeps
    for _ in range(substeps):
        x, y, yaw = x + v * math.cos(yaw) * h, y + v * math.sin(yaw) * h, yaw + omega * h
    return np.array([x, y, yaw])


def drive(controller, speed_map, start, goal, max_time=40.0):
    """Closed loop at 20 Hz until the controller stops; returns (positions (N, 2), commands (M, 2), status)."""
    controller.set_map(speed_map, (0.0, 0.0), RES, S_MAX)
    controller.set_goal(goal)
    state = np.asarray(start, dtype=float)
    positions, commands = [state[:2]], []
    command = None
    for _ in range(int(max_time / DT)):
        command = controller.command(state)
        if command.status != ControlStatus.OK:
            break
        commands.append(command.wheels)
        state = simulate(state, command.wheels, DT)
        positions.append(state[:2])
    return np.array(positions), np.array(commands), command.status


def fraction_in(positions: np.ndarray, mask: np.ndarray) -> float:
    col = np.clip((positions[:, 0] / RES).astype(int), 0, mask.shape[1] - 1)
    row = np.clip((positions[:, 1] / RES).astype(int), 0, mask.shape[0] - 1)
    return float(mask[row, col].mean())


def default_config(**changes) -> MppiConfig:
    config = load_controller_config().mppi
    for name, value in changes.items():
        setattr(config, name, value)
    return config


# ---- model and cost -----------------------------------------------------------------------------
def test_cumsum_rollout_equals_the_euler_recursion():
    model = DiffDriveModel(GEOMETRY)
    wheels = torch.randn((4, 30, 2), generator=torch.Generator().manual_seed(3), dtype=torch.float64) * 8
    start = torch.tensor([1.0, -2.0, 0.7], dtype=torch.float64)
    traj = model.rollout(start, wheels, DT)
    v, omega = model.body_velocity(wheels)
    for n in range(4):
        x, y, yaw = start.tolist()
        for t in range(30):
            x, y, yaw = (
                x + v[n, t].item() * math.cos(yaw) * DT,
                y + v[n, t].item() * math.sin(yaw) * DT,
                yaw + omega[n, t].item() * DT,
            )
            assert traj.x[n, t].item() == pytest.approx(x, abs=1e-9)
            assert traj.y[n, t].item() == pytest.approx(y, abs=1e-9)
            assert traj.yaw[n, t].item() == pytest.approx(yaw, abs=1e-9)
    assert traj.states().shape == (4, 31, 3) and traj.states()[0, 0].tolist() == start.tolist()


def _straight_batch(
    speed_map: SpeedMapLookup, wheel: float, steps: int, goal: tuple[float, float], tolerance: float
) -> RolloutBatch:
    model = DiffDriveModel(GEOMETRY)
    wheels = torch.full((1, steps, 2), wheel, dtype=torch.float64)
    traj = model.rollout(torch.tensor([0.5, 0.5, 0.0], dtype=torch.float64), wheels, DT)
    stage_active, terminal_active = goal_activity(traj, goal[0], goal[1], tolerance)
    return RolloutBatch(
        traj=traj,
        wheels=wheels,
        dt=DT,
        goal_x=goal[0],
        goal_y=goal[1],
        stage_active=stage_active,
        terminal_active=terminal_active,
        speed_map=speed_map,
        s_default=0.5,
    )


def test_cost_is_the_papers_stage_time_plus_time_to_go():
    layer_speed = np.linspace(0.4, 4.0, LAYERS)
    speed_map = SpeedMapLookup(
        np.broadcast_to(layer_speed[:, None, None], (LAYERS, 20, 200)), (0.0, 0.0), RES, S_MAX, dtype=torch.float64
    )
    wheel = 10.0  # v = 3 m/s → layer 6
    batch = _straight_batch(speed_map, wheel, steps=40, goal=(80.0, 0.5), tolerance=1.0)
    s = GEOMETRY.wheel_radius * wheel
    stage = 40 * s * DT / layer_speed[6]
    end_x = 0.5 + 40 * s * DT
    to_go = (80.0 - end_x) / 0.5
    cost = total_cost(batch, {"stage_time": 1.0, "time_to_go": 1.0})
    assert cost.item() == pytest.approx(stage + to_go, rel=1e-9)


def test_costs_stop_counting_once_the_goal_was_reached():
    speed_map = SpeedMapLookup(np.full((1, 20, 200), 2.0), (0.0, 0.0), RES, S_MAX, dtype=torch.float64)
    # 3 m/s for 40 steps runs 6 m straight through a goal 2.5 m ahead (tolerance 0.5 m) and beyond it.
    batch = _straight_batch(speed_map, 10.0, steps=40, goal=(3.0, 0.5), tolerance=0.5)
    x = batch.traj.states()[0, :, 0].numpy()  # x_0..x_T
    first_done = int(np.argmax(np.abs(x - 3.0) <= 0.5))  # index of the first state in tolerance
    expected_stage = first_done * 3.0 * DT / 2.0  # steps 0..first_done-1 count
    assert total_cost(batch, {"stage_time": 1.0}).item() == pytest.approx(expected_stage, rel=1e-9)
    assert total_cost(batch, {"time_to_go": 1.0}).item() == 0.0  # ends 3.5 m past it: still done


def test_unknown_and_out_of_map_cells_cost_a_lot_but_stay_finite():
    grid = np.full((2, 4, 4), 2.0, dtype=np.float32)
    grid[:, 1, 1] = -1.0  # unknown
    lookup = SpeedMapLookup(grid, (0.0, 0.0), 1.0, S_MAX, unknown_speed=0.0, speed_eps=0.05)
    x = torch.tensor([0.5, 1.5, 10.0, -3.0])
    y = torch.tensor([0.5, 1.5, 0.5, 0.5])
    s = torch.tensor([1.0, 1.0, 1.0, 9.0])  # 9 m/s clamps to the top layer
    assert lookup.speed(x, y, s).tolist() == [2.0, 0.0, 0.0, 0.0]
    inverse = lookup.inverse_speed(x, y, s)
    assert torch.isfinite(inverse).all()
    assert inverse.tolist() == pytest.approx([0.5, 20.0, 20.0, 20.0])
    optimistic = SpeedMapLookup(grid, (0.0, 0.0), 1.0, S_MAX, unknown_speed=1.5)
    assert optimistic.speed(x, y, s).tolist() == [2.0, 1.5, 1.5, 1.5]


# ---- closed loop --------------------------------------------------------------------------------
@pytest.mark.parametrize("hold", [1, 10])
def test_reaches_a_goal_across_an_open_dirt_field(hold):
    speed_map, _ = dirt_field(with_wall=False)
    controller = MppiController(default_config(noise_hold_steps=hold), GEOMETRY, seed=0)
    positions, commands, status = drive(controller, speed_map, (5.0, 15.0, 0.0), (35.0, 22.0))
    assert status == ControlStatus.GOAL_REACHED
    assert np.hypot(*(positions[-1] - (35.0, 22.0))) <= 1.0
    assert len(commands) * DT < 12.0  # 31 m: well above 2.5 m/s on average
    path_length = np.sum(np.hypot(*np.diff(positions, axis=0).T))
    assert path_length < 1.2 * np.hypot(30.0, 7.0)  # nearly straight


def test_goes_around_a_wall_of_zero_speed_cells():
    # The straight-line time-to-go has a local minimum in front of a 14 m wall, and whether one seed's
    # samples find the way round depends on the last bits of the machine's float kernels (seed 0 did on
    # one machine and stalled at the wall on another): so six seeds, most of which must get round.
    speed_map, wall = dirt_field(with_wall=True)
    reached = 0
    for seed in range(6):
        controller = MppiController(default_config(), GEOMETRY, seed=seed)
        positions, _, status = drive(controller, speed_map, (5.0, 15.0, 0.0), (35.0, 15.0))
        reached += status == ControlStatus.GOAL_REACHED
        assert fraction_in(positions, wall) == 0.0, seed  # never into the zero-speed cells
    assert reached >= 4
    assert np.abs(positions[:, 1] - 15.0).max() > 6.0  # it left the straight line to get round


@pytest.mark.parametrize("wheel_speed_min", [None, 0.0])
def test_never_commands_beyond_the_wheel_limits(wheel_speed_min):
    speed_map, _ = dirt_field(with_wall=True)
    config = default_config(wheel_speed_min=wheel_speed_min, noise_std=12.0)  # noise well past the limits
    controller = MppiController(config, GEOMETRY, seed=1)
    _, commands, _ = drive(controller, speed_map, (5.0, 15.0, math.pi), (35.0, 15.0), max_time=8.0)
    low = -GEOMETRY.max_wheel_speed if wheel_speed_min is None else wheel_speed_min
    assert commands.max() <= GEOMETRY.max_wheel_speed + 1e-6
    assert commands.min() >= low - 1e-6
    assert np.abs(commands).max() > 0.5 * GEOMETRY.max_wheel_speed  # it did drive


@pytest.mark.parametrize("beta, on_vegetation", [(1.0, "avoids"), (0.0, "takes")])
def test_risk_weight_decides_between_dirt_corridor_and_vegetation_shortcut(beta, on_vegetation):
    speed_map, vegetation, dirt = corridor_map(beta)
    controller = MppiController(default_config(), GEOMETRY, seed=0)
    positions, _, status = drive(controller, speed_map, (4.0, 10.0, 0.0), (36.0, 10.0))
    assert status == ControlStatus.GOAL_REACHED
    share = fraction_in(positions, vegetation)
    if on_vegetation == "avoids":
        assert share < 0.05
        assert fraction_in(positions, dirt) > 0.95
    else:
        assert share > 0.4
        assert np.abs(positions[:, 1] - 10.0).max() < 3.0


def test_risk_map_from_pmfs_ranks_vegetation_below_dirt_only_under_cvar():
    speed_map_cvar, veg, dirt = corridor_map(1.0)
    speed_map_mean, _, _ = corridor_map(0.0)
    top = LAYERS - 1
    assert speed_map_cvar[top][veg].max() < 0.5 * speed_map_cvar[top][dirt].min()
    assert speed_map_mean[top][veg].min() > speed_map_mean[top][dirt].max()


# ---- determinism, staleness, outputs --------------------------------------------------------------
def _commands(seed: int, steps: int = 15) -> np.ndarray:
    speed_map, _ = dirt_field(with_wall=True)
    controller = MppiController(default_config(), GEOMETRY, seed=seed)
    _, commands, _ = drive(controller, speed_map, (5.0, 15.0, 0.3), (35.0, 15.0), max_time=steps * DT)
    return commands


def test_same_seed_same_inputs_give_the_same_commands():
    first, second = _commands(seed=7), _commands(seed=7)
    assert np.array_equal(first, second)
    assert not np.array_equal(first, _commands(seed=8))


def test_reset_with_the_seed_replays_the_same_commands():
    speed_map, _ = dirt_field(with_wall=False)
    controller = MppiController(default_config(), GEOMETRY, seed=4)
    _, first, _ = drive(controller, speed_map, (5.0, 15.0, 0.0), (35.0, 15.0), max_time=0.5)
    controller.reset(seed=4)
    _, second, _ = drive(controller, speed_map, (5.0, 15.0, 0.0), (35.0, 15.0), max_time=0.5)
    assert np.array_equal(first, second)


def test_stale_pose_or_map_stops_the_vehicle_within_the_timeout():
    config = load_controller_config()
    speed_map, _ = dirt_field(with_wall=False)
    controller = MppiController(config.mppi, GEOMETRY, seed=0, stale=config.stale)
    controller.set_map(speed_map, (0.0, 0.0), RES, S_MAX)
    controller.set_goal((35.0, 15.0))
    assert controller.command((5, 15, 0), now=0.0, pose_stamp=None, map_stamp=0.0).status == ControlStatus.NO_POSE
    state, map_stamp, pose_stamp = np.array([5.0, 15.0, 0.0]), 0.0, 0.0
    stopped_at = None
    for tick in range(1, 80):
        now = tick * DT
        if now <= 1.0:  # the pose stream dies after 1 s; the map stays fresh
            pose_stamp = now
        map_stamp = now
        command = controller.command(state, now=now, pose_stamp=pose_stamp, map_stamp=map_stamp)
        if now <= 1.0:
            assert command.status == ControlStatus.OK
        elif command.is_stop:
            stopped_at = now
            assert command.status == ControlStatus.STALE_POSE and "pose" in command.reason
            break
        state = simulate(state, command.wheels, DT)
    assert stopped_at is not None and stopped_at <= 1.0 + config.stale.pose_timeout + DT
    fresh_pose = controller.command(state, now=10.0, pose_stamp=10.0, map_stamp=10.0 - 2.5)
    assert fresh_pose.is_stop and fresh_pose.status == ControlStatus.STALE_MAP
    assert controller.command(state, now=10.0, pose_stamp=10.0, map_stamp=9.5).status == ControlStatus.OK


def test_stops_without_map_or_goal_and_at_the_goal():
    controller = MppiController(default_config(), GEOMETRY, seed=0)
    assert controller.command((0, 0, 0)).status == ControlStatus.NO_MAP
    controller.set_map(np.full((1, 10, 10), 2.0, dtype=np.float32), (0.0, 0.0), 1.0, S_MAX)
    assert controller.command((0, 0, 0)).status == ControlStatus.NO_GOAL
    controller.set_goal((5.0, 5.0))
    assert controller.step((4.6, 5.2, 0.0)) == (0.0, 0.0)
    assert controller.last_command.status == ControlStatus.GOAL_REACHED


def test_exposes_the_optimal_trajectory_and_a_rollout_sample():
    config = default_config()
    speed_map, _ = dirt_field(with_wall=False)
    controller = MppiController(config, GEOMETRY, seed=0)
    assert controller.optimal_trajectory() is None and controller.rollouts() is None
    drive(controller, speed_map, (5.0, 15.0, 0.0), (35.0, 15.0), max_time=0.5)
    plan = controller.optimal_trajectory()
    assert plan.shape == (config.horizon_steps + 1, 3)
    assert plan[-1, 0] > plan[0, 0] + 5.0  # heads for the goal
    sample = controller.rollouts()
    assert sample.shape == (config.num_visual_rollouts, config.horizon_steps + 1, 2)
    assert controller.rollouts(3).shape[0] == 3
    costs = controller.rollout_costs_last()
    assert costs.shape == (config.num_rollouts,) and np.isfinite(costs).all()


def test_a_control_effort_critic_is_one_weight_away():
    speed_map, _ = dirt_field(with_wall=False)
    plain = MppiController(default_config(), GEOMETRY, seed=0)
    frugal = MppiController(
        default_config(critics={"stage_time": 1.0, "time_to_go": 1.0, "control_effort": 0.05}), GEOMETRY, seed=0
    )
    _, fast, _ = drive(plain, speed_map, (5.0, 15.0, 0.0), (35.0, 15.0), max_time=3.0)
    _, slow, _ = drive(frugal, speed_map, (5.0, 15.0, 0.0), (35.0, 15.0), max_time=3.0)
    assert np.abs(slow).mean() < 0.9 * np.abs(fast).mean()
