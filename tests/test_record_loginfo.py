"""`bushwhack log info`: rates on the log's own clock (the messages' stamps), not the recorder's receipt times."""

from __future__ import annotations

from pathlib import Path

import pytest

from stack.msgs import encoding_for
from stack.record.loginfo import format_info, summarise
from stack.record.writer import LogWriter
from stack.runtime.wire import Header


def test_rates_come_from_stamps_when_receipt_is_bursty(tmp_path: Path) -> None:
    log = tmp_path / "burst.mcap"
    writer = LogWriter(log)
    imu = encoding_for("bushwhack.Imu")
    # 101 IMU samples stamped at 100 Hz over 1 s of sim time, received by the recorder within 0.2 s (a
    # lockstep run faster than real time); 11 raw payloads without stamps, received at 10 Hz
    items = [("bw/r/sim/imu", imu, Header(10_000_000 * (i + 1), i + 1, 1), 2_000_000 * i, b"") for i in range(101)]
    items += [("bw/r/raw/blob", "application/octet-stream", None, 100_000_000 * i, b"x") for i in range(11)]
    writer.write_batch(sorted(items, key=lambda item: item[3]))
    writer.close()
    info = summarise(log)
    rows = {r["topic"]: r for r in info["topics"]}
    assert rows["bw/r/sim/imu"]["rate_hz"] == pytest.approx(100.0)
    assert rows["bw/r/sim/imu"]["receipt_rate_hz"] == pytest.approx(500.0)
    assert rows["bw/r/sim/imu"]["rate_clock"] == "stamps"
    assert rows["bw/r/raw/blob"]["rate_hz"] == pytest.approx(10.0)  # no header: the writer stamps it at receipt
    assert "  100.0 " in format_info(info)
