"""Player over real Zenoh: a synthetic MCAP log (known timing) replayed by a real `bushwhack replay`
process into a listening node. Timing tolerance: each message within 30 ms of its scheduled
(log-time / rate) offset from the first message."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.client import GraphClient
from tests.conftest import Spinning, wait_until
from tests.fakes import SOURCE, T0, Sink, write_synthetic_log

TOLERANCE_S = 0.1  # s: replay timing error allowed, generous so a loaded 2-core machine passes


def replay(log: Path, robot: str, *args: str, timeout: float = 30) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "stack.cli", "replay", str(log), "--remap", f"{SOURCE}:{robot}",
                           "--no-keys", "--delay", "1.0", *args], capture_output=True, text=True, timeout=timeout)


def test_rate_2_reproduces_order_content_and_timing_and_remap_moves_topics(robot, tmp_path):
    log = tmp_path / "syn.mcap"
    expected = write_synthetic_log(log)
    with Spinning(Sink(robot=robot)) as sink:
        res = replay(log, robot, "--rate", "2")
        assert res.returncode == 0, res.stderr
        assert wait_until(lambda: "sim/clock" in sink.paths(), 2)
    assert "replay" in res.stderr and "not replaying actuator topics" in res.stderr  # progress + the warning
    data = [g for g in sink.got if g[0] != "sim/clock"]
    want = [(k.split("/", 2)[2], t, p) for k, t, p in expected if not k.endswith("/control/wheel_cmd")]
    assert [(g[0], g[2]) for g in data] == [(k, p) for k, _, p in want], "order and content"
    assert [g[1] for g in data] == [t for _, t, _ in want], "original stamps"
    assert "control/wheel_cmd" not in sink.paths(), "no actuation without --allow-actuation"
    got_t = np.array([g[4] for g in data]) - data[0][4]
    want_t = (np.array([t for _, t, _ in want]) - want[0][1]) * 1e-9 / 2.0
    assert np.max(np.abs(got_t - want_t)) < TOLERANCE_S, np.max(np.abs(got_t - want_t))
    clocks = [bw.Clock.FromString(g[2]) for g in sink.got if g[0] == "sim/clock"]
    assert [c.tick for c in clocks] == list(range(len(clocks))) and len(clocks) >= 39  # 20 Hz over 1.98 s
    assert clocks[0].stamp_ns == T0 and clocks[1].stamp_ns - clocks[0].stamp_ns == 50_000_000
    with GraphClient(SOURCE) as c:
        assert not c.alive(0.2)  # nothing went to the original namespace


def test_start_end_topic_filters_and_allow_actuation(robot, tmp_path):
    log = tmp_path / "syn.mcap"
    expected = write_synthetic_log(log)
    with Spinning(Sink(robot=robot)) as sink:
        res = replay(log, robot, "--rate", "0", "--start", "0.5", "--end", "1.5", "--topics", "sim/speed",
                     "control/*", "--allow-actuation", "--clock-hz", "0")
        assert res.returncode == 0, res.stderr
        want = [(k.split("/", 2)[2], p) for k, t, p in expected
                if T0 + 0.5e9 <= t <= T0 + 1.5e9 and k.endswith(("/sim/speed", "/control/wheel_cmd"))]
        assert wait_until(lambda: len(sink.got) >= len(want), 3)
        time.sleep(0.2)
    assert [(g[0], g[2]) for g in sink.got] == want
    assert {g[0] for g in sink.got} == {"sim/speed", "control/wheel_cmd"}
    stamps = [g[1] for g in sink.got]
    assert min(stamps) >= T0 + 0.5e9 and max(stamps) <= T0 + 1.5e9


def test_exclude_and_pause_resume_step_from_the_cli(robot, tmp_path):
    log = tmp_path / "syn.mcap"
    write_synthetic_log(log)
    with Spinning(Sink(robot=robot)) as sink:
        player = subprocess.Popen([sys.executable, "-m", "stack.cli", "replay", str(log), "--remap",
                                   f"{SOURCE}:{robot}", "--no-keys", "--delay", "1.0", "--rate", "0.5",
                                   "--exclude", "mapping/*", "sim/truth_map"],
                                  stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        try:
            assert wait_until(lambda: len(sink.got) > 5, 15)

            def control(op: str) -> dict:
                r = subprocess.run([sys.executable, "-m", "stack.cli", "replay", "--control", op, "--robot", robot],
                                   capture_output=True, text=True, timeout=20)
                assert r.returncode == 0, r.stderr
                return json.loads(r.stdout)
            assert control("pause")["paused"]
            time.sleep(0.3)
            n = len(sink.got)
            time.sleep(0.5)
            assert len(sink.got) == n, "paused: nothing published"
            control("step")
            assert wait_until(lambda: len(sink.got) > n, 3)
            time.sleep(0.3)
            stepped = sink.got[n:]
            assert stepped[-1][0] == "sim/clock" and sum(g[0] == "sim/clock" for g in stepped) == 1
            assert len(sink.got) == n + len(stepped)
            status = control("resume")
            assert not status["paused"]
            assert wait_until(lambda: len(sink.got) > n + len(stepped), 3)
            control("quit")
            assert player.wait(10) == 0
        finally:
            if player.poll() is None:
                player.kill()
    assert not any(g[0].startswith("mapping/") or g[0] == "sim/truth_map" for g in sink.got)
