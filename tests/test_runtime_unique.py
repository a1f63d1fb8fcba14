"""One node per id and namespace; one launch per name and namespace unless asked."""

from __future__ import annotations

import subprocess
import sys

import pytest

from stack.runtime.client import GraphClient
from stack.runtime.node import Node
from stack.runtime.unique import DuplicateNode
from tests.conftest import wait_until
from tests.fakes import TALKER, Launch


def test_a_second_node_with_a_live_id_refuses_to_start(robot):
    first = Node("talker", robot=robot)
    try:
        with pytest.raises(DuplicateNode, match=f"node 'talker' in namespace '{robot}' is already alive"):
            Node("talker", robot=robot)
        Node("talker", robot=robot + "x").close()  # another namespace: fine
    finally:
        first.close()
    Node("talker", robot=robot).close()  # the first one has left: the id is free again


@pytest.mark.slow  # a launch and two more processes: ~20 s on this machine
def test_second_process_and_second_launch_exit_2_naming_the_clash(tmp_path, robot, spawn):
    body = f"""\
    modules:
      - id: talker
        {TALKER}
    """
    with Launch(tmp_path, robot, body) as launch:
        launch.wait_all_alive()
        twin = subprocess.run(
            [sys.executable, "-m", "stack.runtime.demo_nodes", "talker", "--robot", robot, "--name", "talker"],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert twin.returncode == 2
        assert f"node 'talker' in namespace '{robot}' is already alive" in twin.stderr
        assert "Traceback" not in twin.stderr
        second = subprocess.run(
            [
                sys.executable,
                "-m",
                "stack.cli",
                "launch",
                str(launch.file),
                "--robot",
                robot,
                "--log-dir",
                str(tmp_path / "second"),
                "--quiet",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert second.returncode == 2, second.stdout + second.stderr
        assert "another launch is running" in second.stderr and "node 'launcher'" in second.stderr
        assert "nothing was started" in second.stderr
        with GraphClient(robot) as c:  # the first launch is untouched: one talker, still alive
            assert wait_until(lambda: c.alive(0.3) == ["launcher", "talker"], 5)
        assert launch.module("talker")["restarts"] == 0
        assert launch.terminate()[0] == 0
