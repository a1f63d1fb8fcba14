"""Player over real Zenoh: a synthetic MCAP log (known timing) replayed by a real `bushwhack replay`
process into a listening node: order, content, stamps, filters, remapping and pause/step/resume.
When a message is due at a given rate is the pure `due_s`, tested on numbers (no stopwatch)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.record.playback import due_s
from stack.runtime.client import GraphClient
from tests.conftest import Spinning, wait_until
from tests.fakes import SOURCE, T0, Sink, write_synthetic_log


def replay(log: Path, robot: str, *args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run(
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
            *args,
        ],
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_rate_2_reproduces_order_content_and_timing_and_remap_moves_topics(robot, tmp_path):
    log = tmp_path / "syn.mcap"
    expected = write_synthetic_log(log)
    with Spinning(Sink(robot=robot)) as sink:
        res = replay(log, robot, "--rate", "2")
        assert res.returncode == 0, res.stderr
        assert wait_until(lambda: sink.player_stopped, 10)  # everything the player sent is in
    assert "replay" in res.stderr and "not replaying actuator topics" in res.stderr  # progress + the warning
    data = [g for g in sink.got if g[0] != "sim/clock"]
    want = [(k.split("/", 2)[2], t, p) for k, t, p in expected if not k.endswith("/control/wheel_cmd")]
    assert [(g[0], g[2]) for g in data] == [(k, p) for k, _, p in want], "order and content"
    assert [g[1] for g in data] == [t for _, t, _ in want], "original stamps"
    assert "control/wheel_cmd" not in sink.paths(), "no actuation without --allow-actuation"
    clocks = [bw.Clock.FromString(g[2]) for g in sink.got if g[0] == "sim/clock"]
    assert [c.tick for c in clocks] == list(range(len(clocks))) and len(clocks) >= 39  # 20 Hz over 1.98 s
    assert clocks[0].stamp_ns == T0 and clocks[1].stamp_ns - clocks[0].stamp_ns == 50_000_000
    with GraphClient(SOURCE) as c:
        assert not c.alive(0.2)  # nothing went to the original namespace


def test_start_end_topic_filters_and_allow_actuation(robot, tmp_path):
    log = tmp_path / "syn.mcap"
    expected = write_synthetic_log(log)
    with Spinning(Sink(robot=robot)) as sink:
        res = replay(
            log,
            robot,
            "--rate",
            "0",
            "--start",
            "0.5",
            "--end",
            "1.5",
            "--topics",
            "sim/speed",
            "control/*",
            "--allow-actuation",
            "--clock-hz",
            "0",
        )
        assert res.returncode == 0, res.stderr
        want = [
            (k.split("/", 2)[2], p)
            for k, t, p in expected
            if T0 + 0.5e9 <= t <= T0 + 1.5e9 and k.endswith(("/sim/speed", "/control/wheel_cmd"))
        ]
        assert wait_until(lambda: sink.player_stopped, 10)  # everything the player sent is in
    assert [(g[0], g[2]) for g in sink.got] == want
    assert {g[0] for g in sink.got} == {"sim/speed", "control/wheel_cmd"}
    stamps = [g[1] for g in sink.got]
    assert min(stamps) >= T0 + 0.5e9 and max(stamps) <= T0 + 1.5e9


def test_exclude_and_pause_resume_step_from_the_cli(robot, tmp_path):
    log = tmp_path / "syn.mcap"
    write_synthetic_log(log)
    with Spinning(Sink(robot=robot)) as sink:
        player = subprocess.Popen(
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
                "--rate",
                "0.2",
                "--exclude",
                "mapping/*",
                "sim/truth_map",
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            assert wait_until(lambda: len(sink.got) > 5, 15)

            def control(op: str) -> dict:
                r = subprocess.run(
                    [sys.executable, "-m", "stack.cli", "replay", "--control", op, "--robot", robot],
                    capture_output=True,
                    text=True,
                    timeout=20,
                )
                assert r.returncode == 0, r.stderr
                return json.loads(r.stdout)

            def published() -> int:  # the player's own count (asked in-process: quicker than the CLI)
                with GraphClient(robot) as c:
                    return c.call("player", "control", {"op": "status"}, 10.0)["published"]

            assert control("pause")["paused"]
            # the paused loop serves the status: its count stands until a step or resume
            n = published()
            assert wait_until(lambda: len(sink.got) >= n, 10)
            assert len(sink.got) == n and published() == n, "paused: nothing more published"
            control("step")
            stepped_to = published()  # served once the step (up to its clock) is out
            assert wait_until(lambda: len(sink.got) >= stepped_to, 10)
            stepped = sink.got[n:]
            assert stepped[-1][0] == "sim/clock" and sum(g[0] == "sim/clock" for g in stepped) == 1
            assert len(sink.got) == n + len(stepped)
            status = control("resume")
            assert not status["paused"]
            assert wait_until(lambda: len(sink.got) > n + len(stepped), 10)
            # quit: the player ends cleanly (its reply can lose the race with the closing session, so
            # the CLI's answer is checked only when it came)
            quit_ = subprocess.run(
                [sys.executable, "-m", "stack.cli", "replay", "--control", "quit", "--robot", robot],
                capture_output=True,
                text=True,
                timeout=20,
            )
            assert player.wait(20) == 0
            assert quit_.returncode == 1 and "no answer" in quit_.stderr or json.loads(quit_.stdout)["op"] == "quit"
        finally:
            if player.poll() is None:
                player.kill()
    assert not any(g[0].startswith("mapping/") or g[0] == "sim/truth_map" for g in sink.got)


def test_due_time_follows_log_time_over_the_rate():
    anchor_log = T0 + 500_000_000
    assert due_s(100.0, anchor_log, anchor_log, 2.0) == 100.0
    assert due_s(100.0, anchor_log, anchor_log + 1_000_000_000, 2.0) == pytest.approx(100.5)  # 1 s of log at 2×
    assert due_s(100.0, anchor_log, anchor_log + 1_000_000_000, 0.5) == pytest.approx(102.0)
    assert due_s(7.0, anchor_log, anchor_log + 20_000_000, 1.0) == pytest.approx(7.02)
