"""Recovery from a stall: the memory layer, backing out along the path, and a staged stall on pybullet."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.simulator import Simulator
from sim.trials import isolated_bushes
from stack.config import load_vehicle_geometry
from stack.control.config import MppiConfig
from stack.control.dynamics import integrate_exact
from stack.control.interface import ControlStatus
from stack.control.mppi import MppiController
from stack.control.recovery import Recovery, RecoveryConfig
from stack.estimation.config import FilterConfig
from stack.estimation.filter import StateEstimator
from stack.mapping.memory import StallMemory, StallMemoryConfig

GEOMETRY = load_vehicle_geometry()


def test_stall_memory_marks_ahead_of_the_stall_and_fades_with_its_half_life():
    memory = StallMemory(StallMemoryConfig(enabled=True, radius=1.0, ahead=2.0, half_life_s=10.0))
    assert not memory.on_stall_count(0, (0.0, 0.0, 0.0), 0.0)  # the first count only sets the base
    assert memory.on_stall_count(1, (5.0, 5.0, math.pi / 2), 3.0)  # a rise: mark 2 m north of (5, 5)
    assert not memory.on_stall_count(1, (9.0, 9.0, 0.0), 4.0)  # the same stall again: no new mark
    layer = memory.layer((0.0, 0.0), 0.5, (20, 20), now_s=3.0)
    ys, xs = np.nonzero(layer)
    centres = np.stack([(xs + 0.5) * 0.5, (ys + 0.5) * 0.5], axis=1)
    assert np.hypot(centres[:, 0] - 5.0, centres[:, 1] - 7.0).max() <= 1.0  # the disc around (5, 7)
    assert len(xs) == 12 and (layer[ys, xs] == 1.0).all()  # 12 cell centres within 1 m
    later = memory.layer((0.0, 0.0), 0.5, (20, 20), now_s=23.0)
    assert later[ys, xs] == pytest.approx(0.25)  # two half-lives
    assert memory.layer((0.0, 0.0), 0.5, (20, 20), now_s=3.0 + 10.0 * 4.4).max() == 0.0  # < forget_below
    assert len(memory.marks) == 0


def test_backing_out_follows_the_recorded_path_in_reverse():
    cfg = RecoveryConfig(enabled=True, backout_distance=3.0, backout_speed=1.0, timeout_s=10.0)
    recovery = Recovery(cfg, GEOMETRY.wheel_radius, GEOMETRY.track_width, GEOMETRY.max_wheel_speed)
    recovery.on_stall_count(0, 0.0, (0.0, 0.0, 0.0))
    # drove a quarter circle of radius 4 m: from (0, -4) heading east to (4, 0) heading north
    for angle in np.linspace(-math.pi / 2, 0.0, 40):
        recovery.record((4 * math.cos(angle), 4 + 4 * math.sin(angle) - 4, angle + math.pi / 2))
    state = np.array([4.0, 0.0, math.pi / 2])
    assert recovery.on_stall_count(1, 10.0, tuple(state)) and recovery.active
    t, path = 10.0, [state.copy()]
    while (command := recovery.command(tuple(state), t)) is not None:
        assert command.status == ControlStatus.RECOVERING and command.left < 0 and command.right < 0
        state = integrate_exact(state, command.wheels, 0.05, GEOMETRY)
        path.append(state.copy())
        t += 0.05
    assert recovery.finished and not recovery.active
    # it ends at the path point 3 m back along the arc, (4 cos −0.75, 4 sin −0.75), within 0.3 m
    assert math.hypot(state[0] - 4 * math.cos(-0.75), state[1] - 4 * math.sin(-0.75)) < 0.35
    # it stayed on the arc it came by (radius 4 about (0, 0)), not straight back
    radii = np.hypot(np.array(path)[:, 0], np.array(path)[:, 1])
    assert np.abs(radii - 4.0).max() < 0.35


def test_recovery_out_of_a_staged_stall_reaches_the_goal_behind_the_rigid_bush():
    """Full command at a rigid bush with the goal behind it, on pybullet: the estimator sees the stall, the
    controller backs out, the stall place becomes an obstacle, and the replanned path goes round it."""
    with Simulator("worlds/bush_field.yaml", seed=0, perception="none") as sim:
        bushes = sim.world.bushes
        bush = next(int(i) for i in isolated_bushes(sim.world, clearance=5.0) if bushes.rigid[i])
        centre, radius = bushes.position[bush], float(bushes.radius[bush])
        start = (float(centre[0] - radius - sim._foot[0] - 4.0), float(centre[1]))
        goal = (float(centre[0] + radius + 6.0), float(centre[1]))
        sim.place(*start, 0.0)
        odom = sim.odometry()
        estimator = StateEstimator(FilterConfig(), GEOMETRY.wheel_radius)
        estimator.reset(odom.x, odom.y, odom.yaw, sim.time_ns)
        planner = MppiController(MppiConfig(num_rollouts=256, horizon_steps=60), GEOMETRY, seed=0)
        recovery = Recovery(
            RecoveryConfig(enabled=True), GEOMETRY.wheel_radius, GEOMETRY.track_width, GEOMETRY.max_wheel_speed
        )
        memory = StallMemory(StallMemoryConfig(enabled=True))
        origin, resolution, shape = (start[0] - 20.0, start[1] - 20.0), 0.4, (100, 100)
        layer_speeds = ((np.arange(10) + 0.5) * 0.5 * 0.9).astype(np.float32)  # open ground everywhere

        def speed_map(now: float) -> np.ndarray:
            speeds = np.broadcast_to(layer_speeds[:, None, None], (10, *shape)).copy()
            speeds[:, memory.layer(origin, resolution, shape, now) >= 0.5] = 0.0  # as the speed-map module does
            return speeds

        planner.set_map(speed_map(0.0), origin, resolution, 5.0)
        planner.set_goal(goal)
        command, statuses, stall_true_x, reached = (0.0, 0.0), [], None, False
        for _ in range(600):  # 30 s of sim time
            out = sim.step(0.05, command=command)
            for stamp, kind, s in sorted(
                [(s.stamp_ns, 0, s) for s in out.imu] + [(s.stamp_ns, 1, s) for s in out.odometry], key=lambda e: e[:2]
            ):
                if kind == 0:
                    estimator.imu(stamp, s.linear_acceleration, s.angular_velocity)
                else:
                    estimator.wheels(stamp, s.wheel_speeds)
            est, now = estimator.output(), sim.time
            pose = (est.x, est.y, est.yaw)
            truth = sim.ground_truth().position
            if memory.on_stall_count(est.stall_count, pose, now):
                planner.set_map(speed_map(now), origin, resolution, 5.0)
                stall_true_x = stall_true_x or float(truth[0])
                mark = memory.marks[-1, :2]
            recovery.on_stall_count(est.stall_count, now, pose)
            recovery.record(pose)
            step = recovery.command(pose, now)
            if recovery.finished:
                recovery.finished = False
                planner.reset()
            step = step or planner.command(pose)
            statuses.append(step.status)
            command = step.wheels
            if math.hypot(truth[0] - goal[0], truth[1] - goal[1]) < 3.0 and step.status == ControlStatus.GOAL_REACHED:
                reached = True
                break
    assert stall_true_x is not None and stall_true_x < centre[0]  # it did stall on the bush
    assert np.hypot(*(mark - centre)) < radius + 1.0  # and marked the bush
    recovering = statuses.count(ControlStatus.RECOVERING)
    assert recovering >= 20  # ≥ 1 s backing out
    first = statuses.index(ControlStatus.RECOVERING)
    assert ControlStatus.OK in statuses[first + recovering :]  # planning resumed after it
    assert reached and estimator.output().stall_count <= 2  # the mission's 3 m, true pose
