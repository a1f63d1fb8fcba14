"""ROS message types for bag import and export (rosbags' type system; no ROS installation needed).

The standard types come from rosbags' ROS 2 Humble store. Two packages it does not ship are
registered from their .msg definitions: grid_map_msgs (the ROS 2 branch of ANYbotics/grid_map, where
the header sits in GridMap and GridMapInfo has none) and ackermann_msgs (commands of Ackermann robots).
"""

from __future__ import annotations

from functools import cache
from typing import Any

import numpy as np
from rosbags.interfaces import Nodetype
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

GRID_MAP = "grid_map_msgs/msg/GridMap"
GRID_MAP_INFO = "grid_map_msgs/msg/GridMapInfo"
ACKERMANN_DRIVE = "ackermann_msgs/msg/AckermannDrive"
ACKERMANN_DRIVE_STAMPED = "ackermann_msgs/msg/AckermannDriveStamped"

# .msg definitions (field lists only; comments dropped).
MSG_DEFINITIONS: dict[str, str] = {
    GRID_MAP_INFO: """
float64 resolution
float64 length_x
float64 length_y
geometry_msgs/Pose pose
""",
    GRID_MAP: """
std_msgs/Header header
grid_map_msgs/GridMapInfo info
string[] layers
string[] basic_layers
std_msgs/Float32MultiArray[] data
uint16 outer_start_index
uint16 inner_start_index
""",
    ACKERMANN_DRIVE: """
float32 steering_angle
float32 steering_angle_velocity
float32 speed
float32 acceleration
float32 jerk
""",
    ACKERMANN_DRIVE_STAMPED: """
std_msgs/Header header
ackermann_msgs/AckermannDrive drive
""",
}


def register_extra_types(store: Typestore) -> Typestore:
    """Add grid_map_msgs and ackermann_msgs to `store` (idempotent)."""
    missing = {name: text for name, text in MSG_DEFINITIONS.items() if name not in store.types}
    types: dict = {}
    for name, text in missing.items():
        types.update(get_types_from_msg(text, name))
    if types:
        store.register(types)
    return store


@cache
def ros2_typestore() -> Typestore:
    """ROS 2 Humble types plus grid_map_msgs and ackermann_msgs (shared; treat as read-only)."""
    return register_extra_types(get_typestore(Stores.ROS2_HUMBLE))


@cache
def ros1_typestore() -> Typestore:
    """ROS 1 Noetic types plus the same extras (for writing ROS 1 bags, e.g. in tests)."""
    return register_extra_types(get_typestore(Stores.ROS1_NOETIC))


_NUMPY_BASE = {
    "bool": np.bool_,
    "byte": np.uint8,
    "char": np.uint8,
    "int8": np.int8,
    "uint8": np.uint8,
    "int16": np.int16,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint32": np.uint32,
    "int64": np.int64,
    "uint64": np.uint64,
    "float32": np.float32,
    "float64": np.float64,
}


def _default(store: Typestore, kind: int, detail: Any) -> Any:
    if kind == Nodetype.BASE:
        base = detail[0]
        if base == "string":
            return ""
        if base == "bool":
            return False
        return 0.0 if base.startswith("float") else 0
    if kind == Nodetype.NAME:
        return new_message(store, detail)
    (sub_kind, sub_detail), length = detail
    if sub_kind == Nodetype.BASE and sub_detail[0] in _NUMPY_BASE:
        return np.zeros(length if kind == Nodetype.ARRAY else 0, _NUMPY_BASE[sub_detail[0]])
    count = length if kind == Nodetype.ARRAY else 0
    return [_default(store, sub_kind, sub_detail) for _ in range(count)]


def new_message(store: Typestore, typename: str, **fields: Any) -> Any:
    """A message of `typename` with every field zero / empty unless given (rosbags messages are dataclasses
    whose constructors want every field)."""
    _, definition = store.fielddefs[typename]
    values = {
        name: fields[name] if name in fields else _default(store, kind, detail) for name, (kind, detail) in definition
    }
    if typename == "geometry_msgs/msg/Quaternion" and "w" not in fields:
        values["w"] = 1.0  # the identity, as the .msg default says
    unknown = set(fields) - set(values)
    if unknown:
        raise TypeError(f"{typename} has no field(s) {sorted(unknown)}")
    return store.types[typename](**values)


def time_msg(store: Typestore, stamp_ns: int) -> Any:
    """builtin_interfaces/Time of a stamp in ns (ROS 1 time maps to the same type in rosbags)."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return store.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec)


def header_msg(store: Typestore, stamp_ns: int, frame_id: str) -> Any:
    """std_msgs/Header (with seq 0 in a ROS 1 store)."""
    return new_message(store, "std_msgs/msg/Header", stamp=time_msg(store, stamp_ns), frame_id=frame_id)
