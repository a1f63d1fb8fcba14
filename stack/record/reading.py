"""Reading Bushwhack MCAP logs: open with a clear error, iterate, decode by schema name."""

from __future__ import annotations

import json
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from google.protobuf.message import DecodeError, Message
from mcap.exceptions import McapError
from mcap.reader import McapReader, make_reader
from mcap.records import Channel, Schema
from mcap.records import Message as McapMessage

from stack.msgs import encoding_for, message_class
from stack.record.metadata import METADATA_NAME


class LogError(RuntimeError):
    """A log cannot be read; the message names the file and the reason."""


@contextmanager
def open_log(path: str | Path) -> Iterator[McapReader]:
    """An MCAP reader over `path`; LogError naming the file when it is missing or not MCAP."""
    path = Path(path)
    try:
        stream: IO[bytes] = open(path, "rb")  # noqa: SIM115
    except OSError as e:
        raise LogError(f"cannot read '{path}': {e.strerror or e}") from None
    with stream:
        try:
            reader = make_reader(stream)
            reader.get_header()
        except (McapError, ValueError, EOFError, OSError) as e:
            raise LogError(f"'{path}' is not an MCAP file ({e})") from None
        yield reader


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
    except (McapError, EOFError, ValueError):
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


def iter_messages(path: str | Path, topics: Any = None, start_ns: int | None = None,
                  end_ns: int | None = None) -> Iterator[tuple[Schema | None, Channel, McapMessage]]:
    """(schema, channel, message) in log-time order; `topics` is a predicate on the channel topic."""
    with open_log(path) as reader:
        try:
            for schema, channel, message in reader.iter_messages(start_time=start_ns, end_time=end_ns,
                                                                 log_time_order=True):
                if topics is None or topics(channel.topic):
                    yield schema, channel, message
        except (McapError, EOFError, ValueError) as e:
            raise LogError(f"'{path}' is damaged or truncated ({type(e).__name__}: {e}); "
                           f"try 'bushwhack log recover {path}'") from None
