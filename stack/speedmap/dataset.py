"""Training tuples (commanded speed, terrain class, realized speed) from MCAP logs recorded by the stack.

Source: every channel whose topic ends with ``/sim/speed`` (any robot namespace) carrying protobuf
``bushwhack.SpeedSample`` messages: the simulator's labelled speed observations at >= 50 Hz, already
aligned (command applied, true forward speed and the terrain under the robot at one instant).

Extraction rules (defaults in configs/speedmap.yaml, ``dataset:``):
- Decoding: a message that does not parse, or has a non-finite speed, is skipped and counted; a
  truncated file keeps what was read before the damage (counted in ``truncated_files``).
- Time: samples are ordered per channel by their stamp (MCAP publish_time; if 0, the message's
  stamp_ns; if 0 too, log_time).
- Class names: an explicit list wins; else the log's "bushwhack" metadata record (key "class_names",
  a JSON list); else the terrain_name values seen, ordered by terrain_class. A sample's class is its
  terrain_name when set (else its terrain_class index into the log's list); unknown terrain (-1) and
  names outside the final list are dropped and counted.
- Commanded stops: commanded speed < ``min_commanded_speed`` (0.1 m/s; also covers reverse commands)
  is dropped: the map's layers start at 0 m/s commanded but a stopped robot says nothing about terrain.
- Transients: after a command step the vehicle needs time to reach the new speed, and those samples
  would teach the network the vehicle's acceleration instead of the terrain. A sample is dropped when
  the command changed by more than ``step_threshold`` (0.3 m/s, about half a 0.5 m/s speed bin)
  from one sample to the next within the last ``settle_time`` seconds, or differs by more than that
  from the command ``settle_time`` ago (which catches ramps); the start of a channel and a gap longer
  than ``max_gap`` count as steps. Default ``settle_time`` = 1.0 s: a motor-limited first-order
  response with a time constant τ ≈ 0.3 s leaves Δ·e^{−t/τ} of a full 5 m/s step after t, which is
  below half a bin (0.25 m/s) after 3τ ≈ 0.9 s. Being stuck (realized ≈ 0 at a steady command) is
  NOT a transient and is kept: it is exactly the vegetation mode the model must learn.
- Reverse: a negative realized speed with a forward command (sliding back, bouncing off) is clipped
  to 0 m/s by default (``reverse: clip``; no forward progress), or dropped (``reverse: drop``).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import DecodeError
from mcap.records import Channel, Message, Metadata, Schema

from stack.msgs.bushwhack_pb2 import SpeedSample
from stack.record.reading import StreamReader
from stack.speedmap.config import DatasetConfig

log = logging.getLogger(__name__)

SPEED_SAMPLE_TYPE = "bushwhack.SpeedSample"
METADATA_NAME = "bushwhack"


class DatasetError(ValueError):
    """No usable data (missing/unreadable log, no speed channel, no samples left)."""


@dataclass
class ExtractionStats:
    """What happened to the messages on the way to training tuples."""

    messages: int = 0  # SpeedSample messages seen on matching channels
    decode_errors: int = 0  # payloads that did not parse
    non_finite: int = 0  # NaN/inf speeds
    wrong_type_channels: int = 0  # matching topics with another schema
    truncated_files: int = 0
    unknown_class: int = 0  # terrain -1, or a name outside the class list
    stops: int = 0  # commanded speed below the threshold
    transients: int = 0  # within the settle time of a command change
    reverse_clipped: int = 0
    reverse_dropped: int = 0
    kept: int = 0

    def add(self, other: ExtractionStats) -> None:
        for key, value in asdict(other).items():
            setattr(self, key, getattr(self, key) + value)


@dataclass
class SpeedSamples:
    """Raw decoded samples of one log, before filtering (all arrays [N], time-ordered per channel)."""

    stamp_ns: np.ndarray
    channel: np.ndarray
    commanded_speed: np.ndarray
    realized_speed: np.ndarray
    terrain_class: np.ndarray
    terrain_name: np.ndarray  # str objects ('' when unset)
    class_names: list[str] | None  # from the log's metadata, if any
    stats: ExtractionStats
    source: str


@dataclass
class SpeedDataset:
    """Training tuples: commanded speed [N] (m/s), class index [N] into class_names, realized speed [N]."""

    commanded_speed: np.ndarray
    class_index: np.ndarray
    realized_speed: np.ndarray
    class_names: tuple[str, ...]
    sources: list[str] = field(default_factory=list)
    stats: ExtractionStats = field(default_factory=ExtractionStats)
    rules: dict[str, Any] = field(default_factory=dict)
    # time of each sample (ns) and its stream (one id per (log, channel)); None when unknown (a data set
    # built from arrays): then every sample is its own moment of one stream (stack/speedmap/episodes.py)
    stamp_ns: np.ndarray | None = None
    stream: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.commanded_speed.shape[0])

    def class_counts(self) -> np.ndarray:
        """[C] samples per class."""
        return np.bincount(self.class_index, minlength=len(self.class_names))

    def class_speed_counts(self, edges: np.ndarray) -> np.ndarray:
        """[C, len(edges) − 1] samples per (class, commanded-speed bin); speeds outside clip to the ends."""
        bins = np.clip(np.searchsorted(edges, self.commanded_speed, side="right") - 1, 0, len(edges) - 2)
        flat = self.class_index * (len(edges) - 1) + bins
        return np.bincount(flat, minlength=len(self.class_names) * (len(edges) - 1)).reshape(
            len(self.class_names), len(edges) - 1
        )


def read_speed_samples(path: str | Path, topic_suffix: str = "/sim/speed") -> SpeedSamples:
    """Decode every SpeedSample on channels whose topic ends with ``topic_suffix`` (robust to damage)."""
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"log {path}: file not found")
    stats = ExtractionStats()
    schemas: dict[int, Schema] = {}
    wanted: dict[int, bool] = {}
    class_names: list[str] | None = None
    rows: list[tuple[int, int, float, float, int, str]] = []
    with path.open("rb") as f:
        try:
            for record in StreamReader(f).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    if record.topic.endswith(topic_suffix):
                        schema = schemas.get(record.schema_id)
                        ok = (
                            schema is not None
                            and schema.name == SPEED_SAMPLE_TYPE
                            and record.message_encoding == "protobuf"
                        )
                        if not ok and record.id not in wanted:
                            stats.wrong_type_channels += 1
                            log.warning(
                                "log %s: topic %s is not protobuf %s; skipped", path, record.topic, SPEED_SAMPLE_TYPE
                            )
                        wanted[record.id] = ok
                elif isinstance(record, Message):
                    if not wanted.get(record.channel_id, False):
                        continue
                    stats.messages += 1
                    try:
                        msg = SpeedSample.FromString(record.data)
                    except DecodeError:
                        stats.decode_errors += 1
                        continue
                    stamp = record.publish_time or msg.stamp_ns or record.log_time  # 0 = unset
                    rows.append(
                        (
                            stamp,
                            record.channel_id,
                            msg.commanded_speed,
                            msg.realized_speed,
                            msg.terrain_class,
                            msg.terrain_name,
                        )
                    )
                elif isinstance(record, Metadata) and record.name == METADATA_NAME:
                    class_names = _metadata_class_names(record, path) or class_names
        except Exception as e:  # noqa: BLE001 - a damaged tail must not lose what was read
            stats.truncated_files += 1
            log.warning(
                "log %s: stopped reading at damaged data (%s: %s); kept %d samples",
                path,
                type(e).__name__,
                e,
                len(rows),
            )
    if stats.decode_errors:
        log.warning("log %s: skipped %d malformed SpeedSample messages", path, stats.decode_errors)
    if rows:
        stamp, channel, cmd, real, cls, names = zip(*rows, strict=True)
    else:
        stamp = channel = cmd = real = cls = names = ()
    samples = SpeedSamples(
        np.asarray(stamp, np.int64),
        np.asarray(channel, np.int64),
        np.asarray(cmd, np.float64),
        np.asarray(real, np.float64),
        np.asarray(cls, np.int64),
        np.asarray(names, dtype=object),
        class_names,
        stats,
        path.name,
    )
    finite = np.isfinite(samples.commanded_speed) & np.isfinite(samples.realized_speed)
    stats.non_finite = int(np.count_nonzero(~finite))
    order = np.lexsort((samples.stamp_ns, samples.channel))
    keep = order[finite[order]]
    for name in ("stamp_ns", "channel", "commanded_speed", "realized_speed", "terrain_class", "terrain_name"):
        setattr(samples, name, getattr(samples, name)[keep])
    return samples


def _metadata_class_names(record: Metadata, path: Path) -> list[str] | None:
    text = record.metadata.get("class_names")
    if text is None:
        return None
    try:
        names = json.loads(text)
    except json.JSONDecodeError:
        names = None
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        log.warning("log %s: metadata 'bushwhack' class_names is not a JSON list of strings; ignored", path)
        return None
    return names


def sample_names(samples: SpeedSamples) -> np.ndarray:
    """Per-sample class name ('' = unknown): terrain_name, else terrain_class into the log's list."""
    names = samples.terrain_name.copy()
    missing = names == ""
    if samples.class_names and missing.any():
        table = np.asarray(list(samples.class_names) + [""], dtype=object)
        index = samples.terrain_class[missing]
        index = np.where((index >= 0) & (index < len(samples.class_names)), index, len(samples.class_names))
        names[missing] = table[index]
    names[samples.terrain_class < 0] = ""
    return names


def observed_class_names(all_samples: Sequence[SpeedSamples]) -> list[str]:
    """Class list when none is given: the logs' metadata (first seen order), else observed names by index."""
    names: list[str] = []
    for s in all_samples:
        for n in s.class_names or []:
            if n not in names:
                names.append(n)
    if names:
        return names
    pairs: dict[str, int] = {}
    for s in all_samples:
        known = (s.terrain_name != "") & (s.terrain_class >= 0)
        for name, index in set(zip(s.terrain_name[known], s.terrain_class[known], strict=True)):
            pairs[name] = min(pairs.get(name, index), index)
    return sorted(pairs, key=lambda n: (pairs[n], n))


def transient_mask(
    stamp_ns: np.ndarray, segment: np.ndarray, commanded: np.ndarray, config: DatasetConfig
) -> np.ndarray:
    """True for samples inside a command transient (see the module docstring); arrays ordered by
    (segment, time), times in integer ns (exact comparisons). Vectorised: the time of the latest
    step is carried forward with a running maximum; the ramp check looks up the command settle_time
    earlier with a binary search."""
    n = stamp_ns.shape[0]
    if n == 0:
        return np.zeros(0, bool)
    settle_ns = int(round(config.settle_time * 1e9))
    new_segment = np.ones(n, bool)
    new_segment[1:] = segment[1:] != segment[:-1]
    # Shift segments apart in time so that running maxima and binary searches over the whole array
    # never reach into the previous segment.
    stamp_ns = stamp_ns.astype(np.int64)
    span = int(stamp_ns.max() - stamp_ns.min()) + 2 * settle_ns + 1
    t = stamp_ns - stamp_ns.min() + np.cumsum(new_segment) * span
    dt = np.diff(stamp_ns, prepend=stamp_ns[0])
    jump = np.zeros(n, bool)
    jump[1:] = np.abs(np.diff(commanded)) > config.step_threshold
    step = new_segment | (dt > int(round(config.max_gap * 1e9))) | jump
    last_step = np.maximum.accumulate(np.where(step, t, 0))
    after_step = t - last_step < settle_ns
    # Ramps: compare with the command settle_time earlier in the same segment.
    lag_index = np.searchsorted(t, t - settle_ns, side="left")
    ramp = np.abs(commanded - commanded[lag_index]) > config.step_threshold
    return after_step | ramp


def extract(
    samples: SpeedSamples, class_names: Sequence[str], config: DatasetConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, ExtractionStats, np.ndarray, np.ndarray]:
    """Apply the extraction rules to one log's samples → (commanded, class index, realized, stats,
    stamp_ns, channel) of the kept samples."""
    stats = samples.stats
    lookup = {name: i for i, name in enumerate(class_names)}
    names = sample_names(samples)
    unique, inverse = np.unique(names, return_inverse=True)
    index = np.asarray([lookup.get(n, -1) for n in unique], np.int64)[inverse.reshape(-1)]
    strange = sorted(set(unique) - set(lookup) - {""})
    if strange:
        log.warning(
            "log %s: classes %s are not in the class list %s; their samples are dropped",
            samples.source,
            strange,
            list(class_names),
        )
    cmd, real = samples.commanded_speed, samples.realized_speed.copy()
    transient = transient_mask(samples.stamp_ns, samples.channel, cmd, config)
    stop = cmd < config.min_commanded_speed
    unknown = index < 0
    reverse = real < 0
    drop_reverse = reverse if config.reverse == "drop" else np.zeros_like(reverse)
    keep = ~(stop | transient | unknown | drop_reverse)
    # Each dropped sample is counted once, by the first rule that drops it (stop, transient, class).
    stats.stops += int(np.count_nonzero(stop))
    stats.transients += int(np.count_nonzero(transient & ~stop))
    stats.unknown_class += int(np.count_nonzero(unknown & ~stop & ~transient))
    stats.reverse_dropped += int(np.count_nonzero(drop_reverse & ~stop & ~transient & ~unknown))
    if config.reverse == "clip":
        stats.reverse_clipped += int(np.count_nonzero(reverse & keep))
        real = np.maximum(real, 0.0)
    stats.kept += int(np.count_nonzero(keep))
    return cmd[keep], index[keep], real[keep], stats, samples.stamp_ns[keep], samples.channel[keep]


def load_dataset(
    paths: Iterable[str | Path], class_names: Sequence[str] | None = None, config: DatasetConfig | None = None
) -> SpeedDataset:
    """Training tuples from one or more MCAP logs (rules in the module docstring)."""
    config = config or DatasetConfig()
    raw = [read_speed_samples(p, config.topic_suffix) for p in paths]
    if not raw:
        raise DatasetError("no logs given")
    names = list(class_names) if class_names is not None else observed_class_names(raw)
    if not names:
        raise DatasetError(
            f"no terrain class names in {[r.source for r in raw]} (no metadata, no "
            "terrain_name values); pass the class names explicitly"
        )
    parts = [extract(r, names, config) for r in raw]
    dataset = join_parts(parts, names, [r.source for r in raw], asdict(config))
    stats = dataset.stats
    log.info("data set: %d samples from %d logs (%s)", len(dataset), len(raw), asdict(stats))
    return dataset


def join_parts(parts: Sequence[tuple], names: Sequence[str], sources: list[str], rules: dict) -> SpeedDataset:
    """One data set from per-log (commanded, class, realized, stats[, stamp_ns, channel]) parts, the
    statistics summed; each (part, channel) becomes one stream."""
    stats = ExtractionStats()
    for p in parts:
        stats.add(p[3])
    timed = all(len(p) >= 6 for p in parts)
    streams: list[np.ndarray] = []
    offset = 0
    for p in parts if timed else ():
        _, channel_id = np.unique(np.asarray(p[5]), return_inverse=True)
        streams.append(offset + channel_id.reshape(-1).astype(np.int64))
        offset += int(channel_id.max()) + 1 if channel_id.size else 0
    return SpeedDataset(
        commanded_speed=np.concatenate([p[0] for p in parts]).astype(np.float32),
        class_index=np.concatenate([p[1] for p in parts]).astype(np.int64),
        realized_speed=np.concatenate([p[2] for p in parts]).astype(np.float32),
        class_names=tuple(names),
        sources=sources,
        stats=stats,
        rules=rules,
        stamp_ns=np.concatenate([np.asarray(p[4], np.int64) for p in parts]) if timed and parts else None,
        stream=np.concatenate(streams) if timed and parts else None,
    )


def synthetic_dataset(
    rng: np.random.Generator, num_samples: int, class_names: Sequence[str], sampler: Any, s_max: float = 5.0
) -> SpeedDataset:
    """Data set from a known model: commanded speeds uniform on [0.1, s_max], classes uniform, realized
    speeds from ``sampler(rng, class_index, commanded) -> realized`` (for tests and experiments)."""
    commanded = rng.uniform(0.1, s_max, num_samples)
    index = rng.integers(0, len(class_names), num_samples)
    realized = sampler(rng, index, commanded)
    return SpeedDataset(
        commanded.astype(np.float32),
        index.astype(np.int64),
        np.asarray(realized, np.float32),
        tuple(class_names),
        ["synthetic"],
    )


def finite_or_none(x: float | None) -> float | None:
    """JSON-safe float."""
    return None if x is None or not math.isfinite(x) else float(x)
