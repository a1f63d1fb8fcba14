"""Damaged logs: truncations, byte flips and huge record lengths in a recorded file end in a one-line
reason (LogError in code, exit code 1 or 2 on the command line), never a traceback; `log info --verify`
finds every flipped chunk; `log recover` skips bad chunks and resynchronises past a damaged record."""

from __future__ import annotations

import json
import random
import struct
import subprocess
import sys
from pathlib import Path

import pytest
from mcap.reader import make_reader

from stack.msgs import encoding_for
from stack.record.loginfo import summarise
from stack.record.playback import Playback, PlayOptions
from stack.record.reading import LogError
from stack.record.recover import recover
from stack.record.scan import walk
from stack.record.verify import verify
from stack.record.writer import LogWriter, WriterOptions
from stack.runtime.wire import Header
from tests.fakes import write_synthetic_log


@pytest.fixture(scope="module")
def recorded(tmp_path_factory) -> tuple[bytes, list[tuple]]:
    """An 8 s log in small chunks (18 of them), as the recorder writes it, and its messages."""
    tmp = tmp_path_factory.mktemp("damage")
    write_synthetic_log(tmp / "syn.mcap", seconds=8)
    with open(tmp / "syn.mcap", "rb") as f:
        items = [
            (c.topic, encoding_for(s.name), Header(m.publish_time, m.sequence, 1), m.log_time, m.data)
            for s, c, m in make_reader(f).iter_messages()
        ]
    w = LogWriter(tmp / "whole.mcap", WriterOptions(chunk_size=2048), metadata={"bushwhack": {"robot": "orig"}})
    w.write_batch(items)
    w.close()
    return (tmp / "whole.mcap").read_bytes(), items


def _chunks(data: bytes) -> list:
    return [p for p in walk(data) if p.inner is not None]


def _every_reader(path: Path, out: Path) -> dict[str, object]:
    """What info, verify, recover and the player make of a file: their result, or the LogError."""
    results: dict[str, object] = {}
    for name, read in (
        ("info", summarise),
        ("verify", verify),
        ("recover", lambda p: recover(p, out)),
        ("play", lambda p: sum(1 for _ in Playback(p, PlayOptions(rate=0)).events())),
    ):
        try:
            results[name] = read(path)
        except LogError as e:
            assert str(path) in str(e) and "\n" not in str(e)
            results[name] = e
    return results


def test_fuzzed_copies_end_in_a_reason_and_verify_finds_every_flipped_chunk(recorded, tmp_path):
    data, items = recorded
    chunks = _chunks(data)
    assert len(chunks) == 18
    rng = random.Random(7)
    path, out = tmp_path / "fuzzed.mcap", tmp_path / "out.mcap"
    copies = [data[:cut] for cut in (0, 5, 8, 20, 40, *rng.sample(range(len(data)), 12))]
    for _ in range(12):  # one byte anywhere
        b = bytearray(data)
        b[rng.randrange(len(b))] ^= 0xFF
        copies.append(bytes(b))
    for chunk in rng.sample(chunks, 4):  # a huge record length
        b = bytearray(data)
        b[chunk.offset + 1 : chunk.offset + 9] = struct.pack("<Q", 1 << 62)
        copies.append(bytes(b))
    for copy in copies:
        path.write_bytes(copy)
        _every_reader(path, out)  # nothing but LogError may escape
    for chunk in rng.sample(chunks, 8):  # one bit inside a chunk's compressed records
        b = bytearray(data)
        b[rng.randrange(chunk.end - 200, chunk.end)] ^= 1 << rng.randrange(8)
        path.write_bytes(bytes(b))
        results = _every_reader(path, out)
        assert isinstance(results["info"], LogError), "a flipped chunk must not pass silently"
        report = results["verify"]
        assert not report["ok"] and [(c["offset"], c["end"]) for c in report["bad_chunks"]] == [
            (chunk.offset, chunk.end)
        ]
        lost = sum(1 for r in chunk.inner if type(r).__name__ == "Message")
        salvage = results["recover"]
        assert (salvage.chunks, salvage.bad_chunks, salvage.messages) == (17, 1, len(items) - lost)


def test_recover_resynchronises_past_a_damaged_record_and_keeps_every_later_chunk(recorded, tmp_path):
    data, items = recorded
    chunks = _chunks(data)
    b = bytearray(data)
    b[chunks[3].offset + 1 : chunks[3].offset + 9] = struct.pack("<Q", 1 << 62)  # its length: unreadable framing
    b[chunks[0].offset] = 0x42  # the first chunk's opcode: an unknown record
    src = tmp_path / "damaged.mcap"
    src.write_bytes(bytes(b))
    report = recover(src)
    lost = {id(c) for c in (chunks[0], chunks[3])}
    kept = [m for c in chunks if id(c) not in lost for m in c.inner if type(m).__name__ == "Message"]
    assert (report.chunks, report.messages, report.orphan_messages) == (16, len(kept), 0)
    assert not report.complete and len(report.skipped) == 2 and report.skipped[0]["offset"] == chunks[0].offset
    assert "unknown record opcode 0x42" in report.skipped[0]["reason"]
    # the channels defined only in the lost first chunk came back from the source's summary
    with open(report.output, "rb") as f:
        got = [m.data for _, _, m in make_reader(f).iter_messages(log_time_order=False)]
    assert got == [m.data for m in kept]


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "stack.cli", *args], capture_output=True, text=True, timeout=120)


def test_the_command_line_gives_one_line_and_an_exit_code_for_damage(recorded, tmp_path):
    data, _ = recorded
    chunk = _chunks(data)[5]
    flipped = bytearray(data)
    flipped[chunk.end - 50] ^= 0x04
    files = {"tiny": data[:20], "killed": data[: len(data) // 2], "flipped": bytes(flipped)}
    for name, blob in files.items():
        (tmp_path / f"{name}.mcap").write_bytes(blob)
    for name in files:
        path = str(tmp_path / f"{name}.mcap")
        for args in (("log", "info", path), ("replay", path, "--rate", "0", "--delay", "0", "--no-keys", "-q")):
            res = _cli(*args)
            assert res.returncode in (1, 2), (args, res.stderr)
            lines = res.stderr.strip().splitlines()
            assert len(lines) == 1 and path in lines[0] and "Traceback" not in res.stderr, res.stderr
    killed = _cli("replay", str(tmp_path / "killed.mcap"), "--rate", "0", "--no-keys")
    assert "bushwhack log recover" in killed.stderr
    check = _cli("log", "info", "--verify", "--json", str(tmp_path / "flipped.mcap"))
    assert check.returncode == 1
    report = json.loads(check.stdout)["verify"]
    assert [(c["offset"], c["end"]) for c in report["bad_chunks"]] == [(chunk.offset, chunk.end)]
    clean = tmp_path / "clean.mcap"
    clean.write_bytes(data)
    ok = _cli("log", "info", "--verify", str(clean))
    assert ok.returncode == 0 and "18 chunks and 521 messages read" in ok.stdout and "summary CRC ok; OK" in ok.stdout
    summary_flip = bytearray(data)
    summary_flip[-100] ^= 0x01  # inside the summary section
    clean.write_bytes(bytes(summary_flip))
    bad_summary = _cli("log", "info", "--verify", str(clean))
    assert bad_summary.returncode == 1 and "summary CRC does not match" in bad_summary.stdout


@pytest.mark.slow
def test_300_fuzzed_copies_end_in_a_reason_and_every_flipped_chunk_is_found(recorded, tmp_path):
    data, _ = recorded
    chunks = _chunks(data)
    rng = random.Random(2026)
    path, out = tmp_path / "fuzzed.mcap", tmp_path / "out.mcap"
    for _ in range(100):
        path.write_bytes(data[: rng.randrange(len(data))])
        _every_reader(path, out)
    for _ in range(100):
        b = bytearray(data)
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
        path.write_bytes(bytes(b))
        _every_reader(path, out)
    for _ in range(50):
        b = bytearray(data)
        chunk = rng.choice(chunks)
        b[chunk.offset + 1 : chunk.offset + 9] = struct.pack("<Q", rng.choice([1 << 62, 1 << 40, 2**64 - 1, len(data)]))
        path.write_bytes(bytes(b))
        assert _every_reader(path, out)["recover"].chunks == 17
    for _ in range(50):
        b = bytearray(data)
        chunk = rng.choice(chunks)
        b[rng.randrange(chunk.end - 200, chunk.end)] ^= 1 << rng.randrange(8)
        path.write_bytes(bytes(b))
        results = _every_reader(path, out)
        assert [(c["offset"], c["end"]) for c in results["verify"]["bad_chunks"]] == [(chunk.offset, chunk.end)]
        assert results["recover"].chunks == 17
