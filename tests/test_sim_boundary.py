"""The world has no edge to fall off (sim/boundary.py): the berm stops the vehicle, a vehicle outside the
world or fallen below the terrain is detected, the mission ends the run `left_world`, and trial records
count it."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.boundary import FALL_DEPTH, berm_boxes, exit_reason
from sim.sensors import rotation_matrix
from sim.simulator import Simulator
from stack.control.config import MissionConfig
from stack.control.mission import GoalOutcome, Mission, MissionState
from stack.control.mission_node import MissionNode
from stack.experiments.trial import TrialSpec, trial_record
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.geometry import pose_msg
from stack.runtime.node import Node
from tests.conftest import Spinning, wait_until


@pytest.fixture(scope="module")
def sim():
    with Simulator("worlds/default.yaml", seed=0, perception="none") as s:
        yield s


@pytest.mark.parametrize(
    "start,heading",
    [((6.0, 30.0), math.pi), ((6.0, 30.0), math.pi - 0.6), ((40.0, 55.0), math.pi / 2 + 1.2), ((100.0, 5.0), -1.0)],
)
def test_the_berm_stops_the_vehicle_at_full_speed_upright(sim, start, heading):
    sim.reset(pose=(start[0], start[1], heading))
    w = sim.vehicle_config.max_wheel_speed
    lowest_up = 1.0
    for _ in range(160):  # 8 s at full speed into the border
        out = sim.step(0.05, command=(w, w))
        for gt in out.ground_truth:
            lowest_up = min(lowest_up, rotation_matrix(gt.orientation)[2, 2])
            x, y = gt.position[:2]
            assert -0.05 < x < sim.world.size[0] + 0.05 and -0.05 < y < sim.world.size[1] + 0.05, gt.position
            assert exit_reason(sim.world, gt.position) is None
    assert lowest_up > 0.8  # never tipped onto the berm (its faces are slippery)
    truth = sim.ground_truth()
    border = min(
        truth.position[0],
        truth.position[1],
        sim.world.size[0] - truth.position[0],
        sim.world.size[1] - truth.position[1],
    )
    assert border < 1.2  # it got there and stands at the berm


def test_the_berm_encloses_the_world_and_sits_outside_it(sim):
    sx, sy = sim.world.size
    boxes = berm_boxes(sim.world)
    inner = [c[0] + h[0] for c, h in boxes[:1]] + [c[0] - h[0] for c, h in boxes[1:2]]
    assert inner == pytest.approx([0.0, sx])
    assert [c[1] + h[1] for c, h in boxes[2:3]] + [c[1] - h[1] for c, h in boxes[3:4]] == pytest.approx([0.0, sy])
    for c, h in boxes:  # corners closed, and from below the terrain to above it
        assert c[2] - h[2] < sim.world.heights.min() - 1.0 and c[2] + h[2] > sim.world.heights.max() + 1.0


def test_a_vehicle_outside_the_world_falls_and_is_detected(sim):
    sim.reset(pose=(30.0, 30.0, 0.0))
    sim.place(-6.0, 30.0, 0.0, settle=False)  # past the berm (as a bug, a tunnel or a teleport would put it)
    reasons = []
    for _ in range(40):
        out = sim.step(0.05, command=(0.0, 0.0))
        reasons += [r for r in (exit_reason(sim.world, g.position) for g in out.ground_truth) if r]
    assert reasons and reasons[0].startswith("left_world: ") and "outside the world" in reasons[0]
    assert sim.ground_truth().position[2] < -FALL_DEPTH  # nothing under it: it fell
    world = sim.world
    ground = float(world.height_at(np.array([50.0, 30.0])))
    fell = exit_reason(world, np.array([50.0, 30.0, ground - FALL_DEPTH - 1.0]))
    assert fell is not None and "fell to z" in fell
    assert exit_reason(world, np.array([50.0, 30.0, ground + 0.4])) is None
    assert "not finite" in exit_reason(world, np.array([math.nan, 1.0, 0.0]))


def test_the_mission_ends_the_current_goal_left_world():
    mission = Mission(MissionConfig(goals=[(10.0, 0.0), (20.0, 0.0)], timeout=60.0, stop_on_failure=False))
    mission.update(0.0, (0.0, 0.0))
    mission.update(2.0, (3.0, 0.0))
    mission.leave_world(3.0, "left_world: fell to z = -9.0 m")
    status = mission.update(3.0, (3.0, 0.0))
    assert status.state == MissionState.LEFT_WORLD and mission.current_goal is None
    assert [r.outcome for r in status.results] == [GoalOutcome.LEFT_WORLD]
    assert status.results[0].time == pytest.approx(3.0) and "fell to z" in status.message


class WorldExitFeed(Node):
    """The true pose, and after a while the simulator's word that the vehicle left the world."""

    module = "sim"

    def setup(self) -> None:
        self.truth, self.exit = self.publisher("ground_truth"), self.publisher("left_world")
        self.t = 0
        self.every(0.02, self.step)

    def step(self) -> None:
        self.t += 1
        stamp = self.t * 20_000_000
        self.truth.publish(pose_msg(1.0, -3.0, 0.0, "world", stamp), stamp)
        if self.t == 20:  # not where the vehicle is: refused
            forged = bw.WorldExit(stamp_ns=stamp, reason="left_world: elsewhere", x=60.0, y=30.0, z=0.0)
            self.exit.publish(forged, stamp)
        if self.t == 30:
            reason = "left_world: (1.0, -3.0) is outside the world [0, 120] x [0, 60]"
            self.exit.publish(bw.WorldExit(stamp_ns=stamp, reason=reason, x=1.0, y=-3.0, z=-5.0), stamp)


def test_the_mission_node_ends_the_run_when_the_sim_says_the_vehicle_left_the_world(robot):
    statuses: list[bw.NavStatus] = []
    feed = WorldExitFeed(robot=robot)
    mission = MissionNode(robot=robot, overrides={"goals": [[30.0, 30.0], [50.0, 30.0]], "timeout": 60.0})
    feed.subscribe("mission/nav_status", lambda m, _: statuses.append(m))
    with Spinning(feed, mission):
        assert wait_until(lambda: statuses and statuses[-1].state == bw.NavStatus.ABORTED, 10), (
            statuses[-1] if statuses else "no status"
        )
        assert wait_until(lambda: mission.result is not None, 5)
    assert "left_world" in statuses[-1].message and "outside the world" in statuses[-1].message
    assert mission.stats()["sim/left_world"]["rejected"] == 1  # the one far from the true pose
    result = mission.result
    assert result["left_world"] is True and result["state"] == "left_world"
    assert [r["outcome"] for r in result["results"]] == ["left_world"]
    spec = TrialSpec("w", "w", "r", (0.0, 0.0, 0.0), (1.0, 1.0), 0, 0.5, 0.1, "m", "nav0", "/tmp")
    record = trial_record(spec, {**result, "ok": True})
    assert record["left_world"] is True and record["success"] is False
    assert trial_record(spec, {"ok": True, "state": "succeeded"})["left_world"] is False
