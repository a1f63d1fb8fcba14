"""Real Foxglove clients from npm against the live bridge, one per subprotocol: the npm
`@foxglove/ws-protocol` FoxgloveClient (over `ws`, decoding with protobufjs from the advertised
schemas alone) with its default `foxglove.websocket.v1`, and with `foxglove.sdk.v1` and
`foxglove.sdk.v1.1`. Each lists the channels with their schemas, decodes the speed map (a
foxglove.Grid), sees the server time and sets `speedmap.beta`.

The npm packages (tests/foxglove_client/package.json, exact versions) are installed on first use
into build/foxglove-npm-client (git-ignored) and reused after; without npm or its registry the
test is skipped, saying so.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import subprocess
import time
from pathlib import Path

import pytest

from stack.foxglove.protocols import choose, offered
from stack.speedmap.model import SpeedModel
from stack.speedmap.node import SpeedMapNode
from tests.conftest import Spinning, wait_until
from tests.fakes import RepeatingMapping, spawn_bridge

CLIENT_DIR = Path(__file__).parent / "foxglove_client"
INSTALL_DIR = Path(__file__).parent.parent / "build" / "foxglove-npm-client"


@pytest.fixture(scope="module")
def node_client() -> dict[str, str]:
    """The environment that runs tests/foxglove_client/client.js with its npm packages."""
    node, npm = shutil.which("node"), shutil.which("npm")
    if not node or not npm:
        pytest.skip("Node.js/npm not installed: the npm Foxglove clients cannot run")
    wanted = (CLIENT_DIR / "package.json").read_text()
    installed = INSTALL_DIR / "package.json"
    if not (
        installed.exists()
        and installed.read_text() == wanted
        and (INSTALL_DIR / "node_modules" / "@foxglove" / "ws-protocol").is_dir()
    ):
        INSTALL_DIR.mkdir(parents=True, exist_ok=True)
        installed.write_text(wanted)
        try:
            res = subprocess.run(
                [npm, "install", "--no-audit", "--no-fund", "--no-package-lock"],
                cwd=INSTALL_DIR,
                capture_output=True,
                text=True,
                timeout=300,
            )
        except subprocess.TimeoutExpired:
            pytest.skip("npm install of @foxglove/ws-protocol, ws, protobufjs timed out (registry unreachable?)")
        if res.returncode != 0:
            installed.unlink()
            pytest.skip(
                f"npm install of @foxglove/ws-protocol, ws, protobufjs failed (registry unreachable?): "
                f"{res.stderr.strip().splitlines()[-1:]}"
            )
    return {**os.environ, "NODE_PATH": str(INSTALL_DIR / "node_modules")}


def _listening(port: int) -> bool:
    try:
        socket.create_connection(("127.0.0.1", port), timeout=1).close()
    except OSError:
        return False
    return True


def _run_client(env: dict[str, str], port: int, subprotocol: str, topic: str, param: str, value: float) -> dict:
    res = subprocess.run(
        [
            "node",
            str(CLIENT_DIR / "client.js"),
            f"ws://127.0.0.1:{port}",
            subprotocol,
            topic,
            param,
            str(value),
            "30000",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.stdout, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert res.returncode == 0, out
    return out


def test_subprotocol_negotiation_prefers_the_protocols_every_client_reads():
    assert offered(["foxglove.sdk.v1.1, foxglove.sdk.v1", "x"]) == ["foxglove.sdk.v1.1", "foxglove.sdk.v1", "x"]
    assert choose(["foxglove.websocket.v1"]) == "foxglove.websocket.v1"
    assert choose(["foxglove.sdk.v1.1", "foxglove.sdk.v1"]) == "foxglove.sdk.v1"  # inline schemas win
    assert choose(["foxglove.sdk.v1.1", "foxglove.websocket.v1"]) == "foxglove.websocket.v1"
    assert choose(["foxglove.sdk.v1.1"]) == "foxglove.sdk.v1.1"
    assert choose(["foxglove.sdk.v2", "ros"]) is None and choose([]) is None


def test_npm_clients_with_each_subprotocol_decode_a_grid_and_set_beta(robot, spawn, tmp_path, node_client):
    model_path = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model_path)
    speedmap = SpeedMapNode(robot=robot, overrides={"model_path": str(model_path), "beta": 0.0, "alpha": 0.1})
    map_topic = f"bw/{robot}/speedmap/speed_map"
    with Spinning(speedmap, RepeatingMapping(robot=robot)):
        port = spawn_bridge(spawn, robot)
        assert wait_until(lambda: _listening(port), 20, 0.1)
        for subprotocol, negotiated, beta in (
            ("default", "foxglove.websocket.v1", 1.0),
            ("foxglove.sdk.v1", "foxglove.sdk.v1", 0.5),
            ("foxglove.sdk.v1.1", "foxglove.sdk.v1.1", 0.25),
        ):
            out = _run_client(node_client, port, subprotocol, map_topic, "speedmap.beta", beta)
            assert out["subprotocol"] == negotiated
            assert {"parameters", "time"} <= set(out["capabilities"])
            channels = {c["topic"]: c for c in out["channels"]}
            assert channels[map_topic] == {"topic": map_topic, "encoding": "protobuf", "type": "foxglove.Grid"}
            assert channels[f"bw/{robot}/mapping/semantic_map"]["type"] == "foxglove.Grid"
            assert all(c["type"] for c in out["channels"] if c["encoding"] == "protobuf"), out["channels"]
            grid = out["decoded"][-1]
            assert len(grid["fields"]) == 10 and all(f.startswith("speed@") for f in grid["fields"])
            assert (grid["columns"], grid["cellStride"], grid["rowStride"]) == (30, 10 * 4, 30 * 10 * 4)
            assert grid["bytes"] == 20 * grid["rowStride"]  # 20 rows
            # without a sim clock the server time is the wall clock
            assert abs(int(out["times"][-1]) - time.time_ns()) < 30 * 10**9
            assert wait_until(lambda b=beta: speedmap.p.beta == b, 5), (subprotocol, speedmap.p.beta)
            assert {"id": None, "value": beta} in out["params"]
