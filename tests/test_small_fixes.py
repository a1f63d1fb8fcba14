"""The small ones of issue 15: error texts, `launch --check` typing, lockstep after a dependency has
left, `replay --loop` keeps sim time moving."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.demo_nodes import Talker
from stack.runtime.lockstep import LockstepCoordinator
from tests.conftest import Spinning, wait_until
from tests.fakes import SOURCE, Downstream, Sim, Sink, Upstream, write_synthetic_log


def test_refused_parameter_keeps_its_quotes(robot):
    with Talker("talker", robot=robot) as talker:
        ok, reason = talker.set_param("rate_hz", "NaN")
        assert not ok and reason.endswith("got 'NaN'"), reason


@pytest.mark.slow  # three processes that import every module of the launch
def test_launch_check_types_set_values_and_errors_name_the_module_id(tmp_path, robot):
    launch = tmp_path / "bad.yaml"
    launch.write_text(
        textwrap.dedent("""\
        modules:
          - id: talker
            module: stack.runtime.demo_nodes
            args: [talker]
            set: {rate_hz: fast}
          - id: listener
            module: stack.runtime.demo_nodes
            args: [listener]
        """)
    )
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "launch", str(launch), "--check"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 2 and "nothing was started" in res.stderr
    assert f"{launch}, modules[talker].set: field 'rate_hz': expected a number, got 'fast'" in res.stderr
    good = subprocess.run(
        [sys.executable, "-m", "stack.cli", "launch", str(launch), "--check", "--set", "talker.rate_hz=5"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert good.returncode == 0, good.stderr
    node = subprocess.run(
        [sys.executable, "-m", "stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=fast"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "BW_NODE": "talker"},
    )
    assert node.returncode == 2 and node.stderr.startswith("talker: configuration error: field 'rate_hz'")


def test_ticks_stop_waiting_for_a_dependency_that_has_left(robot):
    up = Upstream("mapping", robot=robot, lockstep=True)
    down = Downstream("speedmap", robot=robot, lockstep=True, after=["mapping"])
    sim = Sim("sim", robot=robot)
    try:
        with Spinning(down):
            with Spinning(up):
                coord = LockstepCoordinator(sim, timeout_s=3.0)
                assert coord.wait_for_participants(["mapping", "speedmap"], 10.0) == []
                for tick in range(1, 4):
                    assert coord.tick(tick, tick * 50_000_000) == []
            # mapping exits (as the mission does when done): speedmap goes on without its acks
            assert wait_until(lambda: "mapping" not in coord.participants(), 5)
            for tick in range(4, 8):
                assert coord.tick(tick, tick * 50_000_000) == [], f"tick {tick}"
            assert [t for t, _ in down.ticks_with_input] == list(range(1, 8))
    finally:
        sim.close()


def test_replay_loop_moves_stamps_and_ticks_on(robot, tmp_path):
    log = tmp_path / "syn.mcap"
    write_synthetic_log(log, seconds=0.5)
    with Spinning(Sink(robot=robot)) as sink:
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "stack.cli",
                "replay",
                str(log),
                "--remap",
                f"{SOURCE}:{robot}",
                "--no-keys",
                "--delay",
                "1.0",
                "--loop",
                "--rate",
                "4",
                "-q",
            ]
        )
        try:
            assert wait_until(lambda: sum(g[0] == "sim/clock" for g in sink.got) >= 30, 30)
        finally:
            proc.terminate()
            proc.wait(10)
    clocks = [bw.Clock.FromString(g[2]) for g in sink.got if g[0] == "sim/clock"]
    ticks, stamps = [c.tick for c in clocks], [c.stamp_ns for c in clocks]
    assert ticks == list(range(len(ticks))), "ticks go on across loops"
    assert all(b - a == 50_000_000 for a, b in zip(stamps, stamps[1:])), "sim time keeps advancing"
    speed = [g[1] for g in sink.got if g[0] == "sim/speed"]
    assert len(speed) > 25 and speed == sorted(set(speed)), "message stamps move on with the clock, never repeat"
