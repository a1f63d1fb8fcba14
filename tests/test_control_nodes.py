"""Controller and mission modules over real Zenoh, closed loop with a kinematic stand-in simulator."""

from __future__ import annotations

import time

import numpy as np

from stack.config import load_vehicle_geometry
from stack.control.dynamics import integrate_exact
from stack.control.mission_node import MissionNode
from stack.control.node import ControllerNode
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.geometry import pose_msg
from stack.msgs.grid import grid_to_msg
from stack.msgs.layers import layer_field_names
from stack.runtime.client import GraphClient
from stack.runtime.node import Node
from tests.conftest import Spinning, wait_until


class KinematicSim(Node):
    """Integrates the wheel commands with the diff-drive model and publishes the pose at 50 Hz."""

    module = "sim"

    def setup(self) -> None:
        self.state = np.zeros(3)
        self.wheels = (0.0, 0.0)
        self.max_wheel = 0.0
        self.publishing = True
        self.geometry = load_vehicle_geometry()
        self.odom = self.publisher("odom")
        self.truth = self.publisher("ground_truth")
        self.subscribe("control/wheel_cmd", self.on_cmd)
        self.every(0.02, self.step)

    def on_cmd(self, msg: bw.WheelCommand, _) -> None:
        self.wheels = (msg.left, msg.right)
        self.max_wheel = max(self.max_wheel, abs(msg.left), abs(msg.right))

    def step(self) -> None:
        self.state = integrate_exact(self.state, self.wheels, 0.02, self.geometry)
        if self.publishing:
            stamp = self.now_ns()
            self.odom.publish(pose_msg(*self.state, "odom", stamp), stamp)
            self.truth.publish(pose_msg(*self.state, "world", stamp), stamp)


class DirtMap(Node):
    module = "speedmap"

    def setup(self) -> None:
        self.pub = self.publisher("speed_map")
        self.every(0.2, self.publish)

    def publish(self) -> None:
        names = layer_field_names(10, 5.0)
        layer_speeds = (np.arange(10) + 0.5) * 0.5 * 0.9
        fields = {n: np.full((100, 100), v, np.float32) for n, v in zip(names, layer_speeds)}
        stamp = self.now_ns()
        self.pub.publish(grid_to_msg(fields, (-20.0, -20.0), 0.4, "odom", stamp), stamp)


def test_closed_loop_reaches_goal_then_stale_pose_stops(robot):
    statuses: list[bw.NavStatus] = []
    states: list[bw.ControllerStatus] = []
    nodes = [KinematicSim(robot=robot), DirtMap(robot=robot),
             ControllerNode(robot=robot, overrides={"mppi.num_rollouts": 200, "mppi.horizon_steps": 40}),
             MissionNode(robot=robot, overrides={"goals": [[8.0, 3.0]], "timeout": 30.0})]
    sim = nodes[0]
    sim.subscribe("mission/nav_status", lambda m, _: statuses.append(m))
    sim.subscribe("control/state", lambda m, _: states.append(m))
    with Spinning(*nodes):
        assert wait_until(lambda: statuses and statuses[-1].state == bw.NavStatus.SUCCEEDED, 25), \
            statuses[-1] if statuses else "no status"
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
        sim.publishing = False
        t0 = time.monotonic()
        assert wait_until(lambda: states[-1].state == "stale_pose", 3), states[-1]
        assert time.monotonic() - t0 < 1.5 and "timeout" in states[-1].reason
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
