"""Protobuf message types by full name, the wire encoding string, and schema descriptors."""

from __future__ import annotations

import importlib
from functools import cache

from google.protobuf import descriptor_pb2
from google.protobuf.descriptor import FileDescriptor
from google.protobuf.message import Message

ENCODING_PREFIX = "application/protobuf;"

# Full type name → module holding it. Foxglove schemas come from foxglove-schemas-protobuf.
_FOXGLOVE = [
    "Grid",
    "PoseInFrame",
    "PosesInFrame",
    "FrameTransform",
    "FrameTransforms",
    "Odometry",
    "PointCloud",
    "SceneUpdate",
    "Log",
    "LaserScan",
    "LocationFix",
]
_MODULES = {f"foxglove.{name}": f"foxglove_schemas_protobuf.{name}_pb2" for name in _FOXGLOVE}
_PROJECT_MODULE = "stack.msgs.bushwhack_pb2"


@cache
def message_class(full_name: str) -> type[Message]:
    """The generated class for 'bushwhack.WheelCommand' or 'foxglove.Grid'; KeyError if unknown."""
    if full_name.startswith("bushwhack."):
        module = importlib.import_module(_PROJECT_MODULE)
    elif full_name in _MODULES:
        module = importlib.import_module(_MODULES[full_name])
    else:
        raise KeyError(f"unknown message type '{full_name}'")
    cls = getattr(module, full_name.split(".", 1)[1], None)
    if cls is None:
        raise KeyError(f"unknown message type '{full_name}'")
    return cls


def encoding_for(cls_or_name: type[Message] | str) -> str:
    """Payload encoding string for a message type: 'application/protobuf;<full type name>'."""
    name = cls_or_name if isinstance(cls_or_name, str) else cls_or_name.DESCRIPTOR.full_name
    return ENCODING_PREFIX + name


def type_from_encoding(encoding: str) -> str | None:
    """'application/protobuf;foxglove.Grid' → 'foxglove.Grid'; None for other encodings."""
    if encoding.startswith(ENCODING_PREFIX):
        return encoding[len(ENCODING_PREFIX) :] or None
    return None


def file_descriptor_set(cls: type[Message]) -> bytes:
    """Serialized FileDescriptorSet holding the message's file and its dependencies (MCAP schema data)."""
    fds = descriptor_pb2.FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: FileDescriptor) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        proto = descriptor_pb2.FileDescriptorProto()
        fd.CopyToProto(proto)
        fds.file.append(proto)

    add(cls.DESCRIPTOR.file)
    return fds.SerializeToString()
