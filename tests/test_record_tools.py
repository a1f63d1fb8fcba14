"""Log tools on files with known content: info (counts, rates, gaps, loss), plot, recover, compare."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
from mcap.reader import make_reader

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for, message_class
from stack.msgs.scene import discs_update
from stack.record.compare import compare
from stack.record.recover import recover
from stack.record.writer import LogWriter, WriterOptions
from stack.runtime.wire import Header
from tests.fakes import T0, write_synthetic_log

ENC = encoding_for("bushwhack.SpeedSample")


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "stack.cli", *args], capture_output=True, text=True, timeout=60)


def test_info_counts_rates_gaps_and_loss_by_sequence(tmp_path):
    log = tmp_path / "gappy.mcap"
    items = []
    for i in range(100):  # 10 Hz, seq 41..50 missing, a 2 s hole after message 60
        if 40 <= i < 50:
            continue
        t = T0 + i * 100_000_000 + (2_000_000_000 if i > 60 else 0)
        items.append(("bw/r/sim/speed", ENC, Header(t, i + 1, 7), t, bw.SpeedSample(stamp_ns=t).SerializeToString()))
    items.append(("bw/r/x/raw", "text/plain", None, T0 + 5, b"hello"))
    items.sort(key=lambda it: it[3])
    w = LogWriter(log, metadata={"bushwhack": {"robot": "r", "git_revision": "abc"}})
    w.write_batch(items)
    w.close()
    res = _cli("log", "info", str(log), "--json")
    assert res.returncode == 0, res.stderr
    info = json.loads(res.stdout)
    speed = {t["topic"]: t for t in info["topics"]}["bw/r/sim/speed"]
    assert speed["count"] == 90 and speed["lost"] == 10 and speed["type"] == "bushwhack.SpeedSample"
    assert speed["publishers"] == [{"publisher_id": "7", "count": 90, "first_seq": 1, "last_seq": 100, "lost": 10}]
    assert abs(speed["max_gap_s"] - 2.1) < 1e-6 and abs(speed["max_gap_at_s"] - 6.0) < 1e-6
    assert abs(info["duration_s"] - 11.9) < 1e-6 and info["lost"] == 10
    raw = {t["topic"]: t for t in info["topics"]}["bw/r/x/raw"]
    assert raw["type"] == "text/plain" and raw["count"] == 1
    text = _cli("log", "info", str(log))
    assert text.returncode == 0 and "bw/r/sim/speed" in text.stdout and "10 lost" in text.stdout


def test_plot_writes_a_png_with_trajectories_map_and_speed(tmp_path):
    log = tmp_path / "drive.mcap"
    pose_cls = message_class("foxglove.PoseInFrame")
    items = []
    for i in range(50):
        t = T0 + i * 50_000_000
        for topic, frame, off in (("sim/ground_truth", "world", 0.0), ("sim/odom", "odom", 0.1)):
            p = pose_cls(frame_id=frame)
            p.pose.position.x, p.pose.position.y = i * 0.1, off + 0.01 * i
            items.append((f"bw/r/{topic}", encoding_for(pose_cls), Header(t, i + 1, 1), t, p.SerializeToString()))
        p = pose_cls(frame_id="odom")  # the fused estimate the controller drove on
        p.pose.position.x, p.pose.position.y = i * 0.1, 0.05 + 0.01 * i
        items.append(("bw/r/estimation/pose", encoding_for(pose_cls), Header(t, i + 1, 3), t, p.SerializeToString()))
        st = bw.EstimatorState(stamp_ns=t, stall_count=1 if i >= 20 else 0, stall_x=2.0, stall_y=0.2)
        items.append(("bw/r/estimation/state", encoding_for(st), Header(t, i + 1, 3), t, st.SerializeToString()))
        cs = bw.ControllerStatus(stamp_ns=t, state="recovering" if 22 <= i < 30 else "driving")
        items.append(("bw/r/control/state", encoding_for(cs), Header(t, i + 1, 4), t, cs.SerializeToString()))
    goal = bw.Goal(stamp_ns=T0, frame_id="odom", x=4.5, y=1.0, tolerance=3.0)
    items.append(("bw/r/mission/goal", encoding_for(goal), Header(T0, 1, 5), T0, goal.SerializeToString()))
    scene = discs_update(
        "bushes_soft", "world", np.array([[1.0, 1.0], [3.0, -1.0]]), np.array([0.5, 0.4]), T0, (0, 1, 0, 1)
    )
    scene.entities.extend(
        discs_update("bushes_rigid", "world", np.array([[2.2, 0.2]]), np.array([0.6]), T0, (1, 0, 0, 1)).entities
    )
    items.append(("bw/r/sim/scene", encoding_for(scene), Header(T0, 1, 6), T0, scene.SerializeToString()))
    write_synthetic_log(tmp_path / "syn.mcap", robot="r")
    with open(tmp_path / "syn.mcap", "rb") as f:  # borrow its truth map and speed samples
        for schema, channel, message in make_reader(f).iter_messages():
            if channel.topic.endswith(("/sim/truth_map", "/sim/speed")):
                items.append(
                    (
                        channel.topic,
                        encoding_for(schema.name),
                        Header(message.publish_time, message.sequence, 2),
                        message.log_time,
                        message.data,
                    )
                )
    items.sort(key=lambda it: it[3])
    meta = {"robot": "r", "class_names": json.dumps(["dirt", "vegetation"]), "launch_file": "launch/nav.yaml"}
    w = LogWriter(log, metadata={"bushwhack": meta})
    w.write_batch(items)
    w.close()
    png = tmp_path / "drive.png"
    res = _cli("log", "plot", str(log), "-o", str(png), "--json")
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out == {
        "output": str(png),
        "true_poses": 50,
        "estimated_poses": 50,
        "speed_samples": 100,
        "map": "sim/truth_map",
        "classes": ["dirt", "vegetation"],  # the legend names the classes
        "controller_pose": "estimation/pose",  # drawn as the pose the controller used, odometry beside it
        "goals": 1,
        "bushes": {"soft": 2, "rigid": 1},
        "stalls": 1,
        "recoveries": 1,
        "title": "nav run, robot r — drive.mcap",
    }
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size > 10_000


def test_recover_a_torn_file_keeps_every_complete_chunk(tmp_path):
    log = tmp_path / "torn.mcap"
    write_synthetic_log(log, seconds=8)
    whole = tmp_path / "whole.mcap"
    opts = WriterOptions(chunk_size=1024)
    w = LogWriter(whole, opts, metadata={"bushwhack": {"robot": "orig"}})
    with open(log, "rb") as f:
        items = [
            (c.topic, encoding_for(s.name), Header(m.publish_time, m.sequence, 1), m.log_time, m.data)
            for s, c, m in make_reader(f).iter_messages()
        ]
    w.write_batch(items)
    w.close()
    data = whole.read_bytes()
    torn = tmp_path / "cut.mcap"
    torn.write_bytes(data[: int(len(data) * 0.4)])
    report = recover(torn)
    assert not report.complete and 0 < report.messages < len(items) and "torn tail" in report.reason
    with open(report.output, "rb") as f:
        reader = make_reader(f)
        got = list(reader.iter_messages(log_time_order=False))
        assert reader.get_summary().statistics.message_count == report.messages
        assert "bushwhack" in {m.name for m in reader.iter_metadata()}
    assert [m.data for _, _, m in got] == [it[4] for it in items[: len(got)]], "a prefix, in order"
    again = recover(whole, tmp_path / "again.mcap")  # a complete file round-trips whole
    assert again.complete and again.messages == len(items)
    bad = _cli("log", "recover", str(tmp_path / "missing.mcap"))
    assert bad.returncode == 2 and "missing.mcap" in bad.stderr


def test_compare_matches_topics_across_namespaces(tmp_path):
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    write_synthetic_log(a, robot="one")
    write_synthetic_log(b, robot="two", seconds=1.0)
    report = compare(a, b, include=["sim/speed"])
    (row,) = report["topics"]
    assert row["topic"] == "sim/speed" and row["original"] == 100 and row["new"] == 50 and row["identical"] == 50
    assert row["fields"]["commanded_speed"]["delta"] < 0


def _write(path, items, metadata=None) -> None:
    items = sorted(items, key=lambda it: it[3])
    w = LogWriter(path, metadata=metadata)
    w.write_batch(items)
    w.close()


def _item(robot: str, topic: str, t: int, msg, seq: int) -> tuple:
    return (f"bw/{robot}/{topic}", encoding_for(type(msg)), Header(t, seq, 3), t + 1000, msg.SerializeToString())


def test_compare_reads_default_fields_as_values_and_pairs_stamps(tmp_path):
    """A stopped controller (wheel commands 0, state "") against a driving one: zeros are means of 0,
    not NaN; |Δ| over the stamps both logs have; a topic one side lacks says "no messages"."""
    a, b = tmp_path / "driving.mcap", tmp_path / "idle.mcap"
    drive, idle = [], []
    for i in range(20):
        t = T0 + i * 50_000_000
        drive.append(_item("one", "control/wheel_cmd", t, bw.WheelCommand(stamp_ns=t, left=2.0 + i, right=3.0), i))
        drive.append(_item("one", "control/state", t, bw.ControllerStatus(stamp_ns=t, state="driving"), i))
        if i < 15:  # the idle run is shorter: 15 stamps in common
            idle.append(_item("two", "control/wheel_cmd", t, bw.WheelCommand(stamp_ns=t), i))
            idle.append(_item("two", "control/state", t, bw.ControllerStatus(stamp_ns=t, state="no_map"), i))
    log_cls = message_class("foxglove.Log")
    drive.append(_item("one", "control/log", T0, log_cls(level=3, message="slow"), 1))
    _write(a, drive)
    _write(b, idle)
    rows = {r["topic"]: r for r in compare(a, b)["topics"]}
    cmd = rows["control/wheel_cmd"]
    assert (cmd["original"], cmd["new"], cmd["matched"], cmd["identical"]) == (20, 15, 15, 0)
    assert cmd["fields"]["left"] == {"original": 11.5, "new": 0.0, "delta": -11.5}
    assert cmd["fields"]["right"] == {"original": 3.0, "new": 0.0, "delta": -3.0}
    assert cmd["mean_abs_diff"] == {"left": 9.0, "right": 3.0}  # mean of 2..16 over the 15 shared stamps
    state = rows["control/state"]["labels"]["state"]
    assert state == {"original": {"value": "driving", "share": 1.0}, "new": {"value": "no_map", "share": 1.0}}
    log = rows["control/log"]
    assert log["new"] == 0 and log["labels"]["level"] == {"original": {"value": "WARNING", "share": 1.0}, "new": None}
    text = _cli("log", "compare", str(a), str(b))
    assert text.returncode == 0, text.stderr
    assert "nan" not in text.stdout.lower()
    lines = {line.split()[0]: line for line in text.stdout.splitlines()[3:]}
    assert "left 11.5→0 (|Δ| 9)" in lines["control/wheel_cmd"]
    assert "state driving 100%→no_map 100%" in lines["control/state"]
    assert "level WARNING 100%→no messages" in lines["control/log"]
