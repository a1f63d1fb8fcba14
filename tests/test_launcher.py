"""The launcher with real processes over real Zenoh on loopback: `bushwhack launch` runs as a subprocess."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.client import GraphClient
from stack.runtime.node import Node
from tests.conftest import free_port, wait_until
from tests.fakes import LISTENER, TALKER, Launch, Probe, group_members, pid_gone


def test_three_module_launch_reaches_all_alive_and_stops_cleanly(tmp_path, robot):
    probe = Probe(robot)
    body = f"""\
    modules:
      - id: talker
        {TALKER}
        set: {{rate_hz: 50}}
      - id: listener
        {LISTENER}
        depends_on: [talker]
      - id: echo
        command: [python, -m, stack.runtime.demo_nodes, listener]
        depends_on: [listener]
    """
    try:
        with Launch(tmp_path, robot, body) as launch:
            st = launch.wait_all_alive()
            assert [m["id"] for m in st["modules"]] == ["talker", "listener", "echo"]
            assert all(m["state"] == "alive" and m["restarts"] == 0 for m in st["modules"])
            pids = {m["id"]: m["pid"] for m in st["modules"]}
            assert wait_until(lambda: launch.module("listener")["receives"].get("control/wheel_cmd", 0) > 10, 5)
            # dependency order: each module started only once the one it depends on was alive
            order = [
                (e.node, bw.NodeEvent.Kind.Name(e.kind))
                for e in probe.events
                if e.kind in (bw.NodeEvent.STARTED, bw.NodeEvent.ALIVE) and e.node != "launcher"
            ]
            assert order == [
                ("talker", "STARTED"),
                ("talker", "ALIVE"),
                ("listener", "STARTED"),
                ("listener", "ALIVE"),
                ("echo", "STARTED"),
                ("echo", "ALIVE"),
            ]
            text = launch.cli("status").stdout
            assert "all alive" in text and "talker" in text and str(pids["echo"]) in text
            code, stopped_by = launch.terminate()
            # stopped cleanly: every module left on SIGTERM (none had to be killed), nothing is left
            assert code == 0 and stopped_by == dict.fromkeys(pids, "SIGTERM"), launch.output()
            assert all(pid_gone(pid) for pid in pids.values())
            assert group_members(set(pids.values())) == []
            run_dir = next(launch.log_dir.iterdir())
            assert {p.name for p in run_dir.iterdir()} >= {"talker.log", "listener.log", "echo.log", "launcher.log"}
            assert "first wheel command" in (run_dir / "listener.log").read_text()
            assert "[listener]" in launch.output() and "first wheel command" in launch.output()
            assert "STOPPED" in probe.kinds("talker")
    finally:
        probe.close()


def test_sigkill_restarts_by_policy_and_never_stays_down(tmp_path, robot):
    probe = Probe(robot)
    body = f"""\
    modules:
      - id: talker
        {TALKER}
        set: {{rate_hz: 50}}
        restart: on-failure
        restart_delay_s: 0.5
      - id: once
        {LISTENER}
        restart: never
        required: false
      - id: listener
        {LISTENER}
        required: false
    """
    try:
        with Launch(tmp_path, robot, body) as launch:
            st = launch.wait_all_alive()
            pids = {m["id"]: m["pid"] for m in st["modules"]}
            assert wait_until(lambda: len(probe.cmds) > 5, 5)
            old_publisher = probe.cmds[-1][1]
            os.kill(pids["talker"], signal.SIGKILL)
            assert wait_until(lambda: launch.module("talker")["pid"] not in (None, pids["talker"]), 10)
            assert wait_until(lambda: launch.module("talker")["state"] == "alive", 10)
            assert launch.module("talker")["restarts"] == 1
            assert wait_until(lambda: probe.cmds[-1][1] != old_publisher, 10)  # a new process talks
            restarting = [e for e in probe.events if e.node == "talker" and e.kind == bw.NodeEvent.RESTARTING]
            assert len(restarting) == 1 and "restart 1/" in restarting[0].detail and "in 0.5 s" in restarting[0].detail
            assert restarting[0].exit_code == -9 and restarting[0].pid == pids["talker"]

            os.kill(pids["once"], signal.SIGKILL)
            # "failed" with "restart: never" is the supervisor's decision: no restart is pending after it
            assert wait_until(lambda: launch.module("once")["state"] == "failed", 10)
            once = launch.module("once")
            assert once["state"] == "failed" and once["pid"] is None and once["restarts"] == 0
            assert "restart: never" in once["message"] and "-9" in once["message"]
            assert "FAILED" in probe.kinds("once")
            assert launch.module("listener")["pid"] == pids["listener"]  # nothing else restarted

            stop = launch.cli("stop", "listener")
            assert stop.returncode == 0, stop.stderr
            assert launch.module("listener")["state"] == "stopped" and pid_gone(pids["listener"])
            start = launch.cli("start", "once")
            assert start.returncode == 0 and "alive" in start.stdout, start.stderr
            assert launch.module("once")["state"] == "alive"
            code, stopped_by = launch.terminate()
            assert code == 0 and stopped_by == {"talker": "SIGTERM", "once": "SIGTERM"}
    finally:
        probe.close()


@pytest.mark.slow  # ~25 s; passed 2 of 4 runs on the loaded 2-core machine (see docs/robustness.md)
def test_a_hung_module_shows_hung_and_on_hang_restart_restarts_it(tmp_path, robot):
    """SIGSTOP: the process lives and its liveliness token too, but its status stops (progress). It
    stayed "alive" with its last rates and was never restarted."""
    body = f"""\
    modules:
      - id: talker
        {TALKER}
        on_hang: restart
        hang_timeout_s: 3
        restart_delay_s: 0.1
      - id: listener
        {LISTENER}
        hang_timeout_s: 3
    """
    with Launch(tmp_path, robot, body) as launch:
        st = launch.wait_all_alive()
        pids = {m["id"]: m["pid"] for m in st["modules"]}
        # (watched in the launcher's output: a client session opened now would have to link with the stopped peer)
        os.kill(pids["listener"], signal.SIGSTOP)
        try:
            assert wait_until(lambda: "listener: hung: no status for" in launch.output(), 30), launch.output()
        finally:
            os.kill(pids["listener"], signal.SIGCONT)
        assert wait_until(lambda: "listener: status again" in launch.output(), 30), launch.output()
        assert launch.module("listener")["pid"] == pids["listener"], "on_hang: report leaves it running"
        assert wait_until(lambda: launch.module("listener")["state"] == "alive", 30), "status again: alive again"
        os.kill(pids["talker"], signal.SIGSTOP)
        assert wait_until(lambda: "talker: hung: no status for" in launch.output(), 30), launch.output()
        assert wait_until(lambda: launch.module("talker")["pid"] not in (None, pids["talker"]), 30)
        assert wait_until(lambda: launch.module("talker")["state"] == "alive", 30)
        assert launch.module("talker")["restarts"] == 1 and pid_gone(pids["talker"])
        assert "hung: no status for" in launch.output()
        launch.terminate()


def test_swap_replaces_a_publisher_without_gap_and_nothing_else_restarts(tmp_path, robot):
    probe = Probe(robot, modules=["talker"])
    body = f"""\
    modules:
      - id: talker
        {TALKER}
        set: {{rate_hz: 50, left: 1.0}}
      - id: listener
        {LISTENER}
    """
    try:
        with Launch(tmp_path, robot, body) as launch:
            st = launch.wait_all_alive()
            pids = {m["id"]: m["pid"] for m in st["modules"]}
            assert wait_until(lambda: len(probe.cmds) > 10, 5)
            old_publisher = probe.cmds[-1][1]
            swap = launch.cli("swap", "talker", "stack.runtime.demo_nodes talker", "--set", "left=2.0")
            assert swap.returncode == 0, swap.stdout + swap.stderr
            assert "ok" in swap.stdout
            assert wait_until(lambda: pid_gone(pids["talker"]), 10)
            seen = len(probe.cmds)
            assert wait_until(lambda: len(probe.cmds) > seen + 10, 10)  # the new one goes on after the old left
            after = launch.status()
            talker = next(m for m in after["modules"] if m["id"] == "talker")
            assert talker["pid"] != pids["talker"] and talker["state"] == "alive" and talker["restarts"] == 0
            assert next(m for m in after["modules"] if m["id"] == "listener")["pid"] == pids["listener"]
            assert pid_gone(pids["talker"])
            # make-before-break: the launcher stopped the old process only once it had heard the new one
            # alive (SWAP_DONE names the new pid), and if the probe heard the new one say ALIVE, that came
            # before the old one said it stopped. (A process's first messages can miss an observer whose
            # direct Zenoh link to it forms a moment later; one CI run here lost the new talker's ALIVE so.)
            done = [e for e in probe.events if e.kind == bw.NodeEvent.SWAP_DONE and e.node == "talker"]
            assert [e.pid for e in done] == [talker["pid"]]
            said = [(bw.NodeEvent.Kind.Name(e.kind), e.pid) for e in probe.module_events]
            assert ("STOPPED", pids["talker"]) in said, said
            if ("ALIVE", talker["pid"]) in said:
                assert said.index(("ALIVE", talker["pid"])) < said.index(("STOPPED", pids["talker"])), said
            # the old talker said 1.0, the new one 2.0; the last ten commands are all the new one's
            assert {left for left, pub in probe.cmds if pub == old_publisher} == {1.0}
            assert {left for left, pub in probe.cmds if pub != old_publisher} == {2.0}
            assert old_publisher not in {pub for _, pub in probe.cmds[-10:]}
            kinds = probe.kinds("talker")
            assert kinds.index("SWAP_BEGIN") < kinds.index("SWAP_DONE")
            assert "RESTARTING" not in kinds and not probe.kinds("listener")[2:]  # listener: STARTED, ALIVE only

            bad = launch.cli("swap", "talker", "python -c 'import time; time.sleep(60)'", "--alive-timeout", "1")
            assert bad.returncode == 1 and "not alive within 1.0 s" in bad.stderr, bad.stderr
            failed = next(e for e in probe.events if e.kind == bw.NodeEvent.SWAP_FAILED)
            assert wait_until(lambda: pid_gone(failed.pid), 3)
            assert launch.module("talker")["pid"] == talker["pid"] and launch.module("talker")["state"] == "alive"
            unknown = launch.cli("swap", "talker", "stack.runtime.nothing_here")
            assert unknown.returncode == 1 and "not found" in unknown.stderr
            assert launch.terminate()[0] == 0
    finally:
        probe.close()


def test_lockstep_swap_loses_no_tick(tmp_path, robot):
    acks: dict[int, set[int]] = {}
    clock: list[int] = []
    watcher = Node("watcher", robot=robot)
    watcher.subscribe(
        "stepper/ack",
        lambda m, i: acks.setdefault(m.tick, set()).add(i.header.publisher_id),
        queue="fifo",
        depth=100000,
    )
    watcher.subscribe("sim/clock", lambda m, _: clock.append(m.tick), queue="fifo", depth=100000)
    thread = threading.Thread(target=watcher.run, daemon=True)
    thread.start()
    body = """\
    time: lockstep
    modules:
      - id: ticker
        module: stack.launcher.testing_nodes
        args: [ticker]
        set: {period_s: 0.01, timeout_s: 2.0}
      - id: stepper
        module: stack.launcher.testing_nodes
        args: [stepper]
        lockstep: true
        depends_on: [ticker]
    """
    try:
        with Launch(tmp_path, robot, body) as launch:
            launch.wait_all_alive()
            assert wait_until(lambda: len(acks) > 20, 10)
            swap = launch.cli("swap", "stepper", "stack.launcher.testing_nodes stepper", "--set", "work_s=0.001")
            assert swap.returncode == 0, swap.stdout + swap.stderr
            assert "acked a tick" in swap.stdout
            swapped_at = clock[-1]
            assert wait_until(lambda: clock[-1] > swapped_at + 50, 20)  # ticks go on after the swap
            end = clock[-1] - 5
            first = min(acks)
            missing = [t for t in range(first, end) if t not in acks]
            assert not missing, f"ticks without an acknowledgement: {missing[:10]}"
            assert len({p for t in range(first, end) for p in acks[t]}) == 2  # old and new both acked
            assert launch.terminate()[0] == 0
            ticker_log = (next(launch.log_dir.iterdir()) / "ticker.log").read_text()
            assert ": late " not in ticker_log and "(0 late so far)" in ticker_log
    finally:
        watcher.stop()
        thread.join(5)
        watcher.close()


def test_two_launches_form_one_stack_through_explicit_endpoints(tmp_path, robot):
    hub_a, hub_b, hub_c, entry = (f"tcp/127.0.0.1:{free_port()}" for _ in range(4))
    host_a = f"""\
    name: launcher_a
    zenoh_endpoints: {{hub: "{hub_a}", listen: ["{entry}"]}}
    modules:
      - id: talker
        {TALKER}
        set: {{rate_hz: 50}}
    """
    host_b = f"""\
    name: launcher_b
    zenoh_endpoints: {{hub: "{hub_b}", connect: ["{entry}"]}}
    modules:
      - id: listener
        {LISTENER}
    """
    alone = host_b.replace("launcher_b", "launcher_c").replace(
        f'hub: "{hub_b}", connect: ["{entry}"]', f'hub: "{hub_c}"'
    )

    def listener_rate(launch: Launch, name: str) -> float:
        reply = launch.cli("status", "--json", "--launcher", name, timeout=20)
        if reply.returncode != 0:
            return 0.0
        return json.loads(reply.stdout)["modules"][0]["receives"].get("control/wheel_cmd", 0.0)

    with (
        Launch(tmp_path, robot, host_a, "a") as a,
        Launch(tmp_path, robot, host_b, "b") as b,
        Launch(tmp_path, robot, alone, "c") as c,
    ):
        b.env["BW_ZENOH_HUB"], c.env["BW_ZENOH_HUB"] = hub_b, hub_c  # status clients join one side only
        assert wait_until(lambda: listener_rate(b, "launcher_b") > 10, 20, 0.2), a.output() + b.output()
        assert wait_until(lambda: "first wheel command" in b.output(), 5)
        # the control: same robot and modules, but no endpoint to host A → hears nothing
        assert listener_rate(c, "launcher_c") == 0.0 and "first wheel command" not in c.output()
        assert a.terminate()[0] == 0 and b.terminate()[0] == 0 and c.terminate()[0] == 0


def test_launch_file_errors_start_nothing(tmp_path, robot):
    bad = tmp_path / "bad.yaml"
    bad.write_text(
        "modules:\n  - id: talker\n    module: stack.runtime.demo_nodes\n  - id: ghost\n"
        "    module: stack.not_a_module\n"
    )
    out = subprocess.run(
        [sys.executable, "-m", "stack.cli", "launch", str(bad), "--robot", robot, "--log-dir", str(tmp_path / "logs")],
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert out.returncode == 2
    assert f"{bad}:5" in out.stderr and "stack.not_a_module" in out.stderr and "nothing was started" in out.stderr
    assert not (tmp_path / "logs").exists()
    with GraphClient(robot) as c:
        assert c.alive(0.5) == []


def test_required_module_failing_for_good_stops_the_launch_nonzero(tmp_path, robot):
    body = f"""\
    modules:
      - id: talker
        {TALKER}
      - id: broken
        command: [python, -c, "import sys; print('no luck'); sys.exit(3)"]
        restart: on-failure
        max_restarts: 1
        restart_delay_s: 0.1
    """
    with Launch(tmp_path, robot, body) as launch:
        code = launch.proc.wait(20)
        out = launch.output()
        assert code == 1, out
        assert "gave up after 1 restarts" in out and "no luck" in out and "required" in out


@pytest.mark.parametrize("signum", [signal.SIGINT])
def test_ctrl_c_stops_in_reverse_order(tmp_path, robot, signum):
    body = f"""\
    modules:
      - id: first
        {TALKER}
      - id: second
        {LISTENER}
        depends_on: [first]
    """
    with Launch(tmp_path, robot, body) as launch:
        pids = {m["id"]: m["pid"] for m in launch.wait_all_alive()["modules"]}
        launch.proc.send_signal(signum)
        assert launch.proc.wait(6) == 0
        out = launch.output()
        assert out.index("second: stopped") < out.index("first: stopped")
        assert all(pid_gone(p) for p in pids.values())


def test_alive_timeout_and_process_alive_check(tmp_path, robot):
    body = """\
    modules:
      - id: mute
        command: [python, -c, "import time; time.sleep(60)"]
        alive_timeout_s: 1.0
        restart: never
        required: false
      - id: daemon
        command: [python, -c, "import time; time.sleep(60)"]
        alive_check: process
    """
    with Launch(tmp_path, robot, body) as launch:
        assert wait_until(lambda: launch.module("daemon")["state"] == "alive", 10, 0.1), launch.output()
        mute_pid = launch.module("mute")["pid"]
        assert wait_until(lambda: launch.module("mute")["state"] == "failed", 5, 0.1)
        assert "not alive within 1.0 s" in launch.module("mute")["message"] and pid_gone(mute_pid)
        assert launch.terminate()[0] == 0


def test_modules_do_not_outlive_a_killed_launcher(tmp_path, robot):
    body = f"""\
    modules:
      - id: talker
        {TALKER}
    """
    with Launch(tmp_path, robot, body) as launch:
        pid = launch.wait_all_alive()["modules"][0]["pid"]
        launch.proc.send_signal(signal.SIGKILL)
        launch.proc.wait(5)
        assert wait_until(lambda: pid_gone(pid), 5), "the module outlived its launcher"
