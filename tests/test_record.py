"""Recorder over real Zenoh with separate processes: what is published is what the file holds."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections import defaultdict

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from stack.experiments.loadgen import RAW_ENCODING
from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.client import GraphClient
from tests.conftest import wait_until
from tests.fakes import recorded_so_far


def _alive(robot: str, name: str, timeout_s: float = 15.0) -> bool:
    with GraphClient(robot) as c:
        return wait_until(lambda: name in c.alive(0.3), timeout_s, 0.1)


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        factory, decoders, msgs = DecoderFactory(), {}, []
        for s, c, m in reader.iter_messages(log_time_order=False):
            if c.id not in decoders:
                decoders[c.id] = factory.decoder_for(c.message_encoding, s)  # None for raw channels
            msgs.append((s, c, m, decoders[c.id](m.data) if decoders[c.id] else None))
    return summary, meta, msgs


def test_file_from_running_nodes_reads_back_with_the_mcap_reader(robot, spawn, tmp_path):
    out = tmp_path / "run.mcap"
    rec = spawn("stack.record.recorder", "--robot", robot, "--set", f"output={out}", "--set", "flush_period_s=0.2")
    assert _alive(robot, "recorder")
    talker = spawn("stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=20")
    gen = spawn(
        "stack.experiments.loadgen",
        "--robot",
        robot,
        "--duration",
        "1.5",
        "--small-rate",
        "400",
        "--grid-rate",
        "10",
        "--grid-kb",
        "50",
        "--raw-rate",
        "10",
        "--delay",
        "1.0",
    )
    cmd_key, event_key = f"bw/{robot}/control/wheel_cmd", f"bw/{robot}/control/node_event"
    # the recorder hears the talker (so its parameter events will reach it too) before the change
    assert wait_until(lambda: recorded_so_far(out).get(cmd_key), 20, 0.1)
    with GraphClient(robot) as c:
        assert c.param_set("control", "left", 2.0)["ok"]
    out_text, _ = gen.communicate(timeout=30)
    sent = json.loads(out_text.strip().splitlines()[-1])
    if not wait_until(lambda: all(len(recorded_so_far(out).get(k, [])) >= n for k, n in sent.items()), 20, 0.1):
        have = {k: len(recorded_so_far(out).get(k, [])) for k in sent}
        rec.send_signal(signal.SIGINT)
        log = rec.communicate(timeout=15)[0]
        pytest.fail(f"sent {sent}, recorded {have}; recorder said:\n{log}")
    talker.send_signal(signal.SIGINT)
    talker.wait(10)

    def talker_stopped() -> bool:
        events = [bw.NodeEvent.FromString(p) for p in recorded_so_far(out).get(event_key, [])]
        return any(e.kind == bw.NodeEvent.STOPPED for e in events)

    assert wait_until(talker_stopped, 20, 0.1)
    rec.send_signal(signal.SIGINT)
    assert rec.wait(15) == 0, rec.stdout.read()

    summary, meta, msgs = _read(out)
    by_topic = defaultdict(list)
    for schema, channel, message, decoded in msgs:
        by_topic[channel.topic].append((schema, channel, message, decoded))
    for key, n in sent.items():
        seqs = sorted(m.sequence for _, _, m, _ in by_topic[key])
        assert len(by_topic[key]) == n, f"{key}: recorded {len(by_topic[key])}, published {n}: {seqs}"
    speed = by_topic[f"bw/{robot}/sim/speed"]
    assert speed[0][0].name == "bushwhack.SpeedSample" and speed[0][0].encoding == "protobuf"
    assert speed[0][1].message_encoding == "protobuf" and type(speed[0][3]).__name__ == "SpeedSample"
    assert [m.sequence for _, _, m, _ in speed] == list(range(1, len(speed) + 1))
    grid = by_topic[f"bw/{robot}/mapping/semantic_map"][0]
    assert grid[0].name == "foxglove.Grid" and len(grid[3].data) > 40_000
    raw = by_topic[f"bw/{robot}/loadgen/blob"]
    assert raw[0][0] is None and raw[0][1].message_encoding == RAW_ENCODING and raw[0][3] is None
    assert raw[0][2].data == b"blob 0"
    # logs, parameter changes and node events are recorded like any topic
    events = by_topic[f"bw/{robot}/control/param_event"]
    assert len(events) == 1 and events[0][3].name == "left" and json.loads(events[0][3].new_value_json) == 2.0
    assert any(d.kind == d.STOPPED for *_, d in by_topic[f"bw/{robot}/control/node_event"])
    assert any("parameter left" in d.message for *_, d in by_topic[f"bw/{robot}/control/log"])
    cmds = by_topic[f"bw/{robot}/control/wheel_cmd"]
    assert {d.left for *_, d in cmds} == {1.0, 2.0}
    for topic, items in by_topic.items():
        stamps = [m.publish_time for _, _, m, _ in items]
        assert stamps == sorted(stamps), f"stamps out of order on {topic}"
        assert [m.log_time for _, _, m, _ in items] == sorted(m.log_time for _, _, m, _ in items)
    assert speed[0][2].publish_time == speed[0][3].stamp_ns  # publish_time = the message's own stamp
    assert all(c.metadata.get("publisher_id") for c in summary.channels.values())
    assert summary.statistics.chunk_count >= 1
    info = meta["bushwhack"]
    assert info["robot"] == robot and len(info["git_revision"]) == 40
    assert json.loads(info["recorder"])["output"] == str(out)


def test_include_exclude_patterns_and_split(robot, spawn, tmp_path):
    out = tmp_path / "part.mcap"
    rec = spawn(
        "stack.cli",
        "record",
        "sim/*",
        "mapping/*",
        "--exclude",
        "mapping/semantic_map",
        "-o",
        str(out),
        "--robot",
        robot,
        "--split-duration",
        "0.6",
        "-q",
    )
    assert _alive(robot, "recorder")
    gen = spawn(
        "stack.experiments.loadgen",
        "--robot",
        robot,
        "--duration",
        "1.5",
        "--small-rate",
        "200",
        "--grid-rate",
        "5",
        "--grid-kb",
        "5",
        "--raw-rate",
        "10",
        "--delay",
        "1.0",
    )
    sent = json.loads(gen.communicate(timeout=30)[0].strip().splitlines()[-1])
    speed_key = f"bw/{robot}/sim/speed"
    assert wait_until(
        lambda: len(recorded_so_far(*tmp_path.glob("part_*.mcap")).get(speed_key, [])) >= sent[speed_key], 20, 0.1
    )
    rec.send_signal(signal.SIGINT)
    assert rec.wait(15) == 0
    files = sorted(tmp_path.glob("part_*.mcap"))
    assert len(files) >= 2, files
    topics, count = set(), 0
    for f in files:
        _, meta, msgs = _read(f)
        assert "bushwhack" in meta  # every part carries the provenance
        topics |= {c.topic for _, c, _, _ in msgs}
        count += sum(c.topic.endswith("/sim/speed") for _, c, _, _ in msgs)
    assert topics == {f"bw/{robot}/sim/speed"}
    assert count == sent[f"bw/{robot}/sim/speed"]


def test_unwritable_output_is_a_clear_error(robot, tmp_path):
    env = {**os.environ}
    bad = subprocess.run(
        [sys.executable, "-m", "stack.record.recorder", "--robot", robot, "--set", "output=/proc/no/such/dir/x.mcap"],
        env=env,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert bad.returncode == 1
    assert "/proc/no/such/dir/x.mcap" in bad.stderr and "No such file or directory" in bad.stderr
    full = subprocess.run(
        [sys.executable, "-m", "stack.cli", "record", "-o", "/dev/full", "--robot", robot, "--duration", "1"],
        env=env,
        capture_output=True,
        text=True,
        timeout=30,
    )
    assert full.returncode == 1
    assert "'/dev/full'" in full.stderr and "No space left on device" in full.stderr


def test_a_recorder_never_overwrites_an_existing_file(robot, tmp_path):
    """`bushwhack record -o X` into an existing X: refused in one line, X untouched (it replaced X before)."""
    from stack.record.writer import LogWriter, RecordError, WriterOptions
    from tests.fakes import write_synthetic_log

    existing = tmp_path / "run.mcap"
    write_synthetic_log(existing, seconds=0.1)
    before = existing.read_bytes()
    with pytest.raises(RecordError, match=r"run.mcap' exists already: a recorder never overwrites"):
        LogWriter(existing)
    split = tmp_path / "split.mcap"
    write_synthetic_log(tmp_path / "split_000.mcap", seconds=0.1)  # a split set's first member
    with pytest.raises(RecordError, match=r"split_000.mcap' exists already"):
        LogWriter(split, WriterOptions(split_size_mb=1.0))
    run = subprocess.run(
        [sys.executable, "-m", "stack.cli", "record", "-o", str(existing), "--robot", robot, "--duration", "1"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert run.returncode == 1 and "exists already: a recorder never overwrites" in run.stderr, run.stderr
    assert len(run.stderr.strip().splitlines()) == 1 and existing.read_bytes() == before


def test_sigkill_leaves_a_file_that_recover_reads_back(robot, spawn, tmp_path):
    out = tmp_path / "killed.mcap"
    rec = spawn("stack.record.recorder", "--robot", robot, "--set", f"output={out}", "--set", "flush_period_s=0.3")
    assert _alive(robot, "recorder")
    gen = spawn(
        "stack.experiments.loadgen",
        "--robot",
        robot,
        "--duration",
        "4",
        "--small-rate",
        "500",
        "--grid-rate",
        "5",
        "--grid-kb",
        "20",
        "--delay",
        "0.2",
    )
    speed_key = f"bw/{robot}/sim/speed"
    assert wait_until(lambda: out.stat().st_size > 200_000, 15)
    on_disk = len(recorded_so_far(out).get(speed_key, []))
    assert wait_until(lambda: len(recorded_so_far(out).get(speed_key, [])) > on_disk, 15, 0.1)  # a flush more
    on_disk = len(recorded_so_far(out).get(speed_key, []))
    rec.send_signal(signal.SIGKILL)
    rec.wait(5)
    gen.wait(30)
    with open(out, "rb") as f:  # no summary, no footer
        assert f.read()[-8:] != b"\x89MCAP0\r\n"
    fixed = tmp_path / "fixed.mcap"
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "log", "recover", str(out), "-o", str(fixed), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout)
    assert not report["complete"] and report["messages"] > 0
    summary, meta, msgs = _read(fixed)
    assert summary is not None and "bushwhack" in meta and "bushwhack.recovered" in meta
    speed = [m for _, c, m, _ in msgs if c.topic.endswith("/sim/speed")]
    assert len(speed) == report["messages"] - sum(not c.topic.endswith("/sim/speed") for _, c, _, _ in msgs)
    seqs = sorted(m.sequence for m in speed)
    assert seqs == list(range(1, len(seqs) + 1)), "everything up to the last complete chunk, no holes"
    assert len(speed) >= on_disk, "what was on disk before the kill is all recovered"
