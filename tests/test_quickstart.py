"""The README's quickstart, as a user runs it after set-up: the live stack, a goal, Foxglove.

`bushwhack launch launch/live.yaml`, `bushwhack goal 92 29`, `bushwhack echo mission/nav_status`, and a Foxglove
client on the bridge. The one difference from the README: the model is a fresh file instead of the one
`bushwhack demo` trains (`--set speedmap.model_path=...`), and the bridge takes a free port.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.speedmap.model import SpeedModel
from tests.conftest import free_port, wait_until
from tests.fakes import FoxgloveClient, Launch

REPO = Path(__file__).resolve().parents[1]


@pytest.mark.slow  # a realtime stack of seven processes: 30 s and more
def test_quickstart_live_stack_goal_and_foxglove(tmp_path, robot):
    model = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=0).save(model)
    port = free_port()
    body = f"include: {REPO / 'launch/live.yaml'}\n"
    extra = ["--set", f"speedmap.model_path={model}", "--set", f"viewer.port={port}"]
    with Launch(tmp_path, robot, body, name="live", extra=extra) as launch:
        status = launch.wait_all_alive(300)
        assert {m["id"] for m in status["modules"]} == {
            "sim",
            "estimation",
            "mapping",
            "speedmap",
            "control",
            "mission",
            "viewer",
        }
        goal = launch.cli("goal", "92", "29")
        assert goal.returncode == 0, goal.stdout + goal.stderr
        echo = launch.cli("echo", "mission/nav_status", "-n", "1", "--timeout", "60", "--json")
        assert echo.returncode == 0, echo.stderr
        nav = json.loads(echo.stdout)["msg"]
        assert nav["state"] == bw.NavStatus.State.Name(bw.NavStatus.ACTIVE)
        assert (nav["goal_x"], nav["goal_y"]) == (92.0, 29.0) and nav["distance_to_goal_m"] > 3.0
        with FoxgloveClient(port) as viewer:
            speed_map = f"bw/{robot}/speedmap/speed_map"
            assert wait_until(lambda: viewer.channel(speed_map) is not None, 60)
            viewer.subscribe(speed_map)
            assert wait_until(lambda: len(viewer.received(speed_map)) > 0, 60)
        assert launch.terminate()[0] == 0, launch.output()
