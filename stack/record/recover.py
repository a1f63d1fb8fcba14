"""`bushwhack log recover`: salvage a log whose recorder died (SIGKILL, power loss, full disk).

The file is read record by record (mcap StreamReader, chunks kept whole): every complete chunk is
decompressed and checked against its CRC, and its schemas, channels and messages are copied into a
new, valid file with a summary; the torn tail (a partly written chunk) is reported and dropped.
"""

from __future__ import annotations

import dataclasses
import struct
import zlib
from pathlib import Path
from typing import Any

from mcap.exceptions import McapError
from mcap.records import Attachment, Channel, Chunk, Footer, Message, Metadata, Schema
from mcap.stream_reader import StreamReader, breakup_chunk
from mcap.writer import CompressionType, Writer

from stack.record.reading import LogError


@dataclasses.dataclass
class RecoveryReport:
    source: str
    output: str
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    channels: int = 0
    complete: bool = False        # the source had its footer (nothing was lost)
    stopped_at: int = 0           # byte offset where reading stopped
    source_bytes: int = 0
    reason: str = ""

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def default_output(path: Path) -> Path:
    return path.with_name(f"{path.stem}.recovered{path.suffix or '.mcap'}")


class _Copier:
    """Re-numbers schemas and channels into the new file as they are met."""

    def __init__(self, writer: Writer, report: RecoveryReport):
        self.writer, self.report = writer, report
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, int] = {}
        self.pending_schemas: dict[int, Schema] = {}
        self.metadata_seen: set[tuple] = set()

    def add(self, record: Any) -> None:
        w = self.writer
        if isinstance(record, Schema) and record.id not in self.schemas:
            self.schemas[record.id] = w.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in self.channels:
            self.channels[record.id] = w.register_channel(record.topic, record.message_encoding,
                                                          self.schemas.get(record.schema_id, 0),
                                                          dict(record.metadata))
            self.report.channels += 1
        elif isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is not None:
                w.add_message(channel, record.log_time, record.data, record.publish_time, record.sequence)
                self.report.messages += 1
        elif isinstance(record, Metadata):
            ident = (record.name, tuple(sorted(record.metadata.items())))
            if ident not in self.metadata_seen:
                self.metadata_seen.add(ident)
                w.add_metadata(record.name, dict(record.metadata))
        elif isinstance(record, Attachment):
            w.add_attachment(record.create_time, record.log_time, record.name, record.media_type, record.data)


def recover(source: str | Path, output: str | Path | None = None) -> RecoveryReport:
    """Copy every readable record of `source` into `output` (default <name>.recovered.mcap)."""
    source = Path(source)
    output = Path(output) if output else default_output(source)
    if output.resolve() == source.resolve():
        raise LogError(f"recover: output '{output}' must differ from the source")
    try:
        src = open(source, "rb")  # noqa: SIM115
    except OSError as e:
        raise LogError(f"cannot read '{source}': {e.strerror or e}") from None
    report = RecoveryReport(str(source), str(output), source_bytes=source.stat().st_size)
    try:
        dst = open(output, "wb")  # noqa: SIM115
    except OSError as e:
        src.close()
        raise LogError(f"cannot write '{output}': {e.strerror or e}") from None
    with src, dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile="", library="bushwhack-recover")
        copier = _Copier(writer, report)
        reader = StreamReader(src, emit_chunks=True, record_size_limit=1 << 31)
        try:
            for record in reader.records:
                report.stopped_at = src.tell()
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except (McapError, ValueError, zlib.error, struct.error, RuntimeError) as e:
                        report.bad_chunks += 1
                        report.reason = f"corrupt chunk skipped: {e}"
                        continue
                    report.chunks += 1
                    for r in inner:
                        copier.add(r)
                elif isinstance(record, Footer):
                    report.complete = True
                else:
                    copier.add(record)
        except (McapError, EOFError, ValueError, struct.error, MemoryError) as e:
            report.reason = f"torn tail at byte {report.stopped_at} of {report.source_bytes}: " \
                            f"{type(e).__name__}{(': ' + str(e)) if str(e) else ''}"
        if not report.messages and not report.chunks and not report.complete and report.stopped_at == 0:
            report.reason = report.reason or "no MCAP records found"
        writer.add_metadata("bushwhack.recovered", {k: str(v) for k, v in report.as_dict().items()})
        writer.finish()
    return report
