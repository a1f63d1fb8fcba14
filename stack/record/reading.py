"""Reading MCAP logs: open with a clear error, iterate, decode by schema name.

Any valid MCAP file reads, not only the recorder's: messages come through the chunk index when the
summary describes every channel and schema, and from a streaming read of the whole file otherwise
(no summary, or a summary without the channel and schema records — both valid). Chunk CRCs are
checked as chunks are opened. A damaged file ends in LogError, one line naming the file and the
reason, whatever the mcap library, the decompressor or struct raised underneath.

Every chunk decompresses with a bound (`chunk_limit()`: 64 MiB, or $BW_MCAP_CHUNK_LIMIT_MB): a chunk
that declares more, or whose compressed frame declares or produces more, is refused before the
memory is taken (ChunkTooLarge). zstandard's one-shot `decompress` trusts a frame's own content size
over the limit it is given, and lz4's allocates what its frame declares, so both are streamed here
instead. This module installs that decompressor into the mcap library (its one chunk-opening
function, which every mcap reader calls) and, through `bound_rosbags()`, into rosbags' MCAP storage;
every other module reads MCAP through this one (tests/test_fuzz.py checks the imports).
"""

from __future__ import annotations

import bz2
import dataclasses
import functools
import io
import json
import math
import os
import struct
import zlib
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import lz4.frame
import mcap.stream_reader
import zstandard
from google.protobuf.message import DecodeError, Message
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError
from mcap.reader import McapReader, NonSeekingReader, make_reader
from mcap.records import Channel, Chunk, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import CRCValidationError, StreamReader, breakup_chunk
from mcap.summary import Summary

from stack.msgs import encoding_for, message_class
from stack.record.metadata import METADATA_NAME

__all__ = ["StreamReader", "breakup_chunk", "make_reader"]  # the mcap readers, bounded (import them from here)


class LogError(RuntimeError):
    """A log cannot be read; the message names the file and the reason."""


CHUNK_LIMIT_ENV = "BW_MCAP_CHUNK_LIMIT_MB"
DEFAULT_CHUNK_LIMIT_MB = 64  # the recorder closes chunks at 1 MiB; rosbag2 and Foxglove write a few MiB


class ChunkTooLarge(McapError):
    """A chunk would decompress beyond the limit."""


def chunk_limit() -> int:
    """Bytes one chunk may decompress to: $BW_MCAP_CHUNK_LIMIT_MB MiB, default 64 MiB."""
    raw = os.environ.get(CHUNK_LIMIT_ENV)
    if raw is None or not raw.strip():
        return DEFAULT_CHUNK_LIMIT_MB << 20
    try:
        mb = float(raw)
    except ValueError:
        mb = math.nan
    if not (math.isfinite(mb) and 0 < mb <= 1 << 20):
        raise LogError(f"${CHUNK_LIMIT_ENV}: expected a size in MiB in (0, 1048576], got {raw!r}")
    return int(mb * (1 << 20))


def _too_large(what: str, size: int, limit: int) -> ChunkTooLarge:
    return ChunkTooLarge(
        f"a {what} {size} bytes uncompressed, over the {limit >> 20} MiB chunk limit (${CHUNK_LIMIT_ENV} raises it)"
    )


def decompress_chunk(compression: str, data: bytes, declared: int, limit: int | None = None) -> bytes:
    """A chunk's records, decompressed without ever holding more than `limit` (+1) bytes of output."""
    limit = chunk_limit() if limit is None else limit
    if declared > limit:
        raise _too_large("chunk declares", declared, limit)
    if compression == "":
        return data
    if compression == "zstd":
        framed = zstandard.frame_content_size(data)  # -1 when the frame does not say
        if framed > limit:
            raise _too_large("zstd frame declares", framed, limit)
        window = 1 << max(20, min(27, (limit - 1).bit_length()))
        reader = zstandard.ZstdDecompressor(max_window_size=window).stream_reader(
            io.BytesIO(data), read_across_frames=True
        )
        parts, total = [], 0
        while total <= limit:
            part = reader.read(min(1 << 20, limit + 1 - total))
            if not part:
                break
            parts.append(part)
            total += len(part)
        if total > limit:
            raise _too_large("zstd chunk decompresses to over", limit, limit)
        return b"".join(parts)
    if compression == "lz4":
        framed = lz4.frame.get_frame_info(data).get("content_size") or 0
        if framed > limit:
            raise _too_large("lz4 frame declares", framed, limit)
        out = lz4.frame.LZ4FrameDecompressor().decompress(data, max_length=limit + 1)
        if len(out) > limit:
            raise _too_large("lz4 chunk decompresses to over", limit, limit)
        return out
    if compression == "bz2":  # ROS 1 bags
        out = bz2.BZ2Decompressor().decompress(data, max_length=limit + 1)
        if len(out) > limit:
            raise _too_large("bz2 chunk decompresses to over", limit, limit)
        return out
    raise McapError(f"unsupported chunk compression {compression!r}")


def _chunk_data_stream(chunk: Chunk, validate_crc: bool = False) -> tuple[ReadDataStream, int]:
    """mcap.stream_reader.get_chunk_data_stream, bounded."""
    data = decompress_chunk(chunk.compression, chunk.data, chunk.uncompressed_size)
    if validate_crc and chunk.uncompressed_crc != 0:
        crc = zlib.crc32(data)
        if crc != chunk.uncompressed_crc:
            raise CRCValidationError(expected=chunk.uncompressed_crc, actual=crc, record=chunk)
    return ReadDataStream(io.BytesIO(data)), len(data)


mcap.stream_reader.get_chunk_data_stream = _chunk_data_stream  # breakup_chunk, and so every mcap reader, calls it


def bound_rosbags() -> None:
    """Give rosbags' MCAP storage (ROS 2 bags) and ROS 1 bag chunks the same bounded decompression.
    (rosbag2's sqlite3 storage with file or message compression is not bounded here.)"""
    from rosbags.rosbag1 import reader as rosbag1_reader
    from rosbags.rosbag2 import storage_mcap

    for name in ("bz2", "lz4"):
        rosbag1_reader.decompressors[name] = functools.partial(decompress_chunk, name, declared=0)

    def bounded(compression: str) -> Callable[[bytes, int], bytes]:
        return lambda data, size: decompress_chunk(compression, data, size)

    for name in ("zstd", "lz4"):
        storage_mcap.DECOMPRESSORS[name] = bounded(name)


# What damaged bytes make the mcap readers raise: their own errors, and whatever struct, the
# decompressors (zstd, lz4: RuntimeError) and dict lookups of ids that were never defined raise.
READ_ERRORS: tuple[type[BaseException], ...] = (
    McapError,
    EOFError,
    ValueError,
    struct.error,
    KeyError,
    IndexError,
    OverflowError,
    MemoryError,
    RuntimeError,
    zlib.error,
    zstandard.ZstdError,
    OSError,
)


def _why(e: BaseException) -> str:
    text = str(e)
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def damaged(path: str | Path, e: BaseException) -> LogError:
    if isinstance(e, ChunkTooLarge):
        return LogError(f"'{path}' refused: {e}")
    return LogError(
        f"'{path}' is damaged or truncated ({_why(e)}); "
        f"see 'bushwhack log info --verify {path}', salvage with 'bushwhack log recover {path}'"
    )


@contextmanager
def _open_stream(path: Path) -> Iterator[IO[bytes]]:
    try:
        stream: IO[bytes] = open(path, "rb")  # noqa: SIM115
    except OSError as e:
        raise LogError(f"cannot read '{path}': {e.strerror or e}") from None
    with stream:
        yield stream


@contextmanager
def _open(path: Path) -> Iterator[tuple[IO[bytes], McapReader]]:
    with _open_stream(path) as stream:
        try:
            reader = make_reader(stream, validate_crcs=True)
            reader.get_header()
        except READ_ERRORS as e:
            raise LogError(f"'{path}' is not an MCAP file ({_why(e)})") from None
        yield stream, reader


@contextmanager
def open_log(path: str | Path) -> Iterator[McapReader]:
    """An MCAP reader over `path` (chunk CRCs checked); LogError naming the file when it is missing
    or not MCAP."""
    with _open(Path(path)) as (_, reader):
        yield reader


def read_summary(reader: McapReader, path: str | Path) -> Summary | None:
    """The summary section (None when the file has none); LogError when the footer is unreadable."""
    try:
        return reader.get_summary()
    except READ_ERRORS as e:
        if not _ends_in_magic(Path(path)):
            raise LogError(
                f"'{path}' ends without a footer (was the recorder killed, or the file cut short?); "
                f"run 'bushwhack log recover {path}'"
            ) from None
        raise LogError(
            f"'{path}' has a damaged footer or summary ({_why(e)}); run 'bushwhack log recover {path}'"
        ) from None


def _ends_in_magic(path: Path) -> bool:
    """Did the writer finish the file? (It ends in the MCAP magic after the footer.)"""
    try:
        with open(path, "rb") as f:
            f.seek(max(0, f.seek(0, 2) - 8))
            return f.read() == b"\x89MCAP0\r\n"
    except OSError:
        return False


def summary_is_complete(summary: Summary | None) -> bool:
    """Can messages be read through the chunk index? Only if the summary holds a chunk index and
    every channel (with its schema) that the chunks' messages name."""
    if summary is None or not summary.chunk_indexes or not summary.channels:
        return False
    if any(c.schema_id and c.schema_id not in summary.schemas for c in summary.channels.values()):
        return False
    indexed = {cid for index in summary.chunk_indexes for cid in index.message_index_offsets}
    return indexed <= summary.channels.keys()


@dataclasses.dataclass
class LogIndex:
    """What a log holds: from its summary when that is complete, else from one streaming read."""

    schemas: dict[int, Schema]
    channels: dict[int, Channel]
    message_counts: dict[int, int]  # channel id → messages
    start_ns: int  # first and last log time (0, 0 without messages)
    end_ns: int
    has_summary: bool

    @property
    def messages(self) -> int:
        return sum(self.message_counts.values())


def read_index(path: str | Path) -> LogIndex:
    """The channels, schemas and message counts of a log (LogError when it is damaged)."""
    path = Path(path)
    with open_log(path) as reader:
        summary = read_summary(reader, path)
    stats = summary.statistics if summary is not None else None
    if summary is not None and stats is not None and summary_is_complete(summary):
        indexed = {cid: stats.channel_message_counts.get(cid, 0) for cid in summary.channels}
        return LogIndex(
            dict(summary.schemas),
            dict(summary.channels),
            indexed,
            stats.message_start_time,
            stats.message_end_time,
            True,
        )
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}
    counts: Counter[int] = Counter()
    start = end = None
    with _open_stream(path) as stream:
        try:
            for record in StreamReader(stream, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas.setdefault(record.id, record)
                elif isinstance(record, Channel):
                    channels.setdefault(record.id, record)
                elif isinstance(record, McapMessage):
                    if record.channel_id not in channels:
                        raise McapError(f"message on channel {record.channel_id}, which no record defines")
                    counts[record.channel_id] += 1
                    start = record.log_time if start is None else min(start, record.log_time)
                    end = record.log_time if end is None else max(end, record.log_time)
        except READ_ERRORS as e:
            raise damaged(path, e) from None
    for cid in channels:
        counts.setdefault(cid, 0)
    return LogIndex(schemas, channels, dict(counts), start or 0, end or 0, summary is not None)


def wire_encoding(schema: Schema | None, channel: Channel) -> str:
    """The Zenoh payload encoding a recorded channel came with (what the player publishes)."""
    if channel.message_encoding == "protobuf" and schema is not None and schema.name:
        return encoding_for(schema.name)
    return channel.metadata.get("encoding", channel.message_encoding)


def type_name(schema: Schema | None, channel: Channel) -> str:
    if schema is not None and schema.name:
        return schema.name
    return channel.message_encoding or "(raw)"


def decode(schema: Schema | None, message: McapMessage) -> Message | None:
    """The protobuf message, or None for raw channels and undecodable payloads."""
    if schema is None or schema.encoding != "protobuf":
        return None
    try:
        msg = message_class(schema.name)()
        msg.ParseFromString(message.data)
    except (KeyError, DecodeError):
        return None
    return msg


def read_metadata(reader: McapReader) -> dict[str, dict[str, str]]:
    try:
        return {m.name: dict(m.metadata) for m in reader.iter_metadata()}
    except READ_ERRORS:
        return {}


def bushwhack_metadata(reader: McapReader) -> dict[str, Any]:
    """The "bushwhack" record with its JSON fields parsed."""
    raw = read_metadata(reader).get(METADATA_NAME, {})
    out: dict[str, Any] = {}
    for k, v in raw.items():
        if k in ("configs", "seeds", "class_names", "recorder"):
            try:
                out[k] = json.loads(v)
                continue
            except ValueError:
                pass
        out[k] = v
    return out


def iter_messages(
    path: str | Path, topics: Any = None, start_ns: int | None = None, end_ns: int | None = None
) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
    """(schema, channel, message) of [start_ns, end_ns); `topics` is a predicate on the channel topic.

    In log-time order through the chunk index; in file order when the summary is incomplete (a
    streaming read: sorting would hold the whole file in memory; recorded logs are in order anyway).
    """
    path = Path(path)
    with _open(path) as (stream, reader):
        summary = read_summary(reader, path)
        try:
            if summary_is_complete(summary):
                messages = reader.iter_messages(starting_at=start_ns, ending_before=end_ns, log_time_order=True)
            else:
                stream.seek(0)
                messages = NonSeekingReader(stream, validate_crcs=True).iter_messages(
                    starting_at=start_ns, ending_before=end_ns, log_time_order=False
                )
            for schema, channel, message in messages:
                if topics is None or topics(channel.topic):
                    yield schema, channel, message
        except READ_ERRORS as e:
            raise damaged(path, e) from None
