"""Data set extraction from real MCAP files written like the stack's recorder writes them."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from mcap.writer import Writer

from stack.msgs.bushwhack_pb2 import SpeedSample, WheelCommand
from stack.msgs.types import file_descriptor_set
from stack.speedmap.config import DatasetConfig
from stack.speedmap.dataset import DatasetError, load_dataset, read_speed_samples

DT_NS = 20_000_000  # 50 Hz
T0_NS = 1_700_000_000_000_000_000  # a wall-clock-like start
CLASSES = ["dirt", "vegetation", "rock"]


class LogWriter:
    """Minimal stand-in for the recorder: protobuf channels keyed by Zenoh key expression."""

    def __init__(self, path: Path, class_names: list[str] | None = CLASSES, chunk_size: int = 1 << 20):
        self.file = path.open("wb")
        self.writer = Writer(self.file, chunk_size=chunk_size)
        self.writer.start(profile="", library="test")
        self.schemas: dict[str, int] = {}
        self.channels: dict[str, int] = {}
        if class_names is not None:
            self.writer.add_metadata("bushwhack", {"class_names": json.dumps(class_names)})

    def channel(self, topic: str, cls: type) -> int:
        name = cls.DESCRIPTOR.full_name
        if name not in self.schemas:
            self.schemas[name] = self.writer.register_schema(name, "protobuf", file_descriptor_set(cls))
        if topic not in self.channels:
            self.channels[topic] = self.writer.register_channel(topic, "protobuf", self.schemas[name])
        return self.channels[topic]

    def raw(self, topic: str, cls: type, stamp_ns: int, data: bytes) -> None:
        stamp_ns += T0_NS
        self.writer.add_message(
            self.channel(topic, cls), log_time=stamp_ns + 1_000_000, data=data, publish_time=stamp_ns
        )

    def speed(self, topic: str, stamp_ns: int, cmd: float, real: float, cls: int, name: str) -> None:
        msg = SpeedSample(
            stamp_ns=stamp_ns + T0_NS, commanded_speed=cmd, realized_speed=real, terrain_class=cls, terrain_name=name
        )
        self.raw(topic, SpeedSample, stamp_ns, msg.SerializeToString())

    def close(self) -> None:
        self.writer.finish()
        self.file.close()


def write_drive(path: Path, chunk_size: int = 1 << 20) -> None:
    """Two robots. warthog (50 Hz):
    [0, 2) s   stopped (cmd 0)                                  → 100 stops
    [2, 6) s   cmd 2.0 ± 0.05 jitter on dirt, realized 1.8      → [2, 3) transient (50), 145 kept
               ([4.0, 4.1) on unknown terrain −1                → 5 unknown)
    [6, 8) s   cmd 4.0 on vegetation (name unset, index 1), realized −0.1 → 50 transient, 50 kept, clipped
    plus one garbage payload at 5.01 s.
    husky: cmd 1.0 on rock for [0, 1) s (all transient: channel start), a 2 s gap, then [3, 5) s
    (first second after the gap transient) → 100 transient, 50 kept.
    Noise: an odometry topic and a /sim/speed topic of the wrong type."""
    log = LogWriter(path, chunk_size=chunk_size)
    topic = "bw/warthog/sim/speed"
    for i in range(400):
        t = i * DT_NS
        if i < 100:
            log.speed(topic, t, 0.0, 0.0, 0, "dirt")
        elif i < 300:
            jitter = 0.05 if i % 2 else -0.05
            unknown = 200 <= i < 205
            log.speed(topic, t, 2.0 + jitter, 1.8, -1 if unknown else 0, "" if unknown else "dirt")
        else:
            log.speed(topic, t, 4.0, -0.1, 1, "")
        if i == 250:
            log.raw(topic, SpeedSample, t + DT_NS // 2, b"\xff\xff\xff\xff garbage")
            log.raw("bw/warthog/sim/odom", WheelCommand, t, b"not for us")
    for i in list(range(50)) + list(range(150, 250)):
        log.speed("bw/husky/sim/speed", i * DT_NS, 1.0, 0.9, 2, "rock")
    log.raw("bw/other/sim/speed", WheelCommand, 0, WheelCommand(left=1.0).SerializeToString())
    log.close()


def test_extraction_rules_on_a_real_mcap_file(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    write_drive(path)
    data = load_dataset([path])
    assert data.class_names == tuple(CLASSES)
    s = data.stats
    assert (s.messages, s.decode_errors, s.wrong_type_channels) == (551, 1, 1)
    assert (s.stops, s.transients, s.unknown_class) == (100, 200, 5)
    assert (s.kept, s.reverse_clipped, s.truncated_files) == (245, 50, 0)
    assert len(data) == 245 and data.sources == ["drive.mcap"]
    np.testing.assert_array_equal(data.class_counts(), [145, 50, 50])
    dirt = data.class_index == 0
    np.testing.assert_allclose(data.realized_speed[dirt], 1.8, rtol=1e-6)
    assert np.all(np.abs(data.commanded_speed[dirt] - 2.0) <= 0.05 + 1e-6)
    np.testing.assert_allclose(data.realized_speed[data.class_index == 1], 0.0)  # reverse → clipped
    np.testing.assert_allclose(data.commanded_speed[data.class_index == 2], 1.0)
    counts = data.class_speed_counts(np.linspace(0, 5, 11))
    assert counts.shape == (3, 10) and counts[0, 3] + counts[0, 4] == 145 and counts[1, 8] == 50


def test_reverse_drop_and_explicit_class_names(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    write_drive(path)
    data = load_dataset([path], class_names=["rock", "dirt"], config=DatasetConfig(reverse="drop"))
    assert data.class_names == ("rock", "dirt")
    np.testing.assert_array_equal(data.class_counts(), [50, 145])
    # Vegetation is not in the list: its 50 settled samples count as unknown class, not as reverse.
    assert data.stats.unknown_class == 5 + 50 and data.stats.reverse_dropped == 0


def test_class_names_from_observed_names_and_several_logs(tmp_path: Path) -> None:
    a, b = tmp_path / "a.mcap", tmp_path / "b.mcap"
    for path, name, index in ((a, "grass", 1), (b, "dirt", 0)):
        log = LogWriter(path, class_names=None)
        for i in range(100):
            log.speed("bw/r1/sim/speed", i * DT_NS, 3.0, 2.5, index, name)
        log.close()
    data = load_dataset([a, b])
    assert data.class_names == ("dirt", "grass")  # ordered by terrain_class
    np.testing.assert_array_equal(data.class_counts(), [50, 50])
    assert data.sources == ["a.mcap", "b.mcap"]


def test_truncated_file_keeps_what_was_read(tmp_path: Path) -> None:
    path = tmp_path / "drive.mcap"
    write_drive(path, chunk_size=2048)
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    samples = read_speed_samples(cut)
    assert samples.stats.truncated_files == 1
    assert 0 < samples.stamp_ns.shape[0] < 550


def test_missing_and_empty_logs_fail_clearly(tmp_path: Path) -> None:
    with pytest.raises(DatasetError, match="not found"):
        load_dataset([tmp_path / "nope.mcap"])
    empty = tmp_path / "empty.mcap"
    LogWriter(empty, class_names=None).close()
    with pytest.raises(DatasetError, match="class names"):
        load_dataset([empty])
