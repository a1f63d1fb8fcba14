"""Controller and mission modules over real Zenoh, closed loop with a kinematic stand-in simulator."""

from __future__ import annotations

from stack.config import load_vehicle_geometry
from stack.control.mission_node import MissionNode
from stack.control.node import ControllerNode
from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.client import GraphClient
from tests.conftest import Spinning, wait_until
from tests.fakes import DirtMap, KinematicSim


def test_closed_loop_reaches_goal_then_stale_pose_stops(robot):
    statuses: list[bw.NavStatus] = []
    states: list[bw.ControllerStatus] = []
    nodes = [
        KinematicSim(robot=robot),
        DirtMap(robot=robot),
        ControllerNode(robot=robot, overrides={"mppi.num_rollouts": 200, "mppi.horizon_steps": 40}),
        MissionNode(robot=robot, overrides={"goals": [[8.0, 3.0]], "timeout": 30.0}),
    ]
    sim = nodes[0]
    sim.subscribe("mission/nav_status", lambda m, _: statuses.append(m))
    sim.subscribe("control/state", lambda m, _: states.append(m))
    with Spinning(*nodes):
        assert wait_until(lambda: statuses and statuses[-1].state == bw.NavStatus.SUCCEEDED, 25), (
            statuses[-1] if statuses else "no status"
        )
        done = statuses[-1]
        assert 0 < done.time_to_goal_s < 30 and done.distance_travelled_m > 5 and done.average_speed > 0.3
        # the mission is done: it withdraws the goal and the controller stops
        assert wait_until(lambda: states[-1].state in ("no_goal", "goal_reached") and sim.wheels == (0.0, 0.0), 5)
        geometry = load_vehicle_geometry()
        assert sim.max_wheel <= geometry.max_wheel_speed + 1e-9
        # a new goal via the mission service, then the pose goes stale: the controller stops and says why
        with GraphClient(robot) as c:
            assert c.call("mission", "goal", {"goals": [[-6.0, 8.0]]})["ok"]
        assert wait_until(lambda: states[-1].state == "driving", 5)
        sim.publishing = False  # (how soon it stops is tested on simulated time in test_control_mppi.py)
        assert wait_until(lambda: states[-1].state == "stale_pose", 10), states[-1]
        assert "(timeout 0.50 s)" in states[-1].reason  # configs/mppi.yaml stale.pose_timeout
        assert wait_until(lambda: sim.wheels == (0.0, 0.0), 2)


def test_mission_times_out(robot):
    statuses: list[bw.NavStatus] = []
    sim = KinematicSim(robot=robot)  # nothing drives it: the robot stays at the origin
    mission = MissionNode(robot=robot, overrides={"goals": [[30.0, 0.0]], "timeout": 1.0})
    sim.subscribe("mission/nav_status", lambda m, _: statuses.append(m))
    with Spinning(sim, mission):
        assert wait_until(lambda: statuses and statuses[-1].state == bw.NavStatus.FAILED_TIMEOUT, 5)
        assert statuses[-1].time_to_goal_s == 0 and "timed out" in statuses[-1].message
        assert abs(statuses[-1].distance_to_goal_m - 30.0) < 1e-6
