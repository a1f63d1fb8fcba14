"""The Foxglove bridge over real Zenoh and a real WebSocket: what Foxglove sees of a live stack.

FoxgloveClient (tests/fakes.py) is a small client of the Foxglove WebSocket protocol (serverInfo, advertise,
subscribe, binary message/time frames, parameters, status), decoding every payload with classes
built from the advertised schema alone — as Foxglove does, without the stack's generated code.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect
from websockets.typing import Subprotocol

from stack.foxglove.bridge import FoxgloveBridge
from stack.foxglove.markers import GOAL_ENTITY, goal_marker
from stack.foxglove.params import coerce_like, flatten, split_name
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.msgs.grid import msg_to_grid
from stack.runtime.node import Node
from stack.speedmap.model import SpeedModel
from stack.speedmap.node import SpeedMapNode
from tests.conftest import Spinning, wait_until
from tests.fakes import FoxgloveClient, RepeatingMapping, spawn_bridge


class SimClockAndGoal(Node):
    """Stands in for the simulator and the mission: sim/clock at 20 Hz from 1000 s, and a goal."""

    module = "sim"
    START_NS = 1000 * 10**9

    def setup(self) -> None:
        self.tick = 0
        self.goal = bw.Goal(frame_id="world", x=12.0, y=-3.0, tolerance=2.5, goal_id=7)
        self.clock = self.publisher("clock")
        self.goal_pub = self.publisher("mission/goal")
        self.every(0.05, self.step)

    def step(self) -> None:
        self.tick += 1
        stamp = self.START_NS + self.tick * 50_000_000
        self.clock.publish(bw.Clock(stamp_ns=stamp, tick=self.tick, period_s=0.05), stamp)
        if self.tick % 5 == 0:
            self.goal.stamp_ns = stamp
            self.goal_pub.publish(self.goal, stamp)


def test_live_topics_arrive_with_loadable_schemas_and_the_timeline_follows_the_sim_clock(robot, spawn):
    port = spawn_bridge(spawn, robot)
    spawn("stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=50", "--set", "left=0.75")
    cmd_topic = f"bw/{robot}/control/wheel_cmd"
    with FoxgloveClient(port) as client:
        assert wait_until(lambda: client.server_info is not None, 5)
        assert {"parameters", "time"} <= set(client.server_info["capabilities"])
        assert wait_until(lambda: client.channel(cmd_topic) is not None, 15), sorted(
            c["topic"] for c in client.channels.values()
        )
        channel = client.channel(cmd_topic)
        assert (channel["encoding"], channel["schemaName"], channel["schemaEncoding"]) == (
            "protobuf",
            "bushwhack.WheelCommand",
            "protobuf",
        )
        client.subscribe(cmd_topic)
        assert wait_until(lambda: len(client.received(cmd_topic)) >= 5, 10)
        log_time, cmd = client.received(cmd_topic)[-1]
        assert type(cmd) is not bw.WheelCommand  # decoded from the advertised schema alone
        assert (cmd.left, cmd.right) == (0.75, -0.75)
        assert abs(log_time - cmd.stamp_ns) < 10**9  # placed at its own stamp
        # no sim clock yet: the server time is the wall clock, the time base of the stamps
        assert wait_until(lambda: client.times, 3) and abs(client.times[-1] - time.time_ns()) < 5 * 10**9

        with Spinning(SimClockAndGoal(robot=robot)) as sim:
            # topics published after the client connected are advertised as they first appear
            clock_topic, marker_topic = f"bw/{robot}/sim/clock", f"bw/{robot}/viewer/goal_marker"
            assert wait_until(lambda: client.channel(clock_topic) and client.channel(marker_topic), 10)
            assert client.channel(marker_topic)["schemaName"] == "foxglove.SceneUpdate"
            client.subscribe(marker_topic)
            # the timeline follows sim time: the server time is the last sim/clock stamp
            sim_range = (SimClockAndGoal.START_NS, SimClockAndGoal.START_NS + 10**12)
            assert wait_until(lambda: client.times and sim_range[0] < client.times[-1] < sim_range[1], 5)
            assert wait_until(lambda: client.times[-1] >= SimClockAndGoal.START_NS + (sim.tick - 2) * 50_000_000, 2)
            # wall-stamped messages (the talker) are placed at the current sim time beside the sim data
            n = len(client.received(cmd_topic))
            assert wait_until(lambda: len(client.received(cmd_topic)) > n + 5, 5)
            assert sim_range[0] < client.received(cmd_topic)[-1][0] < sim_range[1]
            assert wait_until(lambda: client.received(marker_topic), 5)
            log_time, update = client.received(marker_topic)[-1]
            entity = update.entities[0]
            assert entity.id == GOAL_ENTITY and entity.frame_id == "world"
            disc = entity.cylinders[0]
            assert (disc.pose.position.x, disc.pose.position.y, disc.size.x) == (12.0, -3.0, 5.0)
            assert sim_range[0] < log_time < sim_range[1]


def _layers(grid_msg: Any) -> np.ndarray:
    return np.stack(list(msg_to_grid(grid_msg)[0].values()))


def test_setting_beta_from_the_parameter_panel_changes_the_speed_map(robot, spawn, tmp_path):
    model_path = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model_path)
    speedmap = SpeedMapNode(robot=robot, overrides={"model_path": str(model_path), "beta": 0.0, "alpha": 0.1})
    map_topic, event_topic = f"bw/{robot}/speedmap/speed_map", f"bw/{robot}/speedmap/param_event"
    with Spinning(speedmap, RepeatingMapping(robot=robot)):
        port = spawn_bridge(spawn, robot)
        with FoxgloveClient(port) as client:
            assert wait_until(lambda: client.channel(map_topic), 15)
            client.subscribe(map_topic)
            # the speed-map node's parameters are listed, named <node>.<name>
            assert wait_until(lambda: client.get_parameters() or client.params.get("speedmap.beta") == 0.0, 10, 0.3)
            assert client.params["speedmap.alpha"] == 0.1 and client.params["speedmap.num_layers"] == 10
            client.subscribe_parameter_updates(["speedmap.beta"])
            assert wait_until(lambda: client.received(map_topic), 5)
            mean_layers = _layers(client.received(map_topic)[-1][1])

            client.set_parameters({"speedmap.beta": 1})  # a whole number, as a panel may send it
            assert wait_until(lambda: speedmap.p.beta == 1.0, 5)
            assert wait_until(lambda: client.params.get("speedmap.beta") == 1.0, 5)
            n = len(client.received(map_topic))
            assert wait_until(lambda: len(client.received(map_topic)) >= n + 2, 5)
            cvar_layers = _layers(client.received(map_topic)[-1][1])
            known = mean_layers >= 0
            assert (cvar_layers[known] <= mean_layers[known] + 1e-6).all()
            assert (cvar_layers[known] < mean_layers[known] - 1e-3).any()
            # the change went through the parameter service: recorded as a ParamEvent from foxglove
            assert wait_until(lambda: client.channel(event_topic), 5)
            client.subscribe(event_topic)
            client.set_parameters({"speedmap.alpha": 0.2})
            assert wait_until(lambda: client.received(event_topic), 5)
            event = client.received(event_topic)[-1][1]
            assert (event.name, event.source, json.loads(event.new_value_json)) == ("alpha", "foxglove", 0.2)

            # a refused value: the node keeps its own, the panel is told why and shows the real value
            client.set_parameters({"speedmap.beta": 1.5})
            assert wait_until(lambda: any("speedmap.beta" in s["message"] for s in client.statuses), 5)
            assert "refused" in client.statuses[-1]["message"] and "beta" in client.statuses[-1]["message"]
            assert wait_until(lambda: client.params.get("speedmap.beta") == 1.0, 5)
            assert speedmap.p.beta == 1.0


def test_parameter_names_values_and_goal_marker_helpers():
    assert flatten({"grid": {"resolution": 0.4, "width": 100}, "beta": 0.5, "goals": []}) == {
        "grid.resolution": 0.4,
        "grid.width": 100,
        "beta": 0.5,
        "goals": [],
    }
    assert split_name("mapping.grid.resolution") == ("mapping", "grid.resolution")
    for bad in ("beta", ".beta", "speedmap."):
        try:
            split_name(bad)
        except ValueError as e:
            assert "<node>.<name>" in str(e)
        else:
            raise AssertionError(bad)
    assert coerce_like(0.5, 1) == 1.0 and isinstance(coerce_like(0.5, 1), float)
    assert coerce_like(10, 4.0) == 4 and isinstance(coerce_like(10, 4.0), int)
    assert coerce_like(0.5, "0.3") == 0.3 and coerce_like("a", "0.3") == "0.3" and coerce_like(True, 0) == 0
    deletion = goal_marker(bw.Goal(frame_id="none", x=float("nan"), y=float("nan")))
    assert not deletion.entities and deletion.deletions[0].id == GOAL_ENTITY


def test_bridge_refuses_a_busy_port_with_the_reason(robot):
    import socket

    from stack.config import ConfigError

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        try:
            FoxgloveBridge(robot=robot, overrides={"port": port}).close()
        except ConfigError as e:
            assert "port" in str(e) and str(port) in str(e)
        else:
            raise AssertionError("the bridge started on a port that is in use")


class RawTalker(Node):
    """Publishes one payload in one encoding on one key 20 times a second (a node per encoding: a
    node keeps one publisher per key)."""

    module = "stray"

    def __init__(self, path: str, encoding: str, payload: bytes, name: str, **kwargs):
        self.path, self.encoding, self.payload = path, encoding, payload
        super().__init__(name, **kwargs)

    def setup(self) -> None:
        self.n = 0
        self.pub = self.raw_publisher(self.key(self.path), self.encoding)
        self.every(0.05, self.step)

    def step(self) -> None:
        self.n += 1
        self.pub.publish_bytes(self.payload, self.now_ns())


def test_one_channel_per_topic_whatever_encodings_arrive_and_v1_v1_1_clients_connect(robot, spawn):
    port = spawn_bridge(spawn, robot)
    speed, custom = f"bw/{robot}/sim/speed", f"bw/{robot}/stray/custom"
    sample, cmd = bw.SpeedSample(commanded_speed=2.0).SerializeToString(), bw.WheelCommand(left=1).SerializeToString()
    first = [
        RawTalker("sim/speed", encoding_for("bushwhack.SpeedSample"), sample, "right", robot=robot),
        RawTalker("stray/custom", encoding_for("bushwhack.WheelCommand"), cmd, "custom1", robot=robot),
    ]
    # once those channels exist, publishers in other encodings try to take them over
    later = [
        RawTalker("sim/speed", "application/json", b'{"x": 1}', "json", robot=robot),
        RawTalker("sim/speed", encoding_for("bushwhack.WheelCommand"), cmd, "cmd", robot=robot),
        RawTalker("stray/custom", encoding_for("bushwhack.SpeedSample"), sample, "custom2", robot=robot),
    ]
    with Spinning(*first), FoxgloveClient(port) as client:
        assert wait_until(lambda: client.channel(speed) and client.channel(custom), 15)
        client.subscribe(speed)
        with Spinning(*later):
            assert wait_until(lambda: min(t.n for t in later) > 20, 15)
        assert wait_until(lambda: len(client.received(speed)) > 20, 10)
        with client._lock:
            advertised = [c for c in client.channels.values() if c["topic"] in (speed, custom)]
        assert sorted((c["topic"], c["schemaName"]) for c in advertised) == [
            (speed, "bushwhack.SpeedSample"),
            (custom, "bushwhack.WheelCommand"),
        ]
        assert {msg.commanded_speed for _, msg in client.received(speed)} == {2.0}

        for offer in (["foxglove.websocket.v1"], ["foxglove.sdk.v1.1"]):
            with connect(
                f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol(p) for p in offer], open_timeout=5, proxy=None
            ) as ws:
                assert ws.subprotocol == offer[0]
                info = json.loads(ws.recv(timeout=5))
                advertise = json.loads(ws.recv(timeout=5))
                assert info["op"] == "serverInfo" and advertise["op"] == "advertise"
                channel = next(c for c in advertise["channels"] if c["topic"] == speed)
                if offer[0] == "foxglove.sdk.v1.1":  # schemas in a table of their own, named by id
                    schema = next(s for s in advertise["schemas"] if s["id"] == channel["schemaId"])
                    assert schema["name"] == "bushwhack.SpeedSample"
                else:
                    assert channel["schemaName"] == "bushwhack.SpeedSample" and channel["schema"]
        try:
            connect(
                f"ws://127.0.0.1:{port}", subprotocols=[Subprotocol("foxglove.sdk.v2")], open_timeout=5, proxy=None
            ).close()
        except InvalidStatus as e:
            assert e.response.status_code == 400 and b"foxglove.websocket.v1" in e.response.body
        else:
            raise AssertionError("a client offering no protocol we speak was accepted")
