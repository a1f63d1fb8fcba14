"""MCAP writing core of the recorder (pure: no middleware).

One channel per (key expression, encoding, publisher id): the channel topic is the full key
(`bw/warthog/sim/speed`), protobuf payloads get message_encoding "protobuf" and a schema named by
the full type name whose data is a FileDescriptorSet, so Foxglove and any MCAP reader decode them;
payloads of any other encoding are kept raw with that encoding and no schema. log_time is the
receipt time, publish_time the message's own stamp, sequence the publisher's sequence number
(mod 2^32); the publisher id sits in the channel metadata, so a restarted publisher gets a channel
of its own. Chunks are zstd-compressed and closed at `chunk_size` bytes or `flush_period_s`
seconds, whichever comes first, and flushed to the OS then, so at most that much is at risk.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import IO, Annotated, Literal

from mcap.writer import CompressionType, Writer

from stack.config import NonNegFloat, ge, in_range
from stack.msgs import file_descriptor_set, message_class, type_from_encoding
from stack.record.splitset import SPLIT_METADATA, new_set_id, next_free_index, numbered_path, split_record
from stack.runtime.wire import Header

SEQ_MOD = 1 << 32
LIBRARY = "bushwhack-recorder"


class RecordError(RuntimeError):
    """A log cannot be written; the message names the file and the reason."""


@dataclasses.dataclass
class WriterOptions:
    chunk_size: Annotated[int, ge(1024)] = 1 << 20  # bytes of uncompressed messages per chunk
    compression: Literal["zstd", "lz4", "none"] = "zstd"
    flush_period_s: Annotated[float, in_range(0, 60, open_lo=True)] = 0.5  # close the open chunk and flush
    #                                  at least this often
    split_size_mb: NonNegFloat = 0.0  # start a new file past this size (0 = never)
    split_duration_s: NonNegFloat = 0.0  # start a new file past this much log time (0 = never)
    fsync: bool = False  # also fsync at each flush (survives power loss, costs I/O)


# (key, encoding, header or None, receipt_ns, payload)
Item = tuple[str, str, Header | None, int, bytes]


def _compression(name: str) -> CompressionType:
    try:
        return {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[name]
    except KeyError:
        raise ValueError(f"compression: must be zstd, lz4 or none, got {name!r}") from None


class LogWriter:
    """Writes recorded messages to one MCAP file, or a numbered series when splitting.

    Every file is a member of a split set (stack/record/splitset.py): `set_id` names the recording,
    and a writer that continues one (`first_index` > 0, `previous` = its last file) writes numbered
    files from there on, skipping any that exist, so it never overwrites."""

    def __init__(
        self,
        path: str | Path,
        options: WriterOptions | None = None,
        metadata: dict[str, dict[str, str]] | None = None,
        clock: Callable[[], float] = time.monotonic,
        *,
        set_id: str = "",
        first_index: int = 0,
        previous: Path | None = None,
    ):
        self.base = Path(path)
        self.set_id = set_id or new_set_id()
        self._index = first_index
        self._previous = previous
        self._reason = "restart" if first_index else "start"
        self.options = options or WriterOptions()
        self.metadata = metadata or {}
        self.clock = clock
        self.paths: list[Path] = []
        self.messages = 0
        self.bytes = 0
        self.failed: str | None = None
        self._splitting = self.options.split_size_mb > 0 or self.options.split_duration_s > 0
        self._stream: IO[bytes] | None = None
        self._writer: Writer | None = None
        self._open_next()

    # ----- files -------------------------------------------------------------------------------
    @property
    def path(self) -> Path:
        return self.paths[-1]

    def _fail(self, path: Path, e: OSError | ValueError) -> RecordError:
        if isinstance(e, FileExistsError):
            self.failed = f"'{path}' exists already: a recorder never overwrites (choose another output, or move it)"
            return RecordError(self.failed)
        reason = getattr(e, "strerror", None) or str(e)
        self.failed = f"cannot write '{path}': {reason}"
        return RecordError(self.failed)

    def _open_next(self) -> None:
        if self._index or self._splitting:
            self._index = next_free_index(self.base, self._index) if self._index else 0
            path = numbered_path(self.base, self._index)
        else:
            path = self.base
        self.paths.append(path)
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            # never overwrite: a new file only ("xb"); an existing path only when it is no regular file
            # (/dev/null for a benchmark, /dev/full in a test)
            special = path.exists() and not path.is_file()
            self._stream = open(path, "wb" if special else "xb")  # noqa: SIM115 - closed in _close_current
            self._writer = Writer(
                self._stream, chunk_size=self.options.chunk_size, compression=_compression(self.options.compression)
            )
            self._writer.start(profile="", library=LIBRARY)
            self._writer.add_metadata(
                SPLIT_METADATA, split_record(self.set_id, self._index, self._previous, self._reason)
            )
            for name, data in self.metadata.items():
                self._writer.add_metadata(name, data)
            self._stream.flush()
        except OSError as e:
            raise self._fail(path, e) from None
        self._schemas: dict[str, int] = {}
        self._channels: dict[tuple[str, str, int | None], int] = {}
        self._file_bytes = 0
        self._file_start_ns: int | None = None
        self._last_flush = self.clock()
        self._previous, self._index = path, self._index + 1

    def _close_current(self) -> None:
        if self._writer is None:
            return
        writer, stream, self._writer, self._stream = self._writer, self._stream, None, None
        assert stream is not None  # opened together with the writer
        try:
            writer.finish()
            stream.flush()
            if self.options.fsync:
                os.fsync(stream.fileno())
        except OSError as e:
            raise self._fail(self.path, e) from None
        finally:
            try:
                stream.close()
            except OSError:
                pass

    # ----- messages ----------------------------------------------------------------------------
    def _channel(self, key: str, encoding: str, header: Header | None) -> int:
        pid = header.publisher_id if header is not None else None
        ident = (key, encoding, pid)
        channel = self._channels.get(ident)
        if channel is not None:
            return channel
        type_name = type_from_encoding(encoding)
        schema_id, message_encoding = 0, encoding
        if type_name is not None:
            try:
                cls = message_class(type_name)
            except KeyError:
                cls = None
            if cls is not None:
                assert self._writer is not None  # a file is open while messages are written
                schema_id = self._schemas.get(type_name) or self._writer.register_schema(
                    name=type_name, encoding="protobuf", data=file_descriptor_set(cls)
                )
                self._schemas[type_name] = schema_id
                message_encoding = "protobuf"
        meta = {"encoding": encoding}
        assert self._writer is not None  # a file is open while messages are written
        if pid is not None:
            meta["publisher_id"] = str(pid)
        channel = self._writer.register_channel(
            topic=key, message_encoding=message_encoding, schema_id=schema_id, metadata=meta
        )
        self._channels[ident] = channel
        return channel

    def write_batch(self, items: Iterable[Item]) -> None:
        """Append messages (in arrival order); may close a chunk, flush, or start the next file."""
        if self.failed:
            raise RecordError(self.failed)
        try:
            for key, encoding, header, receipt_ns, payload in items:
                if self._splitting and self._due_split(receipt_ns):
                    self._reason = "size" if self._file_bytes >= self.options.split_size_mb * 1e6 > 0 else "duration"
                    self._close_current()
                    self._open_next()
                channel = self._channel(key, encoding, header)
                if header is None:
                    stamp, seq = receipt_ns, 0
                else:
                    stamp, seq = header.stamp_ns, header.seq % SEQ_MOD
                assert self._writer is not None  # a file is open while messages are written
                self._writer.add_message(
                    channel_id=channel, log_time=receipt_ns, data=payload, publish_time=stamp, sequence=seq
                )
                if self._file_start_ns is None:
                    self._file_start_ns = receipt_ns
                self.messages += 1
                self.bytes += len(payload)
                self._file_bytes += len(payload)
            self.maybe_flush()
        except OSError as e:
            raise self._fail(self.path, e) from None

    def _due_split(self, receipt_ns: int) -> bool:
        o = self.options
        if self._file_start_ns is None:
            return False
        return (o.split_size_mb > 0 and self._file_bytes >= o.split_size_mb * 1e6) or (
            o.split_duration_s > 0 and receipt_ns - self._file_start_ns >= o.split_duration_s * 1e9
        )

    def maybe_flush(self, force: bool = False) -> None:
        """Close the open chunk and hand everything to the OS if `flush_period_s` has passed."""
        now = self.clock()
        if self._writer is None or not (force or now - self._last_flush >= self.options.flush_period_s):
            return
        self._last_flush = now
        try:
            self._writer.flush()
            if self.options.fsync:
                assert self._stream is not None  # opened together with the writer
                os.fsync(self._stream.fileno())
        except OSError as e:
            raise self._fail(self.path, e) from None

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        if self._writer is not None and not self.failed:
            try:
                self._writer.add_metadata(name, data)
            except OSError as e:
                raise self._fail(self.path, e) from None

    def close(self) -> list[Path]:
        """Write the summary (indexes, statistics) and close; returns the files written."""
        self._close_current()
        return list(self.paths)
