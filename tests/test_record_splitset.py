"""Split sets: a restarted recorder continues into a new file of the same set, never overwriting, and
`log info`, `replay` and `recover` read the set as one log."""

from __future__ import annotations

import json
import subprocess
import sys

from stack.record.loginfo import summarise
from stack.record.playback import PlaybackSet, PlayOptions, open_playback
from stack.record.splitset import continuation, members, read_split_info, recover_set
from stack.record.writer import LogWriter, WriterOptions
from stack.runtime.wire import Header

KEY = "bw/r/sim/speed"
ENC = "application/protobuf;bushwhack.SpeedSample"


def _write(path, set_id, seqs, *, kill=False, t0_ns=0, step_ns=1000, options=None):
    """A recorder instance: continues the set if it has files there, writes `seqs`; `kill` leaves it torn."""
    first, previous = continuation(path, set_id)
    w = LogWriter(
        path,
        options or WriterOptions(),
        {"bushwhack": {"robot": "r"}},
        set_id=set_id,
        first_index=first,
        previous=previous,
    )
    w.write_batch((KEY, ENC, Header(t0_ns + s * step_ns, s, 7), t0_ns + s * step_ns, b"") for s in seqs)
    if kill:
        w.maybe_flush(force=True)  # what a SIGKILL leaves: flushed chunks, no summary, no footer
        w._stream.close()
        return w.paths
    return w.close()


def test_restart_continues_into_the_next_file_and_never_overwrites(tmp_path):
    base = tmp_path / "run.mcap"
    first = _write(base, "launch1/recorder", range(1, 51), kill=True)
    torn_size = base.stat().st_size
    second = _write(base, "launch1/recorder", range(61, 101), t0_ns=0)
    assert first == [base] and second == [tmp_path / "run_001.mcap"]
    assert base.stat().st_size == torn_size  # the first file is untouched
    info = read_split_info(second[0])
    assert info == {"set_id": "launch1/recorder", "index": "1", "continues": "run.mcap", "reason": "restart"}
    assert read_split_info(base)["reason"] == "start"
    # a third restart goes on numbering; a recording of another launch on the same path is not a member
    third = _write(base, "launch1/recorder", range(101, 111))
    assert third == [tmp_path / "run_002.mcap"] and read_split_info(third[0])["continues"] == "run_001.mcap"
    stray = tmp_path / "run_005.mcap"
    _write(tmp_path / "other.mcap", "launch2/recorder", range(1, 3))
    (tmp_path / "other.mcap").rename(stray)
    assert members(base) == [base, *second, *third]


def test_log_info_counts_the_set_as_one_log_and_reports_the_gap(tmp_path):
    base = tmp_path / "run.mcap"
    _write(base, "L/recorder", range(1, 51), kill=True)
    _write(base, "L/recorder", range(61, 101))
    info = summarise(base)
    row = next(r for r in info["topics"] if r["topic"] == KEY)
    assert info["messages"] == 90 and row["count"] == 90
    assert info["lost"] == 10 and row["publishers"][0]["first_seq"] == 1 and row["publishers"][0]["last_seq"] == 100
    assert [m["reason"] for m in info["split_set"]] == ["start", "restart"]
    assert not info["has_summary"]  # the torn member still has none: recover makes one
    out = subprocess.run(
        [sys.executable, "-m", "stack.cli", "log", "info", str(base)], capture_output=True, text=True, timeout=60
    )
    assert out.returncode == 0 and "90 messages, 10 lost" in out.stdout
    assert "run_001.mcap" in out.stdout and "continues run.mcap" in out.stdout


def test_recover_joins_the_set_into_one_valid_file(tmp_path):
    base = tmp_path / "run.mcap"
    _write(base, "L/recorder", range(1, 51), kill=True)
    _write(base, "L/recorder", range(51, 81))
    joined = recover_set(base)
    assert joined["messages"] == 80 and not joined["complete"]
    fixed = tmp_path / "run.recovered.mcap"
    assert joined["output"] == str(fixed)
    info = summarise(fixed)
    assert info["has_summary"] and info["messages"] == 80 and info["lost"] == 0
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "log", "recover", str(base), "-o", str(tmp_path / "j.mcap"), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["messages"] == 80


def test_replay_plays_the_members_in_order_with_one_clock(tmp_path):
    base = tmp_path / "run.mcap"
    _write(base, "L/recorder", range(1, 11), t0_ns=10**9, step_ns=10**6)
    _write(base, "L/recorder", range(11, 21), t0_ns=10**9, step_ns=10**6)
    playback = open_playback(base, PlayOptions(clock_hz=1000))
    assert isinstance(playback, PlaybackSet)
    events = list(playback.events())
    stamps = [e.stamp_ns for e in events if not e.is_clock]
    assert stamps == [10**9 + s * 10**6 for s in range(1, 21)]
    ticks = [e.tick for e in events if e.is_clock]
    assert ticks == list(range(len(ticks))) and len(ticks) >= 19  # numbered on across the members


def test_size_splits_and_a_restart_share_one_set(tmp_path):
    base = tmp_path / "big.mcap"
    opts = WriterOptions(split_size_mb=0.0005, chunk_size=1024)  # a new file every ~500 bytes of payload
    first = LogWriter(base, opts, {}, set_id="S/rec")
    first.write_batch((KEY, ENC, Header(s, s, 1), s, b"x" * 100) for s in range(1, 21))
    files = first.close()
    assert files[0].name == "big_000.mcap" and len(files) >= 3
    assert read_split_info(files[1])["reason"] == "size"
    index, previous = continuation(base, "S/rec")
    assert (index, previous) == (len(files), files[-1])
    assert members(base) == files


def test_sigkilled_recorder_restarts_into_the_set_and_loses_nothing_before_the_kill(tmp_path, robot):
    """A launched lockstep recorder (restart: always) is SIGKILLed mid-run: the launcher restarts it,
    it continues into run_001.mcap, and every clock tick it acknowledged before the kill is in the set."""
    import os
    import signal
    import threading

    from stack.runtime.node import Node
    from tests.conftest import wait_until
    from tests.fakes import Launch

    out = tmp_path / "run.mcap"
    acks: dict[int, list[int]] = {}  # recorder publisher id → ticks it acknowledged
    watcher = Node("watcher", robot=robot)
    watcher.subscribe(
        "recorder/ack",
        lambda m, i: acks.setdefault(i.header.publisher_id, []).append(m.tick),
        queue="fifo",
        depth=100000,
    )
    thread = threading.Thread(target=watcher.run, daemon=True)
    thread.start()
    body = f"""\
    time: lockstep
    modules:
      - id: ticker
        module: stack.launcher.testing_nodes
        args: [ticker]
        set: {{period_s: 0.01, timeout_s: 2.0}}
      - id: recorder
        module: stack.record.recorder
        lockstep: true
        restart: always
        restart_delay_s: 0.2
        depends_on: [ticker]
        set: {{output: "{out}"}}
    """
    try:
        with Launch(tmp_path, robot, body) as launch:
            launch.wait_all_alive()
            assert wait_until(lambda: sum(map(len, acks.values())) > 50, 20)
            pid = launch.module("recorder")["pid"]
            os.kill(pid, signal.SIGKILL)
            assert wait_until(lambda: len(acks) == 2 and len(list(acks.values())[1]) > 30, 30), launch.output()
            assert launch.module("recorder")["restarts"] == 1
            assert launch.terminate()[0] == 0
    finally:
        watcher.stop()
        thread.join(5)
        watcher.close()
    files = members(out)
    assert files == [out, tmp_path / "run_001.mcap"]
    assert read_split_info(files[1])["continues"] == "run.mcap"
    killed_acks = list(acks.values())[0]
    info = summarise(out)
    clock = next(r for r in info["topics"] if r["topic"].endswith("/sim/clock"))
    from stack.msgs import bushwhack_pb2 as bw
    from stack.record.splitset import iter_set_messages

    clocks = [
        (m.sequence, bw.Clock.FromString(m.data).tick)
        for _, c, m in iter_set_messages(out)
        if c.topic.endswith("/sim/clock")
    ]
    ticks = {t for _, t in clocks}
    # every tick from the first one recorded to the one before the last the killed recorder acknowledged
    # is in the set (the clock of the acknowledged tick itself can still be in flight on the wildcard)
    first, last = min(ticks), max(killed_acks) - 1
    assert last - first > 30
    assert [t for t in range(first, last + 1) if t not in ticks] == []
    assert max(ticks) > last + 30  # ... and it went on recording after the restart
    seqs = {s for s, _ in clocks}
    assert clock["lost"] == max(seqs) - min(seqs) + 1 - len(seqs) > 0  # the restart gap is counted, not hidden
