"""Counterfactual replay end to end with the runtime's demo nodes: a recorded run's wheel commands
replayed into a freshly started Listener in a fresh namespace, its outputs recorded and compared."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

from mcap.reader import make_reader

from stack.runtime.client import GraphClient
from tests.conftest import wait_until


def test_counterfactual_replays_inputs_into_fresh_modules_and_compares(robot, spawn, tmp_path):
    orig = tmp_path / "orig.mcap"
    rec = spawn("stack.record.recorder", "--robot", robot, "--set", f"output={orig}")
    listener = spawn("stack.runtime.demo_nodes", "listener", "--robot", robot)
    with GraphClient(robot) as c:
        assert wait_until(lambda: {"recorder", "listener"} <= set(c.alive(0.3)), 15, 0.1)
        time.sleep(1.0)
        talker = spawn("stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=20",
                       "--set", "left=1.5")
        assert wait_until(lambda: "control" in c.alive(0.3), 15, 0.1)
        time.sleep(1.5)
    for p in (talker, listener, rec):
        p.send_signal(signal.SIGINT)
        assert p.wait(15) == 0

    new = tmp_path / "cf.mcap"
    res = subprocess.run([sys.executable, "-m", "stack.cli", "log", "counterfactual", str(orig), "-o", str(new),
                          "--inputs", "control/wheel_cmd", "--allow-actuation", "--rate", "2",
                          "--module", "stack.runtime.demo_nodes listener", "--compare", "control/wheel_cmd",
                          "listener/log", "--json"], capture_output=True, text=True, timeout=60)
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
