"""Pure helpers between numpy and the foxglove geometry messages every module shares:
poses (PoseInFrame), labelled point clouds (PointCloud with x, y, z, label) and transforms."""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.PoseInFrame_pb2 import PoseInFrame

from stack.msgs.layers import PROB_PREFIX

# x, y, z float32 then the class label uint8: 13 bytes a point, little-endian, packed.
POINT_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1")])


def yaw_quaternion(yaw: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation about z."""
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def quaternion_yaw(x: float, y: float, z: float, w: float) -> float:
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def pose_msg(x: float, y: float, yaw: float, frame_id: str, stamp_ns: int, z: float = 0.0) -> PoseInFrame:
    msg = PoseInFrame(frame_id=frame_id)
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    msg.pose.position.x, msg.pose.position.y, msg.pose.position.z = float(x), float(y), float(z)
    q = msg.pose.orientation
    q.x, q.y, q.z, q.w = yaw_quaternion(float(yaw))
    return msg


def pose_from_msg(msg: PoseInFrame) -> tuple[float, float, float]:
    """(x, y, yaw) of a PoseInFrame."""
    p, q = msg.pose.position, msg.pose.orientation
    return p.x, p.y, quaternion_yaw(q.x, q.y, q.z, q.w)


def labelled_points_to_msg(xyz: np.ndarray, labels: np.ndarray, frame_id: str, stamp_ns: int) -> PointCloud:
    """N×3 points and N class labels → foxglove.PointCloud (fields x, y, z float32, label uint8)."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    packed = np.empty(len(xyz), dtype=POINT_DTYPE)
    packed["x"], packed["y"], packed["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    packed["label"] = np.asarray(labels, dtype=np.uint8).reshape(-1)
    msg = PointCloud(frame_id=frame_id, point_stride=POINT_DTYPE.itemsize, data=packed.tobytes())
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    msg.pose.orientation.w = 1.0
    f32, u8 = PackedElementField.FLOAT32, PackedElementField.UINT8
    msg.fields.extend(
        [
            PackedElementField(name="x", offset=0, type=f32),
            PackedElementField(name="y", offset=4, type=f32),
            PackedElementField(name="z", offset=8, type=f32),
            PackedElementField(name="label", offset=12, type=u8),
        ]
    )
    return msg


def msg_to_labelled_points(msg: PointCloud) -> tuple[np.ndarray, np.ndarray]:
    """foxglove.PointCloud written by labelled_points_to_msg → (N×3 float32, N uint8)."""
    names = [f.name for f in msg.fields]
    if names != ["x", "y", "z", "label"] or msg.point_stride != POINT_DTYPE.itemsize:
        raise ValueError(f"point cloud fields {names} (stride {msg.point_stride}) are not x, y, z, label (13 B)")
    if len(msg.data) % POINT_DTYPE.itemsize:
        raise ValueError(f"point cloud data of {len(msg.data)} bytes is not a whole number of 13-byte points")
    packed = np.frombuffer(msg.data, dtype=POINT_DTYPE)
    xyz = np.stack([packed["x"], packed["y"], packed["z"]], axis=1)
    return xyz, packed["label"].copy()


CLASS_PREFIX = PROB_PREFIX  # a point cloud's per-class probability fields, as a semantic grid's: p_<class name>


def class_points_to_msg(
    xyz: np.ndarray, probs: np.ndarray, class_names: Sequence[str], frame_id: str, stamp_ns: int
) -> PointCloud:
    """N×3 points with N×C class probabilities → foxglove.PointCloud: x, y, z float32, label uint8 (the most
    likely class, so Foxglove colours by it), then p_<class> float32 per class, packed."""
    xyz = np.asarray(xyz, dtype=np.float32).reshape(-1, 3)
    probs = np.asarray(probs, dtype=np.float32).reshape(xyz.shape[0], len(class_names))
    dtype = class_point_dtype(class_names)
    packed = np.empty(len(xyz), dtype=dtype)
    packed["x"], packed["y"], packed["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    packed["label"] = np.argmax(probs, axis=1).astype(np.uint8) if len(class_names) else 0
    for k, name in enumerate(class_names):
        packed[CLASS_PREFIX + name] = probs[:, k]
    msg = PointCloud(frame_id=frame_id, point_stride=dtype.itemsize, data=packed.tobytes())
    msg.timestamp.FromNanoseconds(int(stamp_ns))
    msg.pose.orientation.w = 1.0
    f32, u8 = PackedElementField.FLOAT32, PackedElementField.UINT8
    msg.fields.extend(
        [
            PackedElementField(name="x", offset=0, type=f32),
            PackedElementField(name="y", offset=4, type=f32),
            PackedElementField(name="z", offset=8, type=f32),
            PackedElementField(name="label", offset=12, type=u8),
            *(
                PackedElementField(name=CLASS_PREFIX + n, offset=13 + 4 * k, type=f32)
                for k, n in enumerate(class_names)
            ),
        ]
    )
    return msg


def class_point_dtype(class_names: Sequence[str]) -> np.dtype:
    return np.dtype(
        [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1"), *((CLASS_PREFIX + n, "<f4") for n in class_names)]
    )


def msg_to_class_points(msg: PointCloud) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """foxglove.PointCloud written by class_points_to_msg → (N×3 float32, N×C float32 probabilities, class
    names). ValueError (one line) when the layout is not that; the values are not checked here."""
    names = [f.name for f in msg.fields]
    if names[:4] != ["x", "y", "z", "label"] or not all(n.startswith(CLASS_PREFIX) for n in names[4:]):
        raise ValueError(f"point cloud fields {names} are not x, y, z, label, p_<class>...")
    classes = [n[len(CLASS_PREFIX) :] for n in names[4:]]
    if not classes or len(set(classes)) != len(classes):
        raise ValueError(f"point cloud probability fields {names[4:]} must name each class once")
    dtype = class_point_dtype(classes)
    expected = [(f.name, f.offset, f.type) for f in msg.fields]
    f32, u8 = PackedElementField.FLOAT32, PackedElementField.UINT8
    layout = [("x", 0, f32), ("y", 4, f32), ("z", 8, f32), ("label", 12, u8)]
    layout += [(CLASS_PREFIX + n, 13 + 4 * k, f32) for k, n in enumerate(classes)]
    if expected != layout or msg.point_stride != dtype.itemsize:
        raise ValueError(f"point cloud layout {expected} (stride {msg.point_stride}) is not the packed class layout")
    if len(msg.data) % dtype.itemsize:
        raise ValueError(
            f"point cloud data of {len(msg.data)} bytes is not a whole number of {dtype.itemsize}-byte points"
        )
    packed = np.frombuffer(msg.data, dtype=dtype)
    xyz = np.stack([packed["x"], packed["y"], packed["z"]], axis=1)
    probs = np.stack([packed[CLASS_PREFIX + n] for n in classes], axis=1)
    return xyz, probs, classes


def transform(parent: str, child: str, x: float, y: float, yaw: float, stamp_ns: int, z: float = 0.0) -> FrameTransform:
    t = FrameTransform(parent_frame_id=parent, child_frame_id=child)
    t.timestamp.FromNanoseconds(int(stamp_ns))
    t.translation.x, t.translation.y, t.translation.z = float(x), float(y), float(z)
    q = t.rotation
    q.x, q.y, q.z, q.w = yaw_quaternion(float(yaw))
    return t


def compose(a: tuple[float, float, float], b: tuple[float, float, float]) -> tuple[float, float, float]:
    """a ∘ b for planar poses (x, y, yaw)."""
    ax, ay, ath = a
    bx, by, bth = b
    c, s = math.cos(ath), math.sin(ath)
    return ax + c * bx - s * by, ay + s * bx + c * by, ath + bth


def invert(a: tuple[float, float, float]) -> tuple[float, float, float]:
    ax, ay, ath = a
    c, s = math.cos(ath), math.sin(ath)
    return -(c * ax + s * ay), -(-s * ax + c * ay), -ath


Pose2 = tuple[float, float, float]


def tf_tree(world_base: Pose2, odom_base: Pose2, stamp_ns: int) -> FrameTransforms:
    """world → odom → base_link from the true pose and the odometry estimate (odom drifts in world)."""
    world_odom = compose(world_base, invert(odom_base))
    msg = FrameTransforms()
    msg.transforms.extend(
        [transform("world", "odom", *world_odom, stamp_ns), transform("odom", "base_link", *odom_base, stamp_ns)]
    )
    return msg
