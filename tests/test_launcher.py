"""The launcher with real processes over real Zenoh on loopback: `bushwhack launch` runs as a subprocess."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import threading
import time
from pathlib import Path

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.client import GraphClient, ServiceError
from stack.runtime.node import Node
from tests.conftest import free_port, wait_until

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
    """An in-test node that records wheel commands (receipt time, left, publisher) and launcher events."""

    def __init__(self, robot: str, launcher: str = "launcher"):
        self.node = Node("probe", robot=robot)
        self.cmds: list[tuple[float, float, int]] = []
        self.events: list[bw.NodeEvent] = []
        self.node.subscribe("control/wheel_cmd", self._on_cmd, queue="fifo", depth=4096)
        self.node.subscribe(f"{launcher}/node_event", lambda m, _: self.events.append(m), queue="fifo", depth=1024)
        self.thread = threading.Thread(target=self.node.run, daemon=True)
        self.thread.start()

    def _on_cmd(self, msg: bw.WheelCommand, info) -> None:
        self.cmds.append((time.monotonic(), msg.left, info.header.publisher_id if info.header else 0))

    def kinds(self, module_id: str) -> list[str]:
        return [bw.NodeEvent.Kind.Name(e.kind) for e in self.events if e.node == module_id]

    def close(self) -> None:
        self.node.stop()
        self.thread.join(5)
        self.node.close()


class Launch:
    """`bushwhack launch FILE` as a real subprocess, with its output in a file, stopped at the end."""

    def __init__(self, tmp_path: Path, robot: str, body: str, name: str = "test", env: dict | None = None,
                 extra: list[str] | None = None):
        self.robot, self.env = robot, {**os.environ, **(env or {})}
        self.file = tmp_path / f"{name}.yaml"
        self.file.write_text(textwrap.dedent(body))
        self.log_dir = tmp_path / f"logs-{name}"
        self.out_path = tmp_path / f"{name}.out"
        self.out = open(self.out_path, "w")
        self.proc = subprocess.Popen([sys.executable, "-m", "stack.cli", "launch", str(self.file), "--robot", robot,
                                      "--log-dir", str(self.log_dir), "--quiet", *(extra or [])],
                                     stdout=self.out, stderr=subprocess.STDOUT, env=self.env)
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
        return subprocess.run([sys.executable, "-m", "stack.cli", *args, "--robot", self.robot], env=self.env,
                              capture_output=True, text=True, timeout=timeout)

    def terminate(self, timeout_s: float = 8.0) -> tuple[int, float]:
        t0 = time.monotonic()
        self.proc.send_signal(signal.SIGTERM)
        code = self.proc.wait(timeout_s)
        return code, time.monotonic() - t0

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
            order = [(e.node, bw.NodeEvent.Kind.Name(e.kind)) for e in probe.events
                     if e.kind in (bw.NodeEvent.STARTED, bw.NodeEvent.ALIVE) and e.node != "launcher"]
            assert order == [("talker", "STARTED"), ("talker", "ALIVE"), ("listener", "STARTED"),
                             ("listener", "ALIVE"), ("echo", "STARTED"), ("echo", "ALIVE")]
            text = launch.cli("status").stdout
            assert "all alive" in text and "talker" in text and str(pids["echo"]) in text
            code, took = launch.terminate()
            assert code == 0 and took < 5.0, launch.output()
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
            old_publisher = probe.cmds[-1][2]
            killed_at = time.monotonic()
            os.kill(pids["talker"], signal.SIGKILL)
            assert wait_until(lambda: launch.module("talker")["pid"] not in (None, pids["talker"]), 2.0)
            restarted_in = time.monotonic() - killed_at
            assert wait_until(lambda: launch.module("talker")["state"] == "alive", 5)
            assert launch.module("talker")["restarts"] == 1
            assert wait_until(lambda: probe.cmds[-1][2] != old_publisher and probe.cmds[-1][0] > killed_at, 5)
            assert "RESTARTING" in probe.kinds("talker") and restarted_in < 2.0

            os.kill(pids["once"], signal.SIGKILL)
            assert wait_until(lambda: launch.module("once")["state"] == "failed", 3)
            time.sleep(1.0)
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
            code, took = launch.terminate()
            assert code == 0 and took < 5.0
    finally:
        probe.close()


def test_swap_replaces_a_publisher_without_gap_and_nothing_else_restarts(tmp_path, robot):
    probe = Probe(robot)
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
            t0 = time.monotonic()
            swap = launch.cli("swap", "talker", "stack.runtime.demo_nodes talker", "--set", "left=2.0")
            swap_done = time.monotonic()
            assert swap.returncode == 0, swap.stdout + swap.stderr
            assert "ok" in swap.stdout
            time.sleep(1.0)
            after = launch.status()
            talker = next(m for m in after["modules"] if m["id"] == "talker")
            assert talker["pid"] != pids["talker"] and talker["state"] == "alive" and talker["restarts"] == 0
            assert next(m for m in after["modules"] if m["id"] == "listener")["pid"] == pids["listener"]
            assert pid_gone(pids["talker"])
            window = [c for c in probe.cmds if c[0] >= t0 - 0.5]
            gaps = [b[0] - a[0] for a, b in zip(window, window[1:])]
            assert max(gaps) < 1.0, f"gap of {max(gaps):.2f} s"
            assert {c[1] for c in window} == {1.0, 2.0}
            assert all(c[1] == 2.0 for c in probe.cmds if c[0] > swap_done + 0.5)  # the old one is gone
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
    watcher.subscribe("stepper/ack", lambda m, i: acks.setdefault(m.tick, set()).add(i.header.publisher_id),
                      queue="fifo", depth=100000)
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
            time.sleep(1.0)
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
    alone = host_b.replace("launcher_b", "launcher_c").replace(f'hub: "{hub_b}", connect: ["{entry}"]',
                                                               f'hub: "{hub_c}"')

    def listener_rate(launch: Launch, name: str) -> float:
        reply = launch.cli("status", "--json", "--launcher", name, timeout=20)
        if reply.returncode != 0:
            return 0.0
        return json.loads(reply.stdout)["modules"][0]["receives"].get("control/wheel_cmd", 0.0)

    with (Launch(tmp_path, robot, host_a, "a") as a, Launch(tmp_path, robot, host_b, "b") as b,
          Launch(tmp_path, robot, alone, "c") as c):
        b.env["BW_ZENOH_HUB"], c.env["BW_ZENOH_HUB"] = hub_b, hub_c  # status clients join one side only
        assert wait_until(lambda: listener_rate(b, "launcher_b") > 10, 20, 0.2), a.output() + b.output()
        assert wait_until(lambda: "first wheel command" in b.output(), 5)
        # the control: same robot and modules, but no endpoint to host A → hears nothing
        assert listener_rate(c, "launcher_c") == 0.0 and "first wheel command" not in c.output()
        assert a.terminate()[0] == 0 and b.terminate()[0] == 0 and c.terminate()[0] == 0


def test_launch_file_errors_start_nothing(tmp_path, robot):
    bad = tmp_path / "bad.yaml"
    bad.write_text("modules:\n  - id: talker\n    module: stack.runtime.demo_nodes\n  - id: ghost\n"
                   "    module: stack.not_a_module\n")
    t0 = time.monotonic()
    out = subprocess.run([sys.executable, "-m", "stack.cli", "launch", str(bad), "--robot", robot, "--log-dir",
                          str(tmp_path / "logs")], capture_output=True, text=True, timeout=30)
    assert out.returncode == 2 and time.monotonic() - t0 < 10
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
