"""Reading MCAP logs: open with a clear error, iterate, decode by schema name.

Any valid MCAP file reads, not only the recorder's: messages come through the chunk index when the
summary describes every channel and schema, and from a streaming read of the whole file otherwise
(no summary, or a summary without the channel and schema records — both valid). Chunk CRCs are
checked as chunks are opened. A damaged file ends in LogError, one line naming the file and the
reason, whatever the mcap library, the decompressor or struct raised underneath.
"""

from __future__ import annotations

import dataclasses
import json
import struct
import zlib
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import zstandard
from google.protobuf.message import DecodeError, Message
from mcap.exceptions import McapError
from mcap.reader import McapReader, NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage
from mcap.stream_reader import StreamReader
from mcap.summary import Summary

from stack.msgs import encoding_for, message_class
from stack.record.metadata import METADATA_NAME


class LogError(RuntimeError):
    """A log cannot be read; the message names the file and the reason."""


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
