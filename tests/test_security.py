"""Secured sessions on loopback with the installed Zenoh: who may join, publish the actuator and set parameters.

Every party is a real Zenoh session with its own identity (mTLS certificate or username/password); the
sim-side witness is a Node presenting the simulator's identity, so what it receives is what the simulator's
session would let through.
"""

from __future__ import annotations

import time
from collections import Counter
from pathlib import Path

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.runtime.client import GraphClient, ServiceError
from stack.runtime.demo_nodes import Talker
from stack.runtime.node import Node
from stack.security import keystore
from stack.security import policy as pol
from tests.conftest import Spinning, free_port, wait_until

WHEEL = encoding_for(bw.WheelCommand)


class Witness(Node):
    """Presents the simulator's identity and counts wheel commands by their `left` value."""

    module = "sim"

    def setup(self) -> None:
        self.lefts: Counter = Counter()
        self.subscribe(f"bw/{self.robot}/control/wheel_cmd", self.on_cmd, raw=True)

    def on_cmd(self, payload: bytes, _) -> None:
        msg = bw.WheelCommand()
        msg.ParseFromString(payload)
        self.lefts[msg.left] += 1


def client(robot: str, monkeypatch: pytest.MonkeyPatch, identity: str | None, keys: Path | None) -> GraphClient:
    """A session as `identity` of keystore `keys` (None: no security at all, a plain TCP peer)."""
    with monkeypatch.context() as m:
        if keys is None:
            m.delenv("BW_SECURITY_DIR")
        else:
            m.setenv("BW_SECURITY_DIR", str(keys))
        return GraphClient(robot, identity=identity)


def put_commands(c: GraphClient, robot: str, left: float, n: int) -> None:
    for _ in range(n):
        c.session.put(
            f"bw/{robot}/control/wheel_cmd", bw.WheelCommand(left=left, right=left).SerializeToString(), encoding=WHEEL
        )
        time.sleep(0.01)


def test_only_the_controller_drives_and_only_the_operator_sets_parameters(tmp_path, robot, monkeypatch):
    mode = "mtls"
    modules = [pol.Module("sim", "sim"), pol.Module("control", "control"), pol.Module("mapping", "mapping")]
    keys = keystore.init(tmp_path / "keys", modules, mode).root
    # an attacker's own keystore: a certificate (or password) for "control" that our CA never issued
    forged = keystore.init(tmp_path / "forged", modules, mode).root
    monkeypatch.setenv("BW_SECURITY_DIR", str(keys))
    monkeypatch.setenv("BW_ZENOH_HUB", f"tcp/127.0.0.1:{free_port()}")
    witness = Witness("sim", robot=robot)
    talker = Talker("control", robot=robot, overrides={"rate_hz": 20, "left": 1.0})
    rogue = client(robot, monkeypatch, None, None)
    impostor = client(robot, monkeypatch, "control", forged)
    mapping = client(robot, monkeypatch, "mapping", keys)
    controller = client(robot, monkeypatch, "control", keys)
    operator = client(robot, monkeypatch, None, keys)
    heard_by_rogue: list = []
    rogue_sub = rogue.session.declare_subscriber(f"bw/{robot}/**", heard_by_rogue.append)
    infos: list = []  # the operator reads everything, e.g. the mapping identity's own topics
    info_sub = operator.session.declare_subscriber(f"bw/{robot}/mapping/semantic_info", infos.append)
    try:
        with Spinning(witness, talker):
            assert wait_until(lambda: witness.lefts[1.0] >= 5, 15), witness.lefts
            # the mapping identity is connected and may publish its own topics ...
            assert wait_until(lambda: mapping.session.put(f"bw/{robot}/mapping/semantic_info", b"") or infos, 10)
            # ... but not the actuator; nor may the rogue or the impostor
            put_commands(mapping, robot, 7.0, 20)
            put_commands(rogue, robot, 9.0, 20)
            put_commands(impostor, robot, 8.0, 20)
            put_commands(controller, robot, 3.0, 20)  # the controller's identity may: all 20 arrive
            assert wait_until(lambda: witness.lefts[3.0] == 20, 10), witness.lefts
            assert witness.lefts[7.0] == witness.lefts[8.0] == witness.lefts[9.0] == 0, witness.lefts
            own = bw.WheelCommand(left=9.0, right=9.0).SerializeToString()  # a session hears its own puts
            assert [x for x in heard_by_rogue if x.payload.to_bytes() != own] == []
            assert len(heard_by_rogue) == 20 and impostor.alive(0.5) == [] and rogue.alive(0.5) == []
            assert operator.alive(1.0) == ["control", "sim"]

            assert mapping.param_list("control")["params"]["left"] == 1.0  # reading parameters is open
            with pytest.raises(ServiceError, match="identity 'mapping'"):
                mapping.param_set("control", "left", 5.0, timeout_s=1.5)
            with pytest.raises(ServiceError):
                rogue.param_set("control", "left", 5.0, timeout_s=1.0)
            assert talker.p.left == 1.0
            assert operator.param_set("control", "left", 2.5)["ok"] and talker.p.left == 2.5
            assert wait_until(lambda: witness.lefts[2.5] > 0, 5)
            assert witness.lefts[5.0] == 0
    finally:
        rogue_sub.undeclare()
        info_sub.undeclare()
        for c in (rogue, impostor, mapping, controller, operator):
            c.close()


def test_a_process_without_its_identity_fails_at_start_with_the_reason(tmp_path, robot, monkeypatch):
    keys = keystore.init(tmp_path / "keys", [pol.Module("sim", "sim")]).root
    monkeypatch.setenv("BW_SECURITY_DIR", str(keys))
    monkeypatch.setenv("BW_ZENOH_HUB", f"tcp/127.0.0.1:{free_port()}")
    from stack.config import ConfigError

    with pytest.raises(ConfigError, match="identity 'mapping' is not in the policy of"):
        Witness("mapping", robot=robot)
    (keys / "identities/sim/key.pem").unlink()
    with pytest.raises(ConfigError, match="identity 'sim': missing key.pem"):
        Witness("sim", robot=robot)


def test_usrpwd_admits_only_password_holders(tmp_path, robot, monkeypatch):
    modules = [pol.Module("sim", "sim"), pol.Module("control", "control"), pol.Module("mapping", "mapping")]
    keys = keystore.init(tmp_path / "keys", modules, "usrpwd").root
    forged = keystore.init(tmp_path / "forged", modules, "usrpwd").root  # the same user names, other passwords
    monkeypatch.setenv("BW_SECURITY_DIR", str(keys))
    monkeypatch.setenv("BW_ZENOH_HUB", f"tcp/127.0.0.1:{free_port()}")
    witness = Witness("sim", robot=robot)
    rogue = client(robot, monkeypatch, None, None)
    impostor = client(robot, monkeypatch, "control", forged)
    controller = client(robot, monkeypatch, "control", keys)
    mapping = client(robot, monkeypatch, "mapping", keys)
    try:
        with Spinning(witness):
            assert wait_until(lambda: put_commands(controller, robot, 1.0, 1) or witness.lefts[1.0], 10)
            put_commands(rogue, robot, 9.0, 20)
            put_commands(impostor, robot, 8.0, 20)
            put_commands(controller, robot, 3.0, 20)
            assert wait_until(lambda: witness.lefts[3.0] == 20, 10), witness.lefts
            assert witness.lefts[8.0] == witness.lefts[9.0] == 0, witness.lefts
            assert rogue.alive(0.5) == [] and impostor.alive(0.5) == [] and controller.alive(1.0) == ["sim"]
            # usrpwd is admission only (docs/tutorials/security.md): a member's identity is not checked per topic
            put_commands(mapping, robot, 7.0, 5)
            assert wait_until(lambda: witness.lefts[7.0] == 5, 10)
    finally:
        for c in (rogue, impostor, controller, mapping):
            c.close()


@pytest.mark.parametrize("allow_params", [False, True])
def test_foxglove_bridge_is_read_only_under_security_unless_allowed(tmp_path, robot, monkeypatch, spawn, allow_params):
    from tests.fakes import FoxgloveClient

    modules = [pol.Module("control", "control"), pol.Module("viewer", "viewer", allow_params=allow_params)]
    keys = keystore.init(tmp_path / "keys", modules).root
    monkeypatch.setenv("BW_SECURITY_DIR", str(keys))
    monkeypatch.setenv("BW_ZENOH_HUB", f"tcp/127.0.0.1:{free_port()}")
    port = free_port()
    talker = Talker("control", robot=robot, overrides={"rate_hz": 20, "left": 1.0})
    with Spinning(talker):
        spawn(
            "stack.cli",
            "view",
            "--robot",
            robot,
            "--port",
            str(port),
            "--set",
            "param_refresh_s=0.5",
            *(["--allow-params"] if allow_params else []),
        )
        with FoxgloveClient(port) as fox:
            assert wait_until(lambda: fox.get_parameters() or fox.params.get("control.left") == 1.0, 20, 0.3)
            fox.set_parameters({"control.left": 2.0})
            if allow_params:
                assert wait_until(lambda: talker.p.left == 2.0, 10)
            else:
                assert wait_until(lambda: any("read-only" in s["message"] for s in fox.statuses), 10), fox.statuses
                assert talker.p.left == 1.0 and fox.params.get("control.left") == 1.0


def test_parameter_set_has_its_own_key_and_the_read_key_refuses_it(robot):
    talker = Talker("control", robot=robot, overrides={"rate_hz": 20, "left": 1.0})
    with Spinning(talker), GraphClient(robot) as c:
        assert wait_until(lambda: c.alive(0.5) == ["control"], 10)
        replies = list(c.session.get(f"bw/{robot}/control/@param?op=set;name=left", payload=b"2.0", timeout=5.0))
        assert [r.ok.payload.to_string() for r in replies if r.ok is not None] == [
            '{"ok": false, "error": "op \'set\': @param lists and gets; set through control/@param/set?name=NAME"}'
        ]
        assert talker.p.left == 1.0
        assert c.param_set("control", "left", 2.0) == {"ok": True, "node": "control", "name": "left", "value": 2.0}
        assert talker.p.left == 2.0
