"""Stand-ins and helpers shared by the test files (one place, so no test imports another test file).

- Stand-in nodes for modules a test does not run for real: FakeMapping, RepeatingMapping, FakeSim,
  KinematicSim, DirtMap, Sink; lockstep participants Upstream (held by a gate), Downstream, Sim.
- Real clients and processes: Launch (`bushwhack launch` as a subprocess), Probe (an in-test listener),
  FoxgloveClient (a small client of the Foxglove WebSocket protocol), spawn_bridge.
- Data: write_synthetic_log (an MCAP log with known content and timing).
"""

from __future__ import annotations

import base64
import contextlib
import itertools
import json
import os
import re
import signal
import struct
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.records import Channel, Message
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from stack.config import load_vehicle_geometry
from stack.control.dynamics import integrate_exact
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.msgs.geometry import pose_msg
from stack.msgs.grid import grid_to_msg
from stack.msgs.layers import label_grid_to_msg, layer_field_names, semantic_grid_to_msg
from stack.record.scan import walk
from stack.record.writer import LogWriter
from stack.runtime.client import GraphClient, ServiceError
from stack.runtime.node import Node, Received
from stack.runtime.wire import Header
from tests.conftest import free_port, wait_until

TWO_CLASSES = ("dirt", "vegetation")


# ----- stand-in nodes ------------------------------------------------------------------------------
def half_dirt_labels() -> np.ndarray:
    """20×30 labels: dirt (0) on the left half, vegetation (1) on the right, an unknown 3×3 corner."""
    labels = np.zeros((20, 30), dtype=np.int8)
    labels[:, 15:] = 1
    labels[:3, :3] = -1
    return labels


class FakeMapping(Node):
    """Stands in for the mapping module: `send` publishes a semantic map (one-hot probabilities)."""

    module = "mapping"

    def setup(self) -> None:
        self.grid_pub = self.publisher("semantic_map")

    def send(
        self,
        labels: np.ndarray,
        names: Sequence[str],
        stamp: int,
        origin: tuple[float, float] = (-6.0, -4.0),
        resolution: float = 0.4,
        probs: np.ndarray | None = None,
    ) -> None:
        """The map of these labels; `probs` [C, H, W] (default one-hot of the labels)."""
        if probs is None:
            probs = np.stack([(labels == k) for k in range(len(names))]).astype(np.float32)
        self.grid_pub.publish(
            semantic_grid_to_msg(labels, probs, list(names), origin, resolution, stamp_ns=stamp), stamp
        )


class RepeatingMapping(FakeMapping):
    """FakeMapping that sends the half-dirt map (dirt, vegetation) five times a second, stamped now."""

    def setup(self) -> None:
        super().setup()
        self.labels = half_dirt_labels()
        self.every(0.2, lambda: self.send(self.labels, TWO_CLASSES, self.now_ns()))


class FakeSim(Node):
    """Stands in for the simulator's sensor outputs: publishers for sim/odom, sim/lidar, sim/segmentation,
    sim/speed and the truth (sim/ground_truth, sim/truth_map)."""

    module = "sim"

    def setup(self) -> None:
        self.odom = self.publisher("odom")
        self.lidar = self.publisher("lidar")
        self.segmentation = self.publisher("segmentation")
        self.speed_pub = self.publisher("speed")
        self.ground_truth = self.publisher("ground_truth")
        self.truth_map = self.publisher("truth_map")

    def send_speeds(
        self, t0: float, seconds: float, realized: Callable[[], float], cmd: float = 3.0, name: str = "dirt"
    ) -> None:
        """Speed samples at 100 Hz of sim time from t0 (s): commanded `cmd`, realized `realized()`."""
        for i in range(int(seconds * 100)):
            stamp = int(round((t0 + i / 100.0) * 1e9))
            self.speed_pub.publish(
                bw.SpeedSample(
                    stamp_ns=stamp, commanded_speed=cmd, realized_speed=realized(), terrain_class=0, terrain_name=name
                ),
                stamp,
            )
            if i % 20 == 19:
                threading.Event().wait(0.005)  # pace the burst: the subscriber's FIFO holds a bounded number


class SensedRobot(Node):
    """What the speed-map module hears from the rest of a robot: a dirt map around the origin, the wheel
    command and the estimator's state (the speed it senses), at 100 Hz."""

    module = "sim"

    def setup(self) -> None:
        self.map_pub = self.publisher("mapping/semantic_map")
        self.cmd_pub = self.publisher("control/wheel_cmd")
        self.state_pub = self.publisher("estimation/state")
        self.events: list[bw.ParamEvent] = []
        self.subscribe("speedmap/param_event", lambda m, _: self.events.append(m))

    def send(self, t0: float, seconds: float, realized, cmd: float = 3.0) -> None:
        labels = np.zeros((20, 20), np.int8)  # dirt around (0, 0)
        probs = np.stack([np.ones((20, 20), np.float32), np.zeros((20, 20), np.float32)])
        stamp = int(round(t0 * 1e9))
        self.map_pub.publish(
            semantic_grid_to_msg(labels, probs, ["dirt", "vegetation"], (-4.0, -4.0), 0.4, stamp_ns=stamp), stamp
        )
        wheel = cmd / 0.3
        for i in range(int(seconds * 100)):
            stamp = int(round((t0 + i / 100.0) * 1e9))
            self.cmd_pub.publish(bw.WheelCommand(stamp_ns=stamp, left=wheel, right=wheel), stamp)
            self.state_pub.publish(bw.EstimatorState(stamp_ns=stamp, x=0.1, y=0.1, forward_speed=realized()), stamp)
            if i % 10 == 9:
                threading.Event().wait(0.01)  # let the subscriber's FIFO (256) drain, on a loaded machine too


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


class TruthSim(KinematicSim):
    """KinematicSim plus an all-dirt truth map (sim/truth_map), so the real mapping and speed map run."""

    def setup(self) -> None:
        super().setup()
        self.truth_map = self.publisher("truth_map")
        self.every(0.5, self.publish_truth)

    def on_cmd(self, msg: bw.WheelCommand, info) -> None:
        if np.isfinite(msg.left) and np.isfinite(msg.right):  # the real simulator clamps; so does this one
            limit = self.geometry.max_wheel_speed
            super().on_cmd(
                bw.WheelCommand(
                    left=float(np.clip(msg.left, -limit, limit)), right=float(np.clip(msg.right, -limit, limit))
                ),
                info,
            )

    def publish_truth(self) -> None:
        stamp = self.now_ns()
        self.truth_map.publish(
            label_grid_to_msg(np.zeros((200, 200), np.int8), (-40.0, -40.0), 0.4, "world", stamp), stamp
        )


# ----- MCAP data -------------------------------------------------------------------------------------
T0 = 1_700_000_000_000_000_000
SOURCE = "orig"


def write_synthetic_log(path: Path, robot: str = SOURCE, seconds: float = 2.0) -> list[tuple[str, int, bytes]]:
    """sim/speed 50 Hz, control/wheel_cmd 20 Hz (actuator), mapping/semantic_info 5 Hz, a grid, poses;
    returns (key, log_time, payload) in log order."""
    items = []
    pid = 42

    def add(path_: str, t_ns: int, msg, seq: int) -> None:
        key = f"bw/{robot}/{path_}"
        items.append((key, encoding_for(type(msg)), Header(t_ns, seq, pid), t_ns, msg.SerializeToString()))

    n = int(seconds * 50)
    for i in range(n):
        t = T0 + i * 20_000_000
        add("sim/speed", t, bw.SpeedSample(stamp_ns=t, commanded_speed=1.0 + i * 0.01, realized_speed=0.9), i + 1)
        if i % 5 == 2:
            add("control/wheel_cmd", t + 1_000_000, bw.WheelCommand(stamp_ns=t, left=float(i), right=-1.0), i // 5 + 1)
        if i % 10 == 7:
            add("mapping/semantic_info", t + 2_000_000, bw.SemanticMapInfo(stamp_ns=t), i // 10 + 1)
    labels = np.zeros((10, 12), dtype=np.int8)
    labels[:, 6:] = 1
    labels[0, 0] = -1
    grid = label_grid_to_msg(labels, (-2.0, -2.0), 0.5, frame_id="world", stamp_ns=T0)
    add("sim/truth_map", T0 + 3_000_000, grid, 1)
    items.sort(key=lambda it: it[3])
    writer = LogWriter(path)
    writer.write_batch(items)
    writer.close()
    return [(k, t, p) for k, _, _, t, p in items]


class Sink(Node):
    """Records what arrives under the namespace (except the player's own node topics), in arrival order:
    (path, header stamp, payload, header seq). `player_stopped` turns true when the player's STOPPED
    event arrives: the player's session keeps its messages in order, so everything it sent is in."""

    module = "sink"

    def setup(self) -> None:
        self.got: list[tuple[str, int, bytes, int]] = []
        self.player_stopped = False
        self.subscribe(f"bw/{self.robot}/**", self.on_msg, raw=True, queue="fifo", depth=100_000)

    def on_msg(self, payload: bytes, info: Received) -> None:
        path = info.key.split("/", 2)[2]
        if path == "player/node_event":
            self.player_stopped |= bw.NodeEvent.FromString(payload).kind == bw.NodeEvent.STOPPED
        elif not path.startswith(("player/", "sink/")):
            self.got.append((path, info.header.stamp_ns, payload, info.header.seq))

    def paths(self) -> list[str]:
        return [g[0] for g in self.got]


def recorded_so_far(*paths: Path) -> dict[str, list[bytes]]:
    """{topic: [payload, ...]} of the messages already on disk in MCAP files a recorder may still be
    writing (intact chunks only), so a test waits for what it needs to see recorded instead of sleeping."""
    out: dict[str, list[bytes]] = {}
    for path in paths:
        buf = path.read_bytes() if path.exists() else b""
        topics: dict[int, str] = {}
        for piece in walk(buf):
            for record in piece.inner if piece.inner is not None else [piece.record]:
                if isinstance(record, Channel):
                    topics[record.id] = record.topic
                elif isinstance(record, Message):
                    out.setdefault(topics.get(record.channel_id, "?"), []).append(record.data)
    return out


# ----- Foxglove --------------------------------------------------------------------------------------
SUBPROTOCOLS = [Subprotocol("foxglove.sdk.v1"), Subprotocol("foxglove.websocket.v1")]
OP_MESSAGE_DATA, OP_TIME = 0x01, 0x02


def class_from_schema(schema_name: str, schema_b64: str) -> type:
    """A message class from an advertised protobuf schema (base64 FileDescriptorSet), in a pool of its own."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(schema_b64))
    pool = descriptor_pool.DescriptorPool()
    for file in fds.file:
        pool.Add(file)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))


class FoxgloveClient:
    """Connects, records advertisements, decodes subscribed messages and time, gets/sets parameters."""

    def __init__(self, port: int, timeout_s: float = 40.0):
        self._exit = contextlib.ExitStack()
        self.ws = self._exit.enter_context(self._connect(port, timeout_s))
        self.server_info: dict | None = None
        self.channels: dict[int, dict] = {}
        self.classes: dict[int, type] = {}
        self.subscriptions: dict[int, int] = {}  # subscription id → channel id
        self.messages: dict[str, list[tuple[int, Any]]] = {}  # topic → [(log time, decoded)]
        self.times: list[int] = []
        self.params: dict[str, Any] = {}
        self.statuses: list[dict] = []
        self._ids = itertools.count(1)
        self._lock = threading.Lock()
        self._reader = threading.Thread(target=self._read, daemon=True)
        self._reader.start()

    @staticmethod
    def _connect(port: int, timeout_s: float) -> ClientConnection:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                return connect(f"ws://127.0.0.1:{port}", subprotocols=SUBPROTOCOLS, open_timeout=2, proxy=None)
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.1)

    def close(self) -> None:
        self._exit.close()
        self._reader.join(5)

    def __enter__(self) -> FoxgloveClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ----- receiving ----------------------------------------------------------------------------------
    def _read(self) -> None:
        while True:
            try:
                frame = self.ws.recv()
            except ConnectionClosed:
                return
            if isinstance(frame, str):
                self._on_json(json.loads(frame))
            else:
                self._on_binary(frame)

    def _on_json(self, msg: dict) -> None:
        op = msg["op"]
        with self._lock:
            if op == "serverInfo":
                self.server_info = msg
            elif op == "advertise":
                for channel in msg["channels"]:
                    self.channels[channel["id"]] = channel
            elif op == "parameterValues":
                self.params.update({p["name"]: p.get("value") for p in msg["parameters"]})
            elif op == "status":
                self.statuses.append(msg)

    def _on_binary(self, frame: bytes) -> None:
        if frame[0] == OP_TIME:
            self.times.append(struct.unpack_from("<Q", frame, 1)[0])
        elif frame[0] == OP_MESSAGE_DATA:
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            channel_id = self.subscriptions[sub_id]
            msg = self.classes[channel_id].FromString(frame[13:])
            with self._lock:
                self.messages.setdefault(self.channels[channel_id]["topic"], []).append((log_time, msg))

    # ----- asking ---------------------------------------------------------------------------------------
    def channel(self, topic: str) -> dict | None:
        with self._lock:
            return next((c for c in self.channels.values() if c["topic"] == topic), None)

    def subscribe(self, topic: str) -> None:
        channel = self.channel(topic)
        assert channel is not None, f"{topic} not advertised"
        self.classes[channel["id"]] = class_from_schema(channel["schemaName"], channel["schema"])
        sub_id = next(self._ids)
        self.subscriptions[sub_id] = channel["id"]
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub_id, "channelId": channel["id"]}]}))

    def received(self, topic: str) -> list[tuple[int, Any]]:
        with self._lock:
            return list(self.messages.get(topic, []))

    def get_parameters(self, names: list[str] | None = None) -> None:
        self.ws.send(json.dumps({"op": "getParameters", "parameterNames": names or [], "id": f"get{next(self._ids)}"}))

    def subscribe_parameter_updates(self, names: list[str]) -> None:
        self.ws.send(json.dumps({"op": "subscribeParameterUpdates", "parameterNames": names}))

    def set_parameters(self, values: dict[str, Any]) -> None:
        params = [{"name": n, "value": v} for n, v in values.items()]
        self.ws.send(json.dumps({"op": "setParameters", "parameters": params, "id": f"set{next(self._ids)}"}))


def spawn_bridge(spawn, robot: str) -> int:
    port = free_port()
    spawn("stack.foxglove.bridge", "--robot", robot, "--port", str(port), "--set", "param_refresh_s=0.5")
    return port


# ----- launcher --------------------------------------------------------------------------------------
# module entries, indented for the launch bodies below (dedented as a whole)
TALKER = "module: stack.runtime.demo_nodes\n        args: [talker]"
LISTENER = "module: stack.runtime.demo_nodes\n        args: [listener]"


def pid_gone(pid: int) -> bool:
    """True if no such process (or only a zombie left for init to reap)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] == "Z"
    except FileNotFoundError:
        return True


def group_members(pgids: set[int]) -> list[int]:
    """Live processes whose process group is one of `pgids` (orphans a module could leave)."""
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) in pgids and fields[0] != "Z":
                found.append(int(entry.name))
    return found


class Probe:
    """An in-test node that records wheel commands (left, publisher id) in arrival order, and launcher events."""

    def __init__(self, robot: str, launcher: str = "launcher", modules: Sequence[str] = ()):
        self.node = Node("probe", robot=robot)
        self.cmds: list[tuple[float, int]] = []
        self.events: list[bw.NodeEvent] = []
        self.module_events: list[bw.NodeEvent] = []  # what the `modules` say of themselves, in one FIFO
        self.node.subscribe("control/wheel_cmd", self._on_cmd, queue="fifo", depth=4096)
        self.node.subscribe(f"{launcher}/node_event", lambda m, _: self.events.append(m), queue="fifo", depth=1024)
        for name in modules:
            self.node.subscribe(
                f"{name}/node_event", lambda m, _: self.module_events.append(m), queue="fifo", depth=1024
            )
        self.thread = threading.Thread(target=self.node.run, daemon=True)
        self.thread.start()

    def _on_cmd(self, msg: bw.WheelCommand, info) -> None:
        self.cmds.append((msg.left, info.header.publisher_id if info.header else 0))

    def kinds(self, module_id: str) -> list[str]:
        return [bw.NodeEvent.Kind.Name(e.kind) for e in self.events if e.node == module_id]

    def close(self) -> None:
        self.node.stop()
        self.thread.join(5)
        self.node.close()


class Launch:
    """`bushwhack launch FILE` as a real subprocess, with its output in a file, stopped at the end."""

    def __init__(
        self,
        tmp_path: Path,
        robot: str,
        body: str,
        name: str = "test",
        env: dict | None = None,
        extra: list[str] | None = None,
    ):
        self.robot, self.env = robot, {**os.environ, **(env or {})}
        self.file = tmp_path / f"{name}.yaml"
        self.file.write_text(textwrap.dedent(body))
        self.log_dir = tmp_path / f"logs-{name}"
        self.out_path = tmp_path / f"{name}.out"
        self.out = open(self.out_path, "w")
        self.proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "stack.cli",
                "launch",
                str(self.file),
                "--robot",
                robot,
                "--log-dir",
                str(self.log_dir),
                "--quiet",
                *(extra or []),
            ],
            stdout=self.out,
            stderr=subprocess.STDOUT,
            env=self.env,
        )
        self.pids: set[int] = set()

    def output(self) -> str:
        return self.out_path.read_text()

    def status(self) -> dict:
        with GraphClient(self.robot) as c:
            st = c.call("launcher", "status", {}, 5.0)
        self.pids |= {m["pid"] for m in st["modules"] if m["pid"]}
        return st

    def module(self, module_id: str) -> dict:
        return next(m for m in self.status()["modules"] if m["id"] == module_id)

    def wait_all_alive(self, timeout_s: float = 20.0) -> dict:
        def check() -> bool:
            if self.proc.poll() is not None:
                raise AssertionError(f"launch exited with {self.proc.returncode}:\n{self.output()}")
            try:
                return self.status()["all_alive"]
            except ServiceError:
                return False

        assert wait_until(check, timeout_s, 0.1), self.output()
        return self.status()

    def cli(self, *args: str, timeout: float = 60) -> subprocess.CompletedProcess:
        return subprocess.run(
            [sys.executable, "-m", "stack.cli", *args, "--robot", self.robot],
            env=self.env,
            capture_output=True,
            text=True,
            timeout=timeout,
        )

    def terminate(self, timeout_s: float = 30.0) -> tuple[int, dict[str, str]]:
        """SIGTERM the launcher and wait for it (a deadline, not a measurement). Returns its exit code and
        how it stopped each running module, {id: "SIGTERM" | "SIGKILL"} (from its launcher.log)."""
        self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout_s)
        return code, self.stopped_by()

    def stopped_by(self) -> dict[str, str]:
        logs = sorted(self.log_dir.glob("*/launcher.log"))
        text = logs[-1].read_text() if logs else ""
        return {m[1]: m[2] for m in re.finditer(r"(\S+): stopped pid \d+ \((SIG[A-Z]+), exit code -?\d+\)", text)}

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(5)
        for pid in self.pids:  # never leave anything behind, even when a test failed
            try:
                os.killpg(pid, signal.SIGKILL)
            except OSError:
                pass
        self.out.close()

    def __enter__(self) -> Launch:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


# ----- lockstep stand-ins ------------------------------------------------------------------------------
PATIENT_S = 30.0  # a timeout no healthy run reaches: a result that needs it is a failure, not a wait


class Upstream(Node):
    module = "mapping"

    def setup(self) -> None:
        self.handled: list[int] = []
        self.gate: threading.Event | None = None  # when set up, on_tick holds until the gate opens
        self.entered = threading.Event()
        self.out = self.publisher("mapping/semantic_info")

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.entered.set()
        if self.gate is not None:
            self.gate.wait(PATIENT_S)
        self.out.publish(bw.SemanticMapInfo(stamp_ns=stamp_ns, source=str(tick)), stamp_ns)
        self.handled.append(tick)


class Downstream(Node):
    module = "speedmap"

    def setup(self) -> None:
        self.seen_info: list[str] = []
        self.ticks_with_input: list[tuple[int, str]] = []
        self.subscribe("mapping/semantic_info", lambda m, _: self.seen_info.append(m.source))

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.ticks_with_input.append((tick, self.seen_info[-1] if self.seen_info else ""))


class Sim(Node):
    module = "sim"


# ----- decompression bombs -----------------------------------------------------------------------------
def zstd_zeros_frame(n_bytes: int, declare: bool = True, prefix: bytes = b"") -> bytes:
    """A zstd frame of `prefix` then zeros, n_bytes in all, built from RLE blocks (4 bytes per 128 KiB of
    output): 4 GiB in 131 KB. `declare` writes the frame content size into its header."""
    block = 1 << 17
    head = struct.pack("<I", 0xFD2FB528) + bytes([0xC0 if declare else 0x00, 0x38])  # window 128 KiB
    if declare:
        head += struct.pack("<Q", n_bytes)
    blocks = []
    if prefix:
        blocks.append((0, len(prefix), prefix))  # a raw block
    full, rest = divmod(n_bytes - len(prefix), block)
    blocks += [(1, block, b"\0")] * full + ([(1, rest, b"\0")] if rest else [])
    body = b"".join(
        (int(i == len(blocks) - 1) | (kind << 1) | (size << 3)).to_bytes(3, "little") + content
        for i, (kind, size, content) in enumerate(blocks)
    )
    return head + body


def _xxh32(data: bytes, seed: int = 0) -> int:
    """xxHash32 (the lz4 frame header's checksum)."""
    p1, p2, p3, p4, p5, m = 2654435761, 2246822519, 3266489917, 668265263, 374761393, 0xFFFFFFFF

    def rotl(x: int, r: int) -> int:
        return ((x << r) | (x >> (32 - r))) & m

    n, i = len(data), 0
    if n >= 16:
        v = [(seed + p1 + p2) & m, (seed + p2) & m, seed & m, (seed - p1) & m]
        while i + 16 <= n:
            for k in range(4):
                lane = struct.unpack_from("<I", data, i + 4 * k)[0]
                v[k] = (rotl((v[k] + lane * p2) & m, 13) * p1) & m
            i += 16
        h = (rotl(v[0], 1) + rotl(v[1], 7) + rotl(v[2], 12) + rotl(v[3], 18)) & m
    else:
        h = (seed + p5) & m
    h = (h + n) & m
    while i + 4 <= n:
        h = (rotl((h + struct.unpack_from("<I", data, i)[0] * p3) & m, 17) * p4) & m
        i += 4
    while i < n:
        h = (rotl((h + data[i] * p5) & m, 11) * p1) & m
        i += 1
    h ^= h >> 15
    h = (h * p2) & m
    h ^= h >> 13
    h = (h * p3) & m
    return h ^ (h >> 16)


def lz4_declaring_frame(declared: int, data: bytes = b"\0" * 1024) -> bytes:
    """An lz4 frame whose header declares `declared` bytes of content around a small payload."""
    import lz4.frame

    frame = bytearray(lz4.frame.compress(data, store_size=True, content_checksum=False))
    assert frame[4] & 0x08  # FLG: content size present, 8 bytes after FLG and BD
    frame[6:14] = struct.pack("<Q", declared)
    frame[14] = (_xxh32(bytes(frame[4:14])) >> 8) & 0xFF
    return bytes(frame)


def write_chunk_log(path: Path, compression: str, data: bytes, uncompressed_size: int, indexed: bool = True) -> Path:
    """An MCAP file with one schema, one channel and one chunk of the given bytes (a bomb, or damage); with
    `indexed` a summary (chunk index, statistics) points at the chunk, so readers open it by the index."""
    from mcap.data_stream import RecordBuilder
    from mcap.records import Chunk, ChunkIndex, DataEnd, Footer, Header, Schema, Statistics

    magic = b"\x89MCAP0\r\n"
    b = RecordBuilder()
    Header(profile="", library="bomb").write(b)
    schema = Schema(id=1, name="bushwhack.SpeedSample", encoding="protobuf", data=b"")
    channel = Channel(id=1, schema_id=1, topic="bw/x/sim/speed", message_encoding="protobuf", metadata={})
    schema.write(b)
    channel.write(b)
    chunk_at = len(magic) + b.count
    Chunk(
        message_start_time=0,
        message_end_time=0,
        uncompressed_size=uncompressed_size,
        uncompressed_crc=0,
        compression=compression,
        data=data,
    ).write(b)
    chunk_len = len(magic) + b.count - chunk_at
    DataEnd(data_section_crc=0).write(b)
    summary_at = 0
    if indexed:
        summary_at = len(magic) + b.count
        schema.write(b)
        channel.write(b)
        ChunkIndex(
            message_start_time=0,
            message_end_time=0,
            chunk_start_offset=chunk_at,
            chunk_length=chunk_len,
            message_index_offsets={1: chunk_at + chunk_len},
            message_index_length=0,
            compression=compression,
            compressed_size=len(data),
            uncompressed_size=uncompressed_size,
        ).write(b)
        Statistics(
            message_count=1,
            schema_count=1,
            channel_count=1,
            attachment_count=0,
            metadata_count=0,
            chunk_count=1,
            message_start_time=0,
            message_end_time=0,
            channel_message_counts={1: 1},
        ).write(b)
    Footer(summary_start=summary_at, summary_offset_start=0, summary_crc=0).write(b)
    path.write_bytes(magic + b.end() + magic)
    return path
