"""Training tuples from a real robot's ROS bags: ROS 1 ``.bag`` files and rosbag2 folders or storage files
(MCAP or SQLite, CDR), read with ``rosbags`` (no ROS installation needed).

A topic-mapping YAML (``--topics``, schema: ``RosTopicsConfig`` below; examples in configs/ros_topics/) says
where the three parts of a tuple are:

- **commanded speed**: ``geometry_msgs/Twist`` or ``TwistStamped`` (``linear.x``), or
  ``ackermann_msgs/AckermannDrive(Stamped)`` (``speed``). A command holds until the next one, for at most
  ``command.hold_s`` (a robot's command watchdog); later samples count as ``no_command``.
- **realized speed**: ``nav_msgs/Odometry`` (``twist.twist.linear.x``, the body-frame forward speed) or
  ``geometry_msgs/TwistStamped``; or, with ``from_poses: true``, the forward speed from successive poses
  (``Odometry``, ``PoseStamped``, ``PoseWithCovarianceStamped``): the displacement between one pose and
  the next, projected on the mean heading, over the stamp difference. Each realized-speed message is one
  sample, at its stamp.
- **terrain class under the robot**, one of three sources:
  ``topic``: a per-message class, ``std_msgs/String`` (a class name) or an integer ``std_msgs`` type
  (UInt8, Int32, ...: an index into ``classes``); ``map``: a semantic map, ``nav_msgs/OccupancyGrid``
  (cell value = class index, negative = unknown) or ``grid_map_msgs/GridMap`` (layer ``layer``, NaN =
  unknown), looked up at the robot's pose (``pose_topic``) in the newest map at or before the sample;
  ``raster``: a georeferenced class raster file (PNG/PGM with the map_server convention: first image row
  at the top, i.e. largest y; or ``.npy`` with row 0 at ``origin`` y), cell value = class index,
  ``unknown_value`` = unknown.

Time alignment: every message is placed at its header stamp (the bag's record time when it has no
header or a zero stamp). A sample takes the newest command at or before its stamp (held up to
``hold_s``), the class message or pose nearest in time within ``tolerance_s`` (default 0.05 s: a
quarter of a 5 Hz class topic's period, 2.5 periods of a 50 Hz odometry), and the map newest at or
before it within ``max_map_age_s``. A map and a pose in different frames are not looked up (counted as
``frame_mismatch``): transform them first, or give the pose topic in the map's frame.

After alignment the usual rules of ``stack.speedmap.dataset`` apply unchanged (stops, transients with the
settle time, reverse clipping, unknown classes). Messages that do not decode, topics that are missing or
of an unsupported type, and samples that find no command / class / pose are reported by topic and count
(``RosImportReport``), never as a traceback.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Iterable, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from stack.config import ConfigError, NonNegFloat, PosFloat, from_dict, load_yaml, resolve_config_path
from stack.speedmap.config import DatasetConfig
from stack.speedmap.dataset import DatasetError, ExtractionStats, SpeedDataset, SpeedSamples, extract, join_parts

log = logging.getLogger(__name__)

TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
ODOMETRY = "nav_msgs/msg/Odometry"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
POSE_COV_STAMPED = "geometry_msgs/msg/PoseWithCovarianceStamped"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
GRID_MAP = "grid_map_msgs/msg/GridMap"
STRING = "std_msgs/msg/String"
ACKERMANN = "ackermann_msgs/msg/AckermannDrive"
ACKERMANN_STAMPED = "ackermann_msgs/msg/AckermannDriveStamped"
INTEGER_TYPES = {
    f"std_msgs/msg/{t}" for t in ("UInt8", "Int8", "UInt16", "Int16", "UInt32", "Int32", "UInt64", "Int64")
}

COMMAND_TYPES = (TWIST, TWIST_STAMPED, ACKERMANN, ACKERMANN_STAMPED)
REALIZED_TYPES = (ODOMETRY, TWIST_STAMPED)
POSE_TYPES = (ODOMETRY, POSE_STAMPED, POSE_COV_STAMPED)
MAP_TYPES = (OCCUPANCY_GRID, GRID_MAP)
CLASS_TYPES = (STRING, *sorted(INTEGER_TYPES))


# ----- the topic-mapping file ---------------------------------------------------------------------
@dataclass(frozen=True)
class CommandTopic:
    topic: str = ""
    type: str = ""  # optional; when given, the bag's type must match
    hold_s: PosFloat = 0.5  # a command stays in effect this long without a new one

    def validate(self) -> None:
        if not self.topic:
            raise ValueError("topic: required (the commanded-speed topic, e.g. /cmd_vel)")
        if self.type and _normal_type(self.type) not in COMMAND_TYPES:
            raise ValueError(f"type: must be one of {list(COMMAND_TYPES)}, got {self.type!r}")


@dataclass(frozen=True)
class RealizedTopic:
    topic: str = ""
    type: str = ""
    from_poses: bool = False  # forward speed from successive poses instead of the message's twist

    def validate(self) -> None:
        if not self.topic:
            raise ValueError("topic: required (the realized-speed topic, e.g. /odometry/filtered)")
        allowed = POSE_TYPES if self.from_poses else REALIZED_TYPES
        if self.type and _normal_type(self.type) not in allowed:
            raise ValueError(f"type: must be one of {list(allowed)}, got {self.type!r}")


@dataclass(frozen=True)
class TerrainSource:
    source: Literal["topic", "map", "raster"] = "topic"
    topic: str = ""  # topic: the class topic; map: the semantic-map topic
    type: str = ""
    layer: str = "label"  # map (GridMap): the layer holding class indices
    pose_topic: str = ""  # map/raster: where the robot is (default: the realized-speed topic)
    file: str = ""  # raster: PNG/PGM/NPY file (relative to the topic file)
    resolution: float = 0.0  # raster: metres per cell
    origin: list[float] = field(default_factory=lambda: [0.0, 0.0])  # raster: (x, y) of the lower-left corner
    frame_id: str = ""  # raster: its frame; checked against the pose's frame when both are set
    unknown_value: int = 255  # raster: cell value for unknown terrain
    max_map_age_s: PosFloat = 30.0  # map: a map older than this at the sample's stamp is not used

    def validate(self) -> None:
        if self.source in ("topic", "map") and not self.topic:
            raise ValueError(f"topic: required for source '{self.source}'")
        allowed = CLASS_TYPES if self.source == "topic" else MAP_TYPES
        if self.type and self.source != "raster" and _normal_type(self.type) not in allowed:
            raise ValueError(f"type: must be one of {list(allowed)}, got {self.type!r}")
        if self.source == "raster":
            if not self.file:
                raise ValueError("file: required for source 'raster'")
            if not self.resolution > 0:
                raise ValueError(f"resolution: must be > 0 for source 'raster', got {self.resolution}")
            if len(self.origin) != 2:
                raise ValueError(f"origin: must be [x, y], got {self.origin}")


@dataclass(frozen=True)
class RosTopicsConfig:
    """The topic-mapping file of `bushwhack train --ros --topics FILE`."""

    command: CommandTopic = field(default_factory=CommandTopic)
    realized: RealizedTopic = field(default_factory=RealizedTopic)
    terrain: TerrainSource = field(default_factory=TerrainSource)
    classes: list[str] = field(default_factory=list)  # class names, in index order
    unknown_names: list[str] = field(default_factory=lambda: ["", "unknown"])  # class names meaning unknown
    tolerance_s: NonNegFloat = 0.05  # class message / pose within this of the sample's stamp
    stamps: Literal["header", "bag"] = "header"  # header stamps (bag time when none), or the bag's record time
    dataset: dict[str, Any] = field(default_factory=dict)  # overrides of configs/speedmap.yaml `dataset:`
    base_dir: str = ""  # set on load: the topic file's folder (relative raster paths)

    def validate(self) -> None:
        if len(set(self.classes)) != len(self.classes):
            raise ValueError(f"classes: names must be unique, got {self.classes}")
        if self.terrain.source != "topic" and not self.classes:
            raise ValueError(
                f"classes: required for terrain source '{self.terrain.source}' (the cell values are indices into it)"
            )


def load_topics_config(path: str | Path) -> RosTopicsConfig:
    """Parse and check a topic-mapping file; ConfigError names the file and field."""
    p = resolve_config_path(path)
    data = load_yaml(p)
    if not isinstance(data, dict):
        raise ConfigError("expected a mapping (command:, realized:, terrain:, classes:)", file=p)
    for key in ("command", "realized"):
        if key not in data:
            raise ConfigError("required", file=p, field=key)
    config = from_dict(RosTopicsConfig, {**data, "base_dir": str(p.parent)}, file=p)
    from_dict(DatasetConfig, config.dataset, file=p, prefix="dataset.")  # the same rules as for MCAP logs
    return config


def _normal_type(name: str) -> str:
    """'geometry_msgs/Twist' → 'geometry_msgs/msg/Twist' (rosbags' names for ROS 1 and ROS 2 types)."""
    parts = name.strip().split("/")
    return f"{parts[0]}/msg/{parts[1]}" if len(parts) == 2 else name.strip()


# ----- what happened on the way -------------------------------------------------------------------
@dataclass
class RosImportReport:
    """Per bag and topic: what was read, what could not be used, and why."""

    bags: list[str] = field(default_factory=list)
    messages: dict[str, int] = field(default_factory=dict)  # topic → messages read
    decode_errors: dict[str, int] = field(default_factory=dict)  # topic → messages that did not decode
    missing_topics: dict[str, list[str]] = field(default_factory=dict)  # bag → wanted topics not in it
    bag_topics: dict[str, list[str]] = field(default_factory=dict)  # bag → its topics, when some were missing
    namespaces: dict[str, str] = field(default_factory=dict)  # bag → "/warthog → /demo0c": the namespace used
    wrong_type: dict[str, str] = field(default_factory=dict)  # topic → "its type (wanted ...)"
    truncated_bags: list[str] = field(default_factory=list)
    samples: int = 0  # realized-speed samples
    no_command: int = 0  # no command at or before the sample within hold_s (dropped)
    no_class: int = 0  # no class message / pose / map for the sample (kept as unknown → dropped)
    frame_mismatch: int = 0  # map or raster and pose in different frames
    outside_map: int = 0  # pose outside the map or raster
    non_finite: int = 0

    def add_count(self, table: dict[str, int], topic: str, n: int = 1) -> None:
        table[topic] = table.get(topic, 0) + n

    def problems(self) -> list[str]:
        """One line per problem, naming the bag or topic and the count."""
        out = [
            f"{bag}: topic {', '.join(topics)} not found (the bag has {_listing(self.bag_topics.get(bag, []))})"
            for bag, topics in self.missing_topics.items()
        ]
        out += [
            f"{bag}: read under namespace {ns}: the bag's only namespace with every topic of the topic file"
            for bag, ns in self.namespaces.items()
        ]
        out += [f"topic {t}: {n} message(s) did not decode" for t, n in self.decode_errors.items() if n]
        out += [f"topic {t}: type {what}" for t, what in self.wrong_type.items()]
        out += [f"{bag}: damaged; kept what was read before the damage" for bag in self.truncated_bags]
        for name, n in (
            ("had no command within hold_s", self.no_command),
            ("found no terrain class (no class message, pose or map in time)", self.no_class),
            ("had the map and the pose in different frames", self.frame_mismatch),
            ("were outside the map", self.outside_map),
            ("were not finite", self.non_finite),
        ):
            if n:
                out.append(f"{n} of {self.samples} samples {name}")
        return out


def _listing(topics: list[str], limit: int = 12) -> str:
    if not topics:
        return "no topics"
    more = f", ... ({len(topics)} in all)" if len(topics) > limit else ""
    return ", ".join(topics[:limit]) + more


def namespace_swap(wanted: Iterable[str], available: Iterable[str]) -> tuple[str, str] | None:
    """(old, new): the one namespace under which `available` has every `wanted` topic, the wanted topics'
    first component (their namespace) replaced; '' is no namespace. None when there is no such single one.
    A rosbag2 export is written under the log's robot (`/demo0c/speed/commanded`), and a topic file names
    one robot (`/warthog/speed/commanded`): this finds the bag's."""
    wanted, available = sorted(set(wanted)), set(available)
    if not wanted:
        return None
    common: set[str] | None = None
    olds = set()
    for topic in wanted:
        parts = topic.strip("/").split("/")
        old, rest = (parts[0], parts[1:]) if len(parts) > 1 else ("", parts)
        olds.add(old)
        found = set()
        for b in available:
            bp = b.strip("/").split("/")
            if bp[len(bp) - len(rest) :] == rest and len(bp) - len(rest) in (0, 1):
                found.add(bp[0] if len(bp) > len(rest) else "")
        common = found if common is None else common & found
    if common is None or len(common) != 1 or len(olds) != 1:
        return None
    (new,) = common
    (old,) = olds
    return None if new == old else (f"/{old}" if old else "/", f"/{new}" if new else "/")


def _renamed(topic: str, swap: tuple[str, str]) -> str:
    old, new = (s.rstrip("/") for s in swap)
    rest = topic[len(old) :] if old and topic.startswith(old + "/") else topic
    return f"{new}{rest}" if rest.startswith("/") else f"{new}/{rest}"


# ----- reading a bag ------------------------------------------------------------------------------
@dataclass
class _Stream:
    """Decoded messages of one topic, in time order."""

    stamp_ns: np.ndarray
    values: list[Any]
    frame: list[str]


def _stamp(msg: Any, bag_ns: int, use_header: bool) -> int:
    header = getattr(msg, "header", None)
    if use_header and header is not None:
        ns = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
        if ns > 0:
            return ns
    return int(bag_ns)


def _frame(msg: Any) -> str:
    header = getattr(msg, "header", None)
    return header.frame_id.lstrip("/") if header is not None else ""


def _read_bag(
    path: Path, topics: set[str], config: RosTopicsConfig, report: RosImportReport
) -> tuple[dict[str, _Stream], dict[str, str]]:
    """Decode the given topics of one bag → ({topic: stream}, {topic: its type}); missing topics are reported."""
    from rosbags.highlevel import AnyReader

    from stack.msgs.ros_types import ros2_typestore
    from stack.record.reading import bound_rosbags

    bound_rosbags()  # a chunk decompresses within the MCAP chunk limit, in ROS bags too
    rows: dict[str, tuple[list[int], list[Any], list[str]]] = {t: ([], [], []) for t in topics}
    try:
        reader = AnyReader([path], default_typestore=ros2_typestore())
        reader.open()
    except Exception as e:  # noqa: BLE001 - any reader failure is a bad input file, reported by name
        raise DatasetError(f"bag {path}: cannot read ({type(e).__name__}: {e})") from None
    try:
        available = {c.topic: c.msgtype for c in reader.connections}
        missing = sorted(t for t in topics if t not in available)
        source = {t: t for t in topics}  # wanted topic → the bag's topic
        swap = namespace_swap(topics, available) if missing and len(missing) == len(topics) else None
        if swap is not None:  # an export under another robot's namespace: read it there
            source = {t: _renamed(t, swap) for t in topics}
            report.namespaces[path.name] = f"{swap[1]} (the file names {swap[0]})"
            missing = []
        elif missing:
            report.missing_topics[path.name] = missing
            report.bag_topics[path.name] = sorted(available)
        wanted_of = {b: t for t, b in source.items()}
        types = {wanted_of[b]: kind for b, kind in available.items() if b in wanted_of}
        connections = [c for c in reader.connections if c.topic in wanted_of]
        use_header = config.stamps == "header"
        if connections:
            try:
                for connection, bag_ns, raw in reader.messages(connections=connections):
                    topic = wanted_of[connection.topic]
                    report.add_count(report.messages, topic)
                    try:
                        msg = reader.deserialize(raw, connection.msgtype)
                    except Exception:  # noqa: BLE001 - a malformed message is counted and skipped
                        report.add_count(report.decode_errors, topic)
                        continue
                    stamps, values, frames = rows[topic]
                    stamps.append(_stamp(msg, bag_ns, use_header))
                    values.append((connection.msgtype, msg))
                    frames.append(_frame(msg))
            except Exception as e:  # noqa: BLE001 - a damaged tail must not lose what was read
                report.truncated_bags.append(path.name)
                log.warning("bag %s: stopped reading at damaged data (%s: %s)", path, type(e).__name__, e)
    finally:
        reader.close()
    streams = {}
    for topic, (stamps, values, frames) in rows.items():
        order = np.argsort(np.asarray(stamps, np.int64), kind="stable")
        streams[topic] = _Stream(
            np.asarray(stamps, np.int64)[order], [values[i] for i in order], [frames[i] for i in order]
        )
    return streams, types


def _role(
    streams: dict[str, _Stream],
    types: dict[str, str],
    topic: str,
    allowed: tuple[str, ...],
    role: str,
    report: RosImportReport,
) -> _Stream:
    """The stream of `topic` if its type can serve as `role`, else an empty one (reported)."""
    stream = streams[topic]
    if topic in types and types[topic] not in allowed:
        report.wrong_type[topic] = f"{types[topic]} cannot be the {role} (wanted one of {', '.join(allowed)})"
        return _Stream(np.zeros(0, np.int64), [], [])
    return stream


# ----- message → numbers --------------------------------------------------------------------------
def _command_speed(msgtype: str, msg: Any) -> float:
    if msgtype == TWIST:
        return float(msg.linear.x)
    if msgtype == TWIST_STAMPED:
        return float(msg.twist.linear.x)
    if msgtype == ACKERMANN:
        return float(msg.speed)
    return float(msg.drive.speed)


def _twist_speed(msgtype: str, msg: Any) -> float:
    return float(msg.twist.twist.linear.x if msgtype == ODOMETRY else msg.twist.linear.x)


def _pose_xy_yaw(msgtype: str, msg: Any) -> tuple[float, float, float]:
    pose = msg.pose.pose if msgtype in (ODOMETRY, POSE_COV_STAMPED) else msg.pose
    q = pose.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return float(pose.position.x), float(pose.position.y), yaw


def poses_array(stream: _Stream) -> np.ndarray:
    """[N, 3] (x, y, yaw) of a pose stream."""
    if not stream.values:
        return np.zeros((0, 3))
    return np.asarray([_pose_xy_yaw(t, m) for t, m in stream.values], np.float64)


def forward_speed_from_poses(stamp_ns: np.ndarray, poses: np.ndarray) -> np.ndarray:
    """Forward speed [N] from successive planar poses [N, 3]: the displacement to the next pose, projected
    on the mean heading of the two, over their time difference (the last sample repeats the one before;
    a repeated stamp gives NaN)."""
    n = stamp_ns.shape[0]
    if n < 2:
        return np.full(n, np.nan)
    dt = np.diff(stamp_ns).astype(np.float64) * 1e-9
    d = np.diff(poses[:, :2], axis=0)
    yaw = poses[:-1, 2] + 0.5 * np.angle(np.exp(1j * np.diff(poses[:, 2])))
    forward = d[:, 0] * np.cos(yaw) + d[:, 1] * np.sin(yaw)
    with np.errstate(divide="ignore", invalid="ignore"):
        speed = np.where(dt > 0, forward / dt, np.nan)
    return np.append(speed, speed[-1])


def nearest_within(source_ns: np.ndarray, query_ns: np.ndarray, tolerance_ns: int) -> np.ndarray:
    """Index of the nearest source stamp for each query stamp, −1 when none is within the tolerance."""
    if source_ns.shape[0] == 0:
        return np.full(query_ns.shape[0], -1, np.int64)
    right = np.clip(np.searchsorted(source_ns, query_ns, side="left"), 0, source_ns.shape[0] - 1)
    left = np.clip(right - 1, 0, source_ns.shape[0] - 1)
    pick = np.where(np.abs(source_ns[left] - query_ns) <= np.abs(source_ns[right] - query_ns), left, right)
    return np.where(np.abs(source_ns[pick] - query_ns) <= tolerance_ns, pick, -1)


def latest_within(source_ns: np.ndarray, query_ns: np.ndarray, max_age_ns: int) -> np.ndarray:
    """Index of the newest source stamp at or before each query stamp, −1 when none is within max_age."""
    index = np.searchsorted(source_ns, query_ns, side="right") - 1
    ok = index >= 0
    age = query_ns - source_ns[np.clip(index, 0, None)] if source_ns.shape[0] else np.zeros_like(query_ns)
    return np.where(ok & (age <= max_age_ns), index, -1)


# ----- class maps ----------------------------------------------------------------------------------
@dataclass
class ClassGrid:
    """A class raster in a frame: values [H, W] (row 0 at the lower y edge), origin corner (x, y), yaw."""

    values: np.ndarray  # float64; NaN or negative = unknown
    origin: tuple[float, float]
    resolution: float
    yaw: float = 0.0
    frame_id: str = ""

    def lookup(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(class value [N] as int64, −1 unknown; inside [N] bool) at world points [N, 2]."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        dx, dy = xy[:, 0] - self.origin[0], xy[:, 1] - self.origin[1]
        col = np.floor((c * dx + s * dy) / self.resolution).astype(np.int64)
        row = np.floor((-s * dx + c * dy) / self.resolution).astype(np.int64)
        h, w = self.values.shape
        inside = (row >= 0) & (row < h) & (col >= 0) & (col < w)
        v = self.values[np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)]
        known = inside & np.isfinite(v) & (v >= 0)
        return np.where(known, np.rint(np.where(known, v, 0)), -1).astype(np.int64), inside


def occupancy_grid_classes(msg: Any) -> ClassGrid:
    """nav_msgs/OccupancyGrid with class indices as cell values (negative = unknown)."""
    info = msg.info
    values = np.asarray(msg.data, np.int8).astype(np.float64)
    if values.shape[0] != info.width * info.height:
        raise ValueError(f"OccupancyGrid data has {values.shape[0]} cells, info says {info.width}×{info.height}")
    q = info.origin.orientation
    yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
    return ClassGrid(
        values.reshape(info.height, info.width),
        (info.origin.position.x, info.origin.position.y),
        float(info.resolution),
        yaw,
        _frame(msg),
    )


def grid_map_classes(msg: Any, layer: str) -> ClassGrid:
    """grid_map_msgs/GridMap layer → ClassGrid. grid_map index (i, j) runs from the +x/+y corner towards −x/−y
    (column-major [size_x, size_y] with the circular-buffer start indices); flipped here to row 0 = lowest y."""
    if layer not in msg.layers:
        raise ValueError(f"GridMap has no layer '{layer}' (layers: {list(msg.layers)})")
    res = float(msg.info.resolution)
    size_x, size_y = int(round(msg.info.length_x / res)), int(round(msg.info.length_y / res))
    data = np.asarray(msg.data[list(msg.layers).index(layer)].data, np.float64)
    if data.shape[0] != size_x * size_y:
        raise ValueError(f"GridMap layer '{layer}' has {data.shape[0]} cells, info says {size_x}×{size_y}")
    storage = data.reshape(size_y, size_x)  # [j, i] (column-major storage of M[i, j])
    storage = np.roll(storage, (-int(msg.inner_start_index), -int(msg.outer_start_index)), axis=(0, 1))
    values = storage[::-1, ::-1]  # [row along +y, col along +x]
    p = msg.info.pose.position
    q = msg.info.pose.orientation
    if abs(q.x) > 1e-9 or abs(q.y) > 1e-9 or abs(q.z) > 1e-9:
        raise ValueError("GridMap pose must be axis-aligned")
    origin = (p.x - 0.5 * size_x * res, p.y - 0.5 * size_y * res)
    return ClassGrid(values, origin, res, 0.0, _frame(msg))


def load_class_raster(terrain: TerrainSource, base_dir: str) -> ClassGrid:
    """The raster file of a `source: raster` terrain entry."""
    path = Path(terrain.file)
    if not path.is_absolute() and not path.exists():
        path = Path(base_dir) / path
    try:
        if path.suffix == ".npy":
            values = np.load(path, allow_pickle=False).astype(np.float64)
        else:
            from PIL import Image

            with Image.open(path) as image:
                values = np.asarray(image.convert("L") if image.mode not in ("L", "I", "I;16") else image, np.float64)[
                    ::-1
                ]  # image row 0 is the top (map_server)
    except (OSError, ValueError) as e:
        raise DatasetError(f"terrain raster {path}: cannot read ({e})") from None
    if values.ndim != 2:
        raise DatasetError(f"terrain raster {path}: expected a 2-D class raster, got shape {values.shape}")
    values = np.where(values == terrain.unknown_value, -1.0, values)
    return ClassGrid(
        values, (float(terrain.origin[0]), float(terrain.origin[1])), terrain.resolution, 0.0, terrain.frame_id
    )


# ----- one bag → raw samples -------------------------------------------------------------------------
def read_bag_samples(
    path: str | Path,
    config: RosTopicsConfig,
    class_names: Sequence[str],
    report: RosImportReport,
    raster: ClassGrid | None = None,
) -> SpeedSamples:
    """Decode and align one bag (rules in the module docstring) into raw samples before the dataset rules."""
    path = Path(path)
    if not path.exists():
        raise DatasetError(f"bag {path}: not found")
    report.bags.append(path.name)
    terrain = config.terrain
    pose_topic = terrain.pose_topic or config.realized.topic
    # the message types each role accepts (a topic may serve several roles, e.g. odometry: speed and pose)
    command_types = (_normal_type(config.command.type),) if config.command.type else COMMAND_TYPES
    realized_types = (
        (_normal_type(config.realized.type),)
        if config.realized.type
        else POSE_TYPES
        if config.realized.from_poses
        else REALIZED_TYPES
    )
    terrain_types = (
        (_normal_type(terrain.type),) if terrain.type else CLASS_TYPES if terrain.source == "topic" else MAP_TYPES
    )
    topics = {config.command.topic, config.realized.topic}
    topics |= {terrain.topic} if terrain.source in ("topic", "map") else set()
    topics |= {pose_topic} if terrain.source in ("map", "raster") else set()
    decode_errors_before = sum(report.decode_errors.values())
    streams, types = _read_bag(path, topics, config, report)
    command = _role(streams, types, config.command.topic, command_types, "command", report)
    realized = _role(streams, types, config.realized.topic, realized_types, "realized speed", report)
    t = realized.stamp_ns
    if config.realized.from_poses:
        speed = forward_speed_from_poses(t, poses_array(realized))
    else:
        speed = np.asarray([_twist_speed(kind, m) for kind, m in realized.values], np.float64)
    report.samples += int(t.shape[0])

    cmd_values = np.asarray([_command_speed(kind, m) for kind, m in command.values], np.float64)
    cmd_index = latest_within(command.stamp_ns, t, int(round(config.command.hold_s * 1e9)))
    has_command = cmd_index >= 0
    report.no_command += int(np.count_nonzero(~has_command))
    commanded = np.where(has_command, cmd_values[np.clip(cmd_index, 0, None)] if cmd_values.size else 0.0, np.nan)

    tolerance_ns = int(round(config.tolerance_s * 1e9))
    class_index = np.full(t.shape[0], -1, np.int64)
    class_name = np.full(t.shape[0], "", dtype=object)
    if terrain.source == "topic":
        stream = _role(streams, types, terrain.topic, terrain_types, "terrain class", report)
        pick = nearest_within(stream.stamp_ns, t, tolerance_ns)
        found = pick >= 0
        if any(kind == STRING for kind, _ in stream.values):
            names = np.asarray(
                [str(m.data) if kind == STRING else "" for kind, m in stream.values] + [""], dtype=object
            )
            class_name = names[np.where(found, pick, len(stream.values))]
        else:
            values = np.asarray([int(m.data) for _, m in stream.values] + [-1], np.int64)
            class_index = values[np.where(found, pick, len(stream.values))]
        report.no_class += int(np.count_nonzero(~found))
    else:
        poses = _role(streams, types, pose_topic, POSE_TYPES, "pose", report)
        maps = (
            _role(streams, types, terrain.topic, terrain_types, "semantic map", report)
            if terrain.source == "map"
            else None
        )
        class_index = _classes_from_map(t, poses, maps, terrain, raster, tolerance_ns, report)

    class_name = np.where(np.isin(class_name, list(config.unknown_names)), "", class_name).astype(object)
    finite = np.isfinite(speed) & (np.isfinite(commanded) | ~has_command)
    report.non_finite += int(np.count_nonzero(~finite))
    keep = has_command & finite
    stats = ExtractionStats(
        messages=int(t.shape[0]),
        decode_errors=sum(report.decode_errors.values()) - decode_errors_before,
        non_finite=int(np.count_nonzero(~finite)),
        truncated_files=int(path.name in report.truncated_bags),
    )
    return SpeedSamples(
        t[keep],
        np.zeros(int(np.count_nonzero(keep)), np.int64),
        commanded[keep],
        speed[keep],
        np.where(class_name[keep] == "", class_index[keep], 0),
        class_name[keep],
        list(class_names) or None,
        stats,
        path.name,
    )


def _classes_from_map(
    t: np.ndarray,
    poses: _Stream,
    maps: _Stream | None,
    terrain: TerrainSource,
    raster: ClassGrid | None,
    tolerance_ns: int,
    report: RosImportReport,
) -> np.ndarray:
    """Class index per sample [N] (−1 unknown): the map cell under the robot's pose."""
    out = np.full(t.shape[0], -1, np.int64)
    pose_index = nearest_within(poses.stamp_ns, t, tolerance_ns)
    xy = poses_array(poses)[:, :2] if poses.values else np.zeros((0, 2))
    pose_frames = np.asarray(poses.frame + [""], dtype=object)[np.where(pose_index >= 0, pose_index, len(poses.frame))]
    has_pose = pose_index >= 0
    grids: list[ClassGrid | None]
    if terrain.source == "raster":
        assert raster is not None
        grids, grid_index = [raster], np.where(has_pose, 0, -1)
    else:
        assert maps is not None
        grids = []
        for kind, msg in maps.values:
            try:
                grids.append(
                    occupancy_grid_classes(msg) if kind == OCCUPANCY_GRID else grid_map_classes(msg, terrain.layer)
                )
            except ValueError as e:
                report.add_count(report.decode_errors, terrain.topic)
                log.warning("topic %s: map not usable (%s)", terrain.topic, e)
                grids.append(None)
        grid_index = latest_within(maps.stamp_ns, t, int(round(terrain.max_map_age_s * 1e9)))
        grid_index = np.where(has_pose, grid_index, -1)
    report.no_class += int(np.count_nonzero(grid_index < 0))
    for g in np.unique(grid_index[grid_index >= 0]):  # a loop over maps, not over samples
        grid = grids[g]
        rows = np.flatnonzero(grid_index == g)
        if grid is None:
            report.no_class += rows.shape[0]
            continue
        frames = pose_frames[rows]
        same_frame = (frames == grid.frame_id) | (frames == "") | (grid.frame_id == "")
        report.frame_mismatch += int(np.count_nonzero(~same_frame))
        rows = rows[same_frame]
        values, inside = grid.lookup(xy[pose_index[rows]])
        report.outside_map += int(np.count_nonzero(~inside))
        out[rows] = values
    return out


# ----- bags → data set -----------------------------------------------------------------------------
def load_ros_dataset(
    paths: Iterable[str | Path],
    topics: RosTopicsConfig,
    class_names: Sequence[str] | None = None,
    config: DatasetConfig | None = None,
) -> tuple[SpeedDataset, RosImportReport]:
    """Training tuples from ROS bags (rules in the module docstring) and the report of what was skipped.
    `config`: the extraction rules; when None, the defaults with the topic file's `dataset:` overrides (the CLI
    applies those itself, below its --set options)."""
    if config is None:
        config = from_dict(DatasetConfig, dict(topics.dataset))
    paths = [Path(p) for p in paths]
    if not paths:
        raise DatasetError("no bags given")
    names = list(class_names) if class_names else list(topics.classes)
    raster = load_class_raster(topics.terrain, topics.base_dir) if topics.terrain.source == "raster" else None
    report = RosImportReport()
    raw = [read_bag_samples(p, topics, names, report, raster) for p in paths]
    if not names:  # class names as strings on a class topic: the names seen, by first appearance
        seen = np.concatenate([r.terrain_name for r in raw]) if raw else np.zeros(0, object)
        unique, first = np.unique(seen[seen != ""].astype(str), return_index=True)
        names = [str(n) for n in unique[np.argsort(first)]]
    if not names:
        problems = "; ".join(report.problems()) or "no class names in the bags"
        raise DatasetError(
            f"no terrain classes in {[r.source for r in raw]} ({problems}); give `classes:` in the "
            "topic file or --classes"
        )
    parts = [extract(r, names, config) for r in raw]
    if not sum(p[0].shape[0] for p in parts):
        problems = "; ".join(report.problems()) or "every sample was a stop, a transient or of unknown terrain"
        raise DatasetError(f"no usable samples in {[r.source for r in raw]}: {problems}")
    dataset = join_parts(
        parts,
        names,
        [r.source for r in raw],
        {**asdict(config), "ros": ros_rules(topics), "ros_report": asdict(report)},
    )
    return dataset, report


def ros_rules(topics: RosTopicsConfig) -> dict[str, Any]:
    """The topic mapping as recorded in the model file (JSON-ready)."""
    out = asdict(topics)
    out.pop("base_dir", None)
    return out
