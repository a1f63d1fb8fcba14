"""The per-message header carried as the Zenoh attachment: stamp, sequence number, publisher id.

Fixed 20 bytes, little-endian: stamp_ns (int64), seq (uint64), publisher id (uint32). It rides
beside any payload (foxglove schemas included), so loss is countable on every topic.
"""

from __future__ import annotations

import struct
from typing import NamedTuple

_HEADER = struct.Struct("<qQI")
HEADER_SIZE = _HEADER.size


class Header(NamedTuple):
    stamp_ns: int
    seq: int
    publisher_id: int


def pack_header(stamp_ns: int, seq: int, publisher_id: int) -> bytes:
    return _HEADER.pack(stamp_ns, seq, publisher_id)


def unpack_header(data: bytes | None) -> Header | None:
    """The header, or None when the attachment is missing or not ours."""
    if data is None or len(data) != HEADER_SIZE:
        return None
    return Header(*_HEADER.unpack(data))
