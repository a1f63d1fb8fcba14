"""Counterfactual replay end to end with the runtime's demo nodes: a recorded run's wheel commands
replayed into a freshly started Listener in a fresh namespace, its outputs recorded and compared."""

from __future__ import annotations

import json
import signal
import subprocess
import sys

from foxglove_schemas_protobuf.Log_pb2 import Log
from mcap.reader import make_reader

from stack.runtime.client import GraphClient
from tests.conftest import wait_until
from tests.fakes import recorded_so_far


def test_counterfactual_replays_inputs_into_fresh_modules_and_compares(robot, spawn, tmp_path):
    orig = tmp_path / "orig.mcap"
    rec = spawn("stack.record.recorder", "--robot", robot, "--set", f"output={orig}", "--set", "flush_period_s=0.2")
    listener = spawn("stack.runtime.demo_nodes", "listener", "--robot", robot)
    with GraphClient(robot) as c:
        assert wait_until(lambda: {"recorder", "listener"} <= set(c.alive(0.3)), 15, 0.1)
    # the recorder hears the listener (its periodic status) before the talker starts
    assert wait_until(lambda: any(k.startswith(f"bw/{robot}/listener/") for k in recorded_so_far(orig)), 20, 0.1)
    talker = spawn("stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=20", "--set", "left=1.5")

    def recorded_enough() -> bool:
        got = recorded_so_far(orig)
        logs = [Log.FromString(p).message for p in got.get(f"bw/{robot}/listener/log", [])]
        return len(got.get(f"bw/{robot}/control/wheel_cmd", [])) > 20 and any("first wheel command" in m for m in logs)

    assert wait_until(recorded_enough, 30, 0.1)
    for p in (talker, listener, rec):
        p.send_signal(signal.SIGINT)
        assert p.wait(15) == 0

    new = tmp_path / "cf.mcap"
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "stack.cli",
            "log",
            "counterfactual",
            str(orig),
            "-o",
            str(new),
            "--inputs",
            "control/wheel_cmd",
            "--allow-actuation",
            "--rate",
            "2",
            "--module",
            "stack.runtime.demo_nodes listener",
            "--compare",
            "control/wheel_cmd",
            "listener/log",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    rows = {r["topic"]: r for r in report["topics"]}
    cmds = rows["control/wheel_cmd"]
    assert cmds["original"] > 10 and cmds["new"] == cmds["original"] == cmds["identical"]
    log = rows["listener/log"]
    assert log["original"] >= 1 and log["new"] >= 1 and log["identical"] >= 1
    with open(new, "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    ns = report["namespace"]
    assert f"bw/{ns}/listener/log" in topics and f"bw/{ns}/control/wheel_cmd" in topics
    assert not any(t.startswith(f"bw/{robot}/") for t in topics), "the fresh run stays in its own namespace"
