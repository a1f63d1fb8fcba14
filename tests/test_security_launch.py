"""Launches as real processes: the swap service refuses command lines over Zenoh; a secured stack on loopback."""

from __future__ import annotations

import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for, message_class
from stack.runtime.client import GraphClient, ServiceError
from stack.security.layout import Keystore
from stack.speedmap.model import SpeedModel
from tests.conftest import free_port, wait_until
from tests.fakes import LISTENER, TALKER, Launch, Probe


def test_swap_over_zenoh_refuses_a_command_line_and_starts_nothing(tmp_path, robot):
    marker = tmp_path / "pwned"
    probe = Probe(robot)
    body = f"""\
    modules:
      - id: talker
        {TALKER}
      - id: listener
        {LISTENER}
    """
    try:
        with Launch(tmp_path, robot, body) as launch:
            st = launch.wait_all_alive()
            pids = {m["id"]: m["pid"] for m in st["modules"]}
            events_before = len(probe.events)
            with GraphClient(robot) as c:
                reply = c.call("launcher", "swap", {"module_id": "talker", "command": ["sh", "-c", f"id > {marker}"]})
                other = c.call(
                    "launcher",
                    "swap",
                    {"module_id": "talker", "module": "stack.cli", "args": ["launch", str(launch.file)]},
                )
            assert reply == {
                "ok": False,
                "error": f"command lines are not accepted over the network ('sh -c 'id > "
                f"{marker}''); name the command exactly in the launch file's swap_allow list to make it "
                "swappable",
            }
            assert not other["ok"] and "module 'stack.cli' is not named by the launch file" in other["error"]
            after = launch.status()
            assert {m["id"]: m["pid"] for m in after["modules"]} == pids and after["all_alive"]
            assert not marker.exists()
            kinds = [bw.NodeEvent.Kind.Name(e.kind) for e in probe.events[events_before:]]
            assert "STARTED" not in kinds and "SWAP_BEGIN" not in kinds, kinds
            # from this machine's terminal, `bushwhack swap` goes through the launcher's local socket,
            # where a command line the launch file does not name is accepted
            cli = launch.cli("swap", "talker", "python -m stack.runtime.demo_nodes talker --set left=4.0")
            assert cli.returncode == 0 and "ok" in cli.stdout, cli.stdout + cli.stderr
            assert launch.module("talker")["spec"].endswith("demo_nodes talker --set left=4.0")
            assert Path(after["local_control"]).stat().st_mode & 0o077 == 0
            assert launch.terminate()[0] == 0
            assert not Path(after["local_control"]).exists()
    finally:
        probe.close()


def _stack_body(model: str, hub: str) -> str:
    # Realtime, as on a robot: the controller publishes at 20 Hz, so a faster publisher would win the wheels
    # (unsecured, the attack below moved the robot 9.9 m in 2.7 s; docs/tutorials/security.md).
    return f"""\
    time: realtime
    security: keys
    zenoh_endpoints: {{hub: {hub}}}
    defaults: {{restart: never, alive_timeout_s: 90}}
    modules:
      - id: sim
        module: sim.node
        params: sim.yaml
        set: {{start: [66.0, 30.0, 0.0]}}
      - id: mapping
        module: stack.mapping.node
        params: mapping.yaml
        depends_on: [sim]
      - id: speedmap
        module: stack.speedmap.node
        params: speedmap.yaml
        depends_on: [mapping]
        set: {{model_path: {model}}}
      - id: control
        module: stack.control.node
        params: mppi.yaml
        depends_on: [speedmap, mission]
        set: {{mppi.num_rollouts: 200}}
      - id: mission
        module: stack.control.mission_node
        params: mission.yaml
        depends_on: [sim]
        set: {{goals: []}}
    """


@pytest.mark.slow
def test_secured_stack_on_loopback_keeps_rogues_out_and_drives(tmp_path, robot, monkeypatch):
    """The issue's must-show: a secured launch of sim, mapping, speed map, MPPI controller and mission."""
    model = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model)
    hub = f"tcp/127.0.0.1:{free_port()}"
    launch_file = tmp_path / "secure.yaml"
    launch_file.write_text(textwrap.dedent(_stack_body(str(model), hub)))
    init = subprocess.run(
        [sys.executable, "-m", "stack.cli", "security", "init", str(tmp_path / "keys"), "--launch", str(launch_file)],
        capture_output=True,
        text=True,
        cwd=tmp_path,
        timeout=60,
    )
    assert init.returncode == 0, init.stderr
    keys = Keystore(tmp_path / "keys").root
    monkeypatch.setenv("BW_ZENOH_HUB", hub)
    monkeypatch.setenv("BW_SECURITY_DIR", str(keys))  # the test's own clients: the operator unless told
    with Launch(tmp_path, robot, _stack_body(str(model), hub), name="secure") as launch:
        launch.wait_all_alive(120)
        with monkeypatch.context() as m:  # a plain process on the same machine, as in the report
            m.delenv("BW_SECURITY_DIR")
            rogue = GraphClient(robot)
        mapping = GraphClient(robot, identity="mapping")
        operator = GraphClient(robot)
        poses: list = []
        pose_sub = operator.session.declare_subscriber(f"bw/{robot}/sim/ground_truth", poses.append)
        heard_by_rogue: list = []
        rogue_sub = rogue.session.declare_subscriber(f"bw/{robot}/**", heard_by_rogue.append)
        try:

            def pose(index: int = -1):
                msg = message_class("foxglove.PoseInFrame")()
                msg.ParseFromString(poses[index].payload.to_bytes())
                return msg

            def position(index: int = -1) -> tuple[float, float]:
                p = pose(index).pose.position
                return p.x, p.y

            assert wait_until(lambda: len(poses) > 60, 60)  # past the drop onto the terrain
            first = len(poses) - 1
            start = position(first)
            full_speed = bw.WheelCommand(left=16.0, right=16.0).SerializeToString()
            for _ in range(400):  # 2 s of full-speed commands at 200 Hz from the rogue and the mapping identity
                for c in (rogue, mapping):
                    c.session.put(f"bw/{robot}/control/wheel_cmd", full_speed, encoding=encoding_for(bw.WheelCommand))
                time.sleep(0.005)
            n = len(poses)
            assert wait_until(lambda: len(poses) > n + 20, 30)
            moved = ((position()[0] - start[0]) ** 2 + (position()[1] - start[1]) ** 2) ** 0.5
            sim_s = (pose().timestamp.ToNanoseconds() - pose(first).timestamp.ToNanoseconds()) * 1e-9
            assert sim_s > 2.0 and moved < 0.1, f"the robot moved {moved:.2f} m in {sim_s:.1f} s"
            assert [s for s in heard_by_rogue if s.payload.to_bytes() != full_speed] == []
            beta = operator.param_get("speedmap", "beta")["value"]
            with pytest.raises(ServiceError):
                mapping.param_set("speedmap", "beta", 0.0, timeout_s=2.0)
            with pytest.raises(ServiceError):
                mapping.call("mission", "goal", {"goals": [[200.0, 30.0]]}, timeout_s=2.0)
            assert operator.param_get("speedmap", "beta")["value"] == beta != 0.0
            assert operator.param_set("speedmap", "beta", 0.9)["ok"]
            assert operator.param_get("speedmap", "beta")["value"] == 0.9
            goal = launch.cli("goal", "76", "30")
            assert goal.returncode == 0, goal.stderr
            assert wait_until(lambda: ((position()[0] - 76) ** 2 + (position()[1] - 30) ** 2) ** 0.5 < 4.0, 60), (
                position()
            )
            print(
                f"rogue + mapping identity, 2 s of full-speed wheel commands: robot moved {moved:.3f} m in "
                f"{sim_s:.1f} s of sim time; the rogue heard {len(heard_by_rogue) - 400} messages of the stack"
            )
        finally:
            pose_sub.undeclare()
            rogue_sub.undeclare()
            for c in (rogue, mapping, operator):
                c.close()
        assert launch.terminate()[0] == 0
