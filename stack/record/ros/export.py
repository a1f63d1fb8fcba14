"""`bushwhack log export LOG.mcap --ros2 -o DIR`: a Bushwhack log as a rosbag2 (metadata.yaml + MCAP storage,
CDR) with standard ROS 2 types, written with rosbags, so that ROS tools (ros2 bag, rviz2, Foxglove, PlotJuggler)
read a Bushwhack run as they read a robot's bag.

Topics (``/<ns>`` is the robot namespace of the key; ``--namespace`` changes it):

- sim/ground_truth → /<ns>/ground_truth/odom, nav_msgs/Odometry (world → base_link); twist: the simulator's
  true body velocity (sim/speed at the same stamp), else from successive poses
- sim/odom → /<ns>/odom, nav_msgs/Odometry (odom → base_link); twist from successive poses
- sim/tf → /<ns>/tf, tf2_msgs/TFMessage
- control/wheel_cmd → /<ns>/cmd_vel, geometry_msgs/Twist: v = r(ωl+ωr)/2, ω = r(ωr−ωl)/track with the vehicle
  config's geometry
- sim/speed → /<ns>/speed/commanded and /<ns>/speed/realized, geometry_msgs/TwistStamped (base_link): the
  applied command and the true body velocity; and /<ns>/terrain/class, std_msgs/String (class under the robot)
- sim/imu (when the log has it; logs from before the IMU do not) → /<ns>/imu, sensor_msgs/Imu
- sim/gnss (foxglove.LocationFix, when the run had fixes) → /<ns>/gnss/fix, sensor_msgs/NavSatFix
- point clouds (sim/patch, sim/lidar) → /<ns>/<name>, sensor_msgs/PointCloud2 with the cloud's fields
  (x, y, z float32, label uint8)
- grids with a ``label`` field (sim/truth_map, mapping/semantic_map) → /<ns>/<name>, nav_msgs/OccupancyGrid
  (cell = class index, −1 unknown)
- multi-layer grids (mapping/semantic_map, speedmap/speed_map) → /<ns>/<name>/grid_map, grid_map_msgs/GridMap
  (every field a layer; negative values, Bushwhack's unknown, become NaN)
- */log → /rosout, rcl_interfaces/Log

Every other topic (clock, acks, status, scenes, project messages without a ROS counterpart) is listed in the
report as skipped, with its count and reason. Frames are kept as the messages name them (world, odom,
base_link). Stamps are kept: a header stamp is the message's own stamp, and each message's bag time is the
stamp it was published with (sim time in lockstep runs), so header-less types (Twist, String) keep their
time and ``ros2 bag play --clock`` replays sim time. The receipt times of the recorder are not kept.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from stack.config import ConfigError, VehicleGeometry, load_vehicle_geometry
from stack.msgs.catalog import split_key
from stack.msgs.grid import msg_to_grid
from stack.msgs.layers import LABEL_FIELD
from stack.msgs.ros_types import GRID_MAP, header_msg, new_message, ros2_typestore, time_msg
from stack.record.reading import bushwhack_metadata, decode, iter_messages, open_log, type_name

ODOMETRY = "nav_msgs/msg/Odometry"
TF = "tf2_msgs/msg/TFMessage"
TWIST = "geometry_msgs/msg/Twist"
TWIST_STAMPED = "geometry_msgs/msg/TwistStamped"
STRING = "std_msgs/msg/String"
POINT_CLOUD2 = "sensor_msgs/msg/PointCloud2"
OCCUPANCY_GRID = "nav_msgs/msg/OccupancyGrid"
IMU = "sensor_msgs/msg/Imu"
NAVSATFIX = "sensor_msgs/msg/NavSatFix"
RTK_VARIANCE_M2 = 0.01  # a fix reporting less horizontal variance is an RTK (ground-based augmented) fix
LOG = "rcl_interfaces/msg/Log"

# foxglove.PackedElementField.NumericType → sensor_msgs/PointField datatype (the small integers differ)
POINT_FIELD_TYPE = {1: 2, 2: 1, 3: 4, 4: 3, 5: 6, 6: 5, 7: 7, 8: 8}
# foxglove.Log.Level → rcl_interfaces/Log level
LOG_LEVEL = {0: 0, 1: 10, 2: 20, 3: 30, 4: 40, 5: 50}
SKIP_REASONS = {
    "bushwhack.Clock": "ros2 bag play --clock publishes /clock from the bag times",
    "bushwhack.TickAck": "lockstep bookkeeping",
    "bushwhack.NodeStatus": "node bookkeeping",
}


class ExportError(RuntimeError):
    """The export cannot be written; the message names the file and the reason."""


@dataclass
class TopicExport:
    source: str  # Bushwhack topic (full key)
    topic: str  # ROS topic
    type: str  # ROS type
    count: int = 0


@dataclass
class ExportReport:
    log: str
    output: str
    vehicle: str
    exported: dict[str, TopicExport] = field(default_factory=dict)  # ROS topic → what it holds
    skipped: dict[str, dict[str, Any]] = field(default_factory=dict)  # Bushwhack topic → {type, count, reason}
    errors: dict[str, int] = field(default_factory=dict)  # Bushwhack topic → undecodable messages

    def as_dict(self) -> dict[str, Any]:
        return {
            "log": self.log,
            "output": self.output,
            "vehicle": self.vehicle,
            "exported": [vars(t) for t in self.exported.values()],
            "skipped": self.skipped,
            "errors": self.errors,
            "messages": sum(t.count for t in self.exported.values()),
        }


# ----- conversions (protobuf → rosbags message objects) ------------------------------------------
def _stamp_ns(ts: Any) -> int:
    return int(ts.seconds) * 1_000_000_000 + int(ts.nanos)


def _quaternion(S: Any, q: Any) -> Any:
    return S.types["geometry_msgs/msg/Quaternion"](
        x=q.x, y=q.y, z=q.z, w=q.w if (q.x, q.y, q.z, q.w) != (0, 0, 0, 0) else 1.0
    )


def _vector(S: Any, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> Any:
    return S.types["geometry_msgs/msg/Vector3"](x=float(x), y=float(y), z=float(z))


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class _PoseVelocity:
    """Body-frame velocity of a pose stream from the previous pose (backward differences; 0 for the first)."""

    def __init__(self) -> None:
        self.previous: tuple[int, float, float, float] | None = None

    def __call__(self, stamp_ns: int, x: float, y: float, yaw: float) -> tuple[float, float, float]:
        prev, self.previous = self.previous, (stamp_ns, x, y, yaw)
        if prev is None or stamp_ns <= prev[0]:
            return 0.0, 0.0, 0.0
        dt = (stamp_ns - prev[0]) * 1e-9
        vx_w, vy_w = (x - prev[1]) / dt, (y - prev[2]) / dt
        c, s = math.cos(yaw), math.sin(yaw)
        return c * vx_w + s * vy_w, -s * vx_w + c * vy_w, math.remainder(yaw - prev[3], math.tau) / dt


def odometry(S: Any, pose_msg: Any, child: str, twist: tuple[float, float, float]) -> Any:
    """foxglove.PoseInFrame + body twist (vx, vy, ωz) → nav_msgs/Odometry."""
    p, q = pose_msg.pose.position, pose_msg.pose.orientation
    T = S.types
    pose = T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=p.x, y=p.y, z=p.z), orientation=_quaternion(S, q)
    )
    body = T["geometry_msgs/msg/Twist"](linear=_vector(S, twist[0], twist[1]), angular=_vector(S, z=twist[2]))
    return new_message(
        S,
        ODOMETRY,
        header=header_msg(S, _stamp_ns(pose_msg.timestamp), pose_msg.frame_id),
        child_frame_id=child,
        pose=new_message(S, "geometry_msgs/msg/PoseWithCovariance", pose=pose),
        twist=new_message(S, "geometry_msgs/msg/TwistWithCovariance", twist=body),
    )


def tf_message(S: Any, msg: Any) -> Any:
    T = S.types
    transforms = [
        T["geometry_msgs/msg/TransformStamped"](
            header=header_msg(S, _stamp_ns(t.timestamp), t.parent_frame_id),
            child_frame_id=t.child_frame_id,
            transform=T["geometry_msgs/msg/Transform"](
                translation=_vector(S, t.translation.x, t.translation.y, t.translation.z),
                rotation=_quaternion(S, t.rotation),
            ),
        )
        for t in msg.transforms
    ]
    return T[TF](transforms=transforms)


def wheel_twist(S: Any, left: float, right: float, geometry: VehicleGeometry) -> Any:
    """Wheel angular velocities (rad/s) → body Twist of a skid-steer with the given geometry."""
    v = geometry.wheel_radius * (left + right) / 2.0
    omega = geometry.wheel_radius * (right - left) / geometry.track_width
    return S.types[TWIST](linear=_vector(S, v), angular=_vector(S, z=omega))


def twist_stamped(S: Any, stamp_ns: int, frame: str, v: float, omega: float) -> Any:
    return S.types[TWIST_STAMPED](
        header=header_msg(S, stamp_ns, frame), twist=S.types[TWIST](linear=_vector(S, v), angular=_vector(S, z=omega))
    )


def point_cloud2(S: Any, msg: Any) -> Any:
    """foxglove.PointCloud (points in its frame, identity pose) → sensor_msgs/PointCloud2 with the same fields."""
    q, p = msg.pose.orientation, msg.pose.position
    if (q.x, q.y, q.z) != (0.0, 0.0, 0.0) or (p.x, p.y, p.z) != (0.0, 0.0, 0.0):
        raise ValueError("point cloud pose is not the identity (points would need transforming)")
    stride = int(msg.point_stride)
    if stride <= 0 or len(msg.data) % stride:
        raise ValueError(f"point cloud data of {len(msg.data)} bytes is not a whole number of {stride}-byte points")
    fields = []
    for f in msg.fields:
        if f.type not in POINT_FIELD_TYPE:
            raise ValueError(f"point cloud field '{f.name}' has unsupported type {f.type}")
        fields.append(
            S.types["sensor_msgs/msg/PointField"](
                name=f.name, offset=f.offset, datatype=POINT_FIELD_TYPE[f.type], count=1
            )
        )
    n = len(msg.data) // stride
    return S.types[POINT_CLOUD2](
        header=header_msg(S, _stamp_ns(msg.timestamp), msg.frame_id),
        height=1,
        width=n,
        fields=fields,
        is_bigendian=False,
        point_step=stride,
        row_step=stride * n,
        data=np.frombuffer(msg.data, np.uint8).copy(),
        is_dense=True,
    )


def _origin_pose(S: Any, x: float, y: float) -> Any:
    T = S.types
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(x), y=float(y), z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
    )


def occupancy_grid(S: Any, msg: Any, labels: np.ndarray, origin: tuple[float, float], resolution: float) -> Any:
    """The label layer [H, W] (class index, negative = unknown) → nav_msgs/OccupancyGrid (−1 = unknown)."""
    stamp = _stamp_ns(msg.timestamp)
    height, width = labels.shape
    data = np.where(labels < 0, -1, np.clip(labels, 0, 127)).astype(np.int8).reshape(-1)
    info = S.types["nav_msgs/msg/MapMetaData"](
        map_load_time=time_msg(S, stamp),
        resolution=float(resolution),
        width=width,
        height=height,
        origin=_origin_pose(S, *origin),
    )
    return S.types[OCCUPANCY_GRID](header=header_msg(S, stamp, msg.frame_id), info=info, data=data)


def grid_map(S: Any, msg: Any, layers: dict[str, np.ndarray], origin: tuple[float, float], resolution: float) -> Any:
    """Grid layers [H, W] (row 0 at the lowest y) → grid_map_msgs/GridMap. grid_map stores each layer as a
    column-major [size_x, size_y] matrix whose index (0, 0) is the +x/+y corner, so the data of a layer is the
    grid flipped on both axes, read row by row; negative values (Bushwhack's unknown) become NaN."""
    T = S.types
    height, width = next(iter(layers.values())).shape
    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[
            T["std_msgs/msg/MultiArrayDimension"](label="column_index", size=height, stride=height * width),
            T["std_msgs/msg/MultiArrayDimension"](label="row_index", size=width, stride=width),
        ],
        data_offset=0,
    )
    data = []
    for values in layers.values():
        v = values.astype(np.float32)
        v = np.where(v < 0, np.float32(np.nan), v)
        flipped = np.ascontiguousarray(v[::-1, ::-1]).reshape(-1)
        data.append(T["std_msgs/msg/Float32MultiArray"](layout=layout, data=flipped))
    info = T["grid_map_msgs/msg/GridMapInfo"](
        resolution=float(resolution),
        length_x=width * resolution,
        length_y=height * resolution,
        pose=_origin_pose(S, origin[0] + 0.5 * width * resolution, origin[1] + 0.5 * height * resolution),
    )
    return T[GRID_MAP](
        header=header_msg(S, _stamp_ns(msg.timestamp), msg.frame_id),
        info=info,
        layers=list(layers),
        basic_layers=[],
        data=data,
        outer_start_index=0,
        inner_start_index=0,
    )


def imu(S: Any, msg: Any, stamp_ns: int, frame: str) -> Any:
    """A Bushwhack IMU message with sensor_msgs/Imu's field names (orientation, angular_velocity,
    linear_acceleration as x/y/z(/w) sub-messages) → sensor_msgs/Imu. A missing orientation is marked unknown
    (orientation_covariance[0] = −1), as the ROS message defines."""

    def vec(name: str) -> Any:
        v = getattr(msg, name)
        return _vector(S, v.x, v.y, v.z)

    orientation_cov = np.zeros(9)
    if hasattr(msg, "orientation") and msg.HasField("orientation"):
        orientation = _quaternion(S, msg.orientation)
    else:
        orientation, orientation_cov[0] = S.types["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0), -1.0
    return new_message(
        S,
        IMU,
        header=header_msg(S, stamp_ns, getattr(msg, "frame_id", "") or frame),
        orientation=orientation,
        orientation_covariance=orientation_cov,
        angular_velocity=vec("angular_velocity"),
        linear_acceleration=vec("linear_acceleration"),
    )


def navsatfix(S: Any, msg: Any) -> Any:
    """foxglove.LocationFix (sim/gnss) → sensor_msgs/NavSatFix: latitude, longitude, altitude and the ENU
    covariance as they are; status FIX, or GBAS_FIX for a centimetre-level (RTK) covariance; service GPS."""
    cov = np.zeros(9)
    given = list(msg.position_covariance)
    if len(given) == 9:
        cov[:] = given
    status = S.types["sensor_msgs/msg/NavSatStatus"]
    rtk = 0 < cov[0] < RTK_VARIANCE_M2 and 0 < cov[4] < RTK_VARIANCE_M2
    return new_message(
        S,
        NAVSATFIX,
        header=header_msg(S, _stamp_ns(msg.timestamp), msg.frame_id or "base_link"),
        status=new_message(
            S,
            "sensor_msgs/msg/NavSatStatus",
            status=status.STATUS_GBAS_FIX if rtk else status.STATUS_FIX,
            service=status.SERVICE_GPS,
        ),
        latitude=float(msg.latitude),
        longitude=float(msg.longitude),
        altitude=float(msg.altitude),
        position_covariance=cov,
        position_covariance_type=int(msg.position_covariance_type),  # same numbering (0 unknown … 3 known)
    )


def rosout(S: Any, msg: Any) -> Any:
    return new_message(
        S,
        LOG,
        stamp=time_msg(S, _stamp_ns(msg.timestamp)),
        level=LOG_LEVEL.get(msg.level, 0),
        name=msg.name,
        msg=msg.message,
        file=msg.file,
        line=int(msg.line),
    )


# ----- the export ----------------------------------------------------------------------------------
def _true_velocities(log: str | Path) -> dict[str, dict[int, tuple[float, float]]]:
    """robot → {stamp_ns: (realized speed, realized yaw rate)} from sim/speed (for the ground-truth twist)."""
    out: dict[str, dict[int, tuple[float, float]]] = defaultdict(dict)
    for schema, channel, message in iter_messages(log, lambda t: t.endswith("/sim/speed")):
        msg = decode(schema, message)
        parts = split_key(channel.topic)
        if msg is None or parts is None or type_name(schema, channel) != "bushwhack.SpeedSample":
            continue
        out[parts[0]][message.publish_time] = (msg.realized_speed, msg.realized_yaw_rate)
    return out


def _vehicle_path(log: str | Path, vehicle: str | None) -> str:
    if vehicle:
        return vehicle
    with open_log(log) as reader:
        configs: Any = bushwhack_metadata(reader).get("configs")  # None or malformed: TypeError below
    try:
        return str(configs["sim"]["params"]["vehicle"])
    except (TypeError, KeyError):
        return "vehicle/warthog.yaml"


Converted = Iterator[tuple[str, str, Any]]  # (ROS topic, ROS type, message)


def export_ros2(
    log: str | Path,
    output: str | Path,
    namespace: str | None = None,
    vehicle: str | None = None,
    progress: Callable[[int], None] | None = None,
    compress: bool = True,
) -> ExportReport:
    """Write `log` as a rosbag2 folder `output` (which must not exist). Raises LogError / ExportError.

    `progress(n)` is called with the number of source messages handled, every 500 and at the end.
    `compress`: zstd-compressed MCAP chunks (rosbag2's storage compression; every MCAP reader reads them)."""
    from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    log, output = Path(log), Path(output)
    if output.exists():
        raise ExportError(f"output '{output}' exists already; rosbag2 folders are never overwritten")
    vehicle_path = _vehicle_path(log, vehicle)
    try:
        geometry = load_vehicle_geometry(vehicle_path)
    except ConfigError as e:
        raise ExportError(f"vehicle config: {e}") from None
    S = ros2_typestore()
    velocities = _true_velocities(log)
    robots = _robots(log)
    if namespace is not None and len(robots) > 1:
        raise ExportError(
            f"--namespace needs a one-robot log (the robots' topics would collide); this one has {sorted(robots)}"
        )
    report = ExportReport(str(log), str(output), vehicle_path)
    pose_rates: dict[str, _PoseVelocity] = defaultdict(_PoseVelocity)

    def ros_name(robot: str, name: str) -> str:
        ns = robot if namespace is None else namespace.strip("/")
        return f"/{ns}/{name}" if ns else f"/{name}"

    def convert(robot: str, path: str, kind: str, msg: Any, stamp: int) -> Converted:
        module, _, name = path.rpartition("/")
        if path == "sim/ground_truth" and kind == "foxglove.PoseInFrame":
            true = velocities.get(robot, {}).get(stamp)
            q = msg.pose.orientation
            diff = pose_rates[robot + "/gt"](stamp, msg.pose.position.x, msg.pose.position.y, _yaw(q))
            twist = (true[0], 0.0, true[1]) if true is not None else diff
            yield ros_name(robot, "ground_truth/odom"), ODOMETRY, odometry(S, msg, "base_link", twist)
        elif path == "sim/odom" and kind == "foxglove.PoseInFrame":
            q = msg.pose.orientation
            twist = pose_rates[robot + "/odom"](stamp, msg.pose.position.x, msg.pose.position.y, _yaw(q))
            yield ros_name(robot, "odom"), ODOMETRY, odometry(S, msg, "base_link", twist)
        elif kind == "foxglove.FrameTransforms":
            yield ros_name(robot, "tf"), TF, tf_message(S, msg)
        elif kind == "bushwhack.WheelCommand":
            yield ros_name(robot, "cmd_vel"), TWIST, wheel_twist(S, msg.left, msg.right, geometry)
        elif kind == "bushwhack.SpeedSample":
            yield (
                ros_name(robot, "speed/commanded"),
                TWIST_STAMPED,
                twist_stamped(S, msg.stamp_ns, "base_link", msg.commanded_speed, msg.commanded_yaw_rate),
            )
            yield (
                ros_name(robot, "speed/realized"),
                TWIST_STAMPED,
                twist_stamped(S, msg.stamp_ns, "base_link", msg.realized_speed, msg.realized_yaw_rate),
            )
            yield ros_name(robot, "terrain/class"), STRING, S.types[STRING](data=msg.terrain_name)
        elif name == "imu" and all(hasattr(msg, f) for f in ("angular_velocity", "linear_acceleration")):
            yield ros_name(robot, "imu"), IMU, imu(S, msg, stamp, "base_link")
        elif kind == "foxglove.LocationFix":
            yield ros_name(robot, "gnss/fix"), NAVSATFIX, navsatfix(S, msg)
        elif kind == "foxglove.PointCloud":
            yield ros_name(robot, name), POINT_CLOUD2, point_cloud2(S, msg)
        elif kind == "foxglove.Grid":
            layers, origin, resolution = msg_to_grid(msg)
            if LABEL_FIELD in layers:
                yield (
                    ros_name(robot, name),
                    OCCUPANCY_GRID,
                    occupancy_grid(S, msg, layers[LABEL_FIELD], origin, resolution),
                )
            if len(layers) > 1 or LABEL_FIELD not in layers:
                yield ros_name(robot, f"{name}/grid_map"), GRID_MAP, grid_map(S, msg, layers, origin, resolution)
        elif kind == "foxglove.Log":
            yield "/rosout", LOG, rosout(S, msg)

    try:
        writer = Writer(output, version=9, storage_plugin=StoragePlugin.MCAP)
        if compress:
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        writer.open()
    except (WriterError, OSError) as e:
        raise ExportError(f"cannot write '{output}': {e}") from None
    connections: dict[tuple[str, str], Any] = {}
    written = handled = 0
    from mcap_protobuf.decoder import DecoderFactory

    schema_decoders = DecoderFactory()  # for protobuf types this version's stack.msgs does not know (sim/imu)

    def decode_any(schema: Any, channel: Any, message: Any) -> Any:
        msg = decode(schema, message)
        if msg is None and schema is not None and schema.encoding == "protobuf":
            try:
                decoder = schema_decoders.decoder_for(channel.message_encoding, schema)
                msg = decoder(message.data) if decoder is not None else None
            except Exception:  # noqa: BLE001 - a bad schema or payload: the message does not decode
                msg = None
        return msg

    def skip(topic: str, kind: str, reason: str) -> None:
        report.skipped.setdefault(topic, {"type": kind, "count": 0, "reason": reason})["count"] += 1

    try:
        for schema, channel, message in iter_messages(log):
            handled += 1
            if progress is not None and handled % 500 == 0:
                progress(handled)
            kind = type_name(schema, channel)
            parts = split_key(channel.topic)
            msg = decode_any(schema, channel, message)
            if parts is None or msg is None:
                undecodable = parts is not None and schema is not None and schema.encoding == "protobuf"
                if undecodable:
                    report.errors[channel.topic] = report.errors.get(channel.topic, 0) + 1
                skip(
                    channel.topic,
                    kind,
                    "message does not decode"
                    if undecodable
                    else "not a Bushwhack key"
                    if parts is None
                    else "raw payload",
                )
                continue
            try:
                converted = list(convert(parts[0], parts[1], kind, msg, message.publish_time))
            except ValueError as e:  # a message that decodes but cannot be represented (reported, skipped)
                report.errors[channel.topic] = report.errors.get(channel.topic, 0) + 1
                skip(channel.topic, kind, f"not convertible: {e}")
                continue
            if not converted:
                skip(channel.topic, kind, SKIP_REASONS.get(kind, "no standard ROS type"))
                continue
            for topic, ros_type, ros_msg in converted:
                key = (topic, ros_type)
                if key not in connections:
                    connections[key] = writer.add_connection(topic, ros_type, typestore=S)
                    report.exported[topic] = TopicExport(channel.topic, topic, ros_type)
                writer.write(connections[key], int(message.publish_time), S.serialize_cdr(ros_msg, ros_type))
                entry = report.exported[topic]
                entry.count += 1
                if channel.topic not in entry.source.split(", "):
                    entry.source += f", {channel.topic}"
            written += 1
    finally:
        writer.close()
    if progress is not None:
        progress(handled)
    return report


def _robots(log: Path) -> set[str]:
    """Robot namespaces of the log's channels (from the summary; a scan when the log has none)."""
    with open_log(log) as reader:
        try:
            summary = reader.get_summary()
        except Exception:  # noqa: BLE001 - a damaged summary: fall back to reading the channels
            summary = None
    topics = (
        [c.topic for c in summary.channels.values()]
        if summary is not None
        else {c.topic for _, c, _ in iter_messages(log)}
    )
    return {p[0] for t in topics if (p := split_key(t)) is not None}


def format_report(report: ExportReport) -> str:
    """The human-readable table of `log export`."""
    rows = sorted(report.exported.values(), key=lambda t: t.topic)
    width = max([len(t.topic) for t in rows] + [9])
    tw = max([len(t.type) for t in rows] + [4])
    lines = [
        f"wrote {report.output} (rosbag2, MCAP storage, CDR) from {report.log}; vehicle {report.vehicle}",
        "",
        f"{'ROS topic':<{width}}  {'type':<{tw}}  {'count':>7}  from",
    ]
    lines += [f"{t.topic:<{width}}  {t.type:<{tw}}  {t.count:>7}  {t.source}" for t in rows]
    if report.skipped:
        lines += ["", "not exported:"]
        lines += [
            f"  {topic} ({s['type']}, {s['count']}): {s['reason']}" for topic, s in sorted(report.skipped.items())
        ]
    if report.errors:
        lines += ["", "undecodable messages: " + ", ".join(f"{t}: {n}" for t, n in sorted(report.errors.items()))]
    return "\n".join(lines)
