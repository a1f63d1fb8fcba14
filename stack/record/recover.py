"""`bushwhack log recover`: salvage a log whose recorder died (SIGKILL, power loss, full disk) or
whose bytes were damaged.

The file is walked record by record (stack.record.scan): every chunk is decompressed and checked
against its CRC, and the schemas, channels and messages of the intact ones are copied into a new,
valid file with a summary. A bad chunk or a damaged record is skipped and reported, and reading
resynchronises at the next intact chunk, so everything after the damage is kept too; the torn
tail (a partly written chunk) is reported and dropped. A message whose channel record was lost
gets it from the source's summary when that is still readable.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from mcap.records import Attachment, Channel, Footer, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from stack.record.reading import READ_ERRORS, LogError, make_reader
from stack.record.scan import map_file, walk


@dataclasses.dataclass
class RecoveryReport:
    source: str
    output: str
    messages: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    channels: int = 0
    complete: bool = False  # the source had its footer and nothing was skipped
    stopped_at: int = 0  # byte offset where reading stopped
    source_bytes: int = 0
    reason: str = ""
    orphan_messages: int = 0  # messages dropped: their channel record was lost with the damage
    skipped: list[dict[str, Any]] = dataclasses.field(default_factory=list)  # {offset, end, reason}

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def default_output(path: Path) -> Path:
    return path.with_name(f"{path.stem}.recovered{path.suffix or '.mcap'}")


class _Copier:
    """Re-numbers schemas and channels into the new file as they are met."""

    def __init__(
        self,
        writer: Writer,
        report: RecoveryReport,
        spare_schemas: dict[int, Schema],
        spare_channels: dict[int, Channel],
    ):
        self.writer, self.report = writer, report
        self.schemas: dict[int, int] = {}
        self.channels: dict[int, int] = {}
        self.spare_schemas, self.spare_channels = spare_schemas, spare_channels  # from the summary
        self.metadata_seen: set[tuple] = set()

    def add(self, record: Any) -> None:
        w = self.writer
        if isinstance(record, Schema) and record.id not in self.schemas:
            self.schemas[record.id] = w.register_schema(record.name, record.encoding, record.data)
        elif isinstance(record, Channel) and record.id not in self.channels:
            if record.schema_id and record.schema_id not in self.schemas and record.schema_id in self.spare_schemas:
                self.add(self.spare_schemas[record.schema_id])
            self.channels[record.id] = w.register_channel(
                record.topic, record.message_encoding, self.schemas.get(record.schema_id, 0), dict(record.metadata)
            )
            self.report.channels += 1
        elif isinstance(record, Message):
            if record.channel_id not in self.channels and record.channel_id in self.spare_channels:
                self.add(self.spare_channels[record.channel_id])
            channel = self.channels.get(record.channel_id)
            if channel is None:
                self.report.orphan_messages += 1
            else:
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
    if not source.is_file():
        raise LogError(f"cannot read '{source}': {'not a file' if source.exists() else 'no such file'}")
    report = RecoveryReport(str(source), str(output), source_bytes=source.stat().st_size)
    buf = map_file(source)
    spare_schemas, spare_channels = _summary_records(source)
    try:
        dst = open(output, "wb")  # noqa: SIM115
    except OSError as e:
        raise LogError(f"cannot write '{output}': {e.strerror or e}") from None
    with dst:
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile="", library="bushwhack-recover")
        copier = _Copier(writer, report, spare_schemas, spare_channels)
        last = None
        for piece in walk(buf):
            report.stopped_at, last = piece.end, piece
            if piece.problem:
                report.skipped.append({"offset": piece.offset, "end": piece.end, "reason": piece.problem})
                if piece.problem.startswith("chunk"):
                    report.bad_chunks += 1
            elif piece.inner is not None:
                report.chunks += 1
                for r in piece.inner:
                    copier.add(r)
            elif isinstance(piece.record, Footer):
                report.complete = not report.skipped
            elif piece.record is not None:
                copier.add(piece.record)
        if hasattr(buf, "close"):
            buf.close()
        # the recorder died mid-write: the unreadable stretch runs to the end of the file
        torn = (
            last is not None
            and bool(last.problem)
            and last.end == report.source_bytes
            and not last.problem.startswith("chunk")
        )
        reasons = (
            [f"torn tail at byte {last.offset} of {report.source_bytes}: {last.problem}"]
            if torn and last is not None
            else []
        )
        if report.bad_chunks:
            first = next(s for s in report.skipped if s["reason"].startswith("chunk"))
            reasons.append(
                f"{report.bad_chunks} corrupt chunks skipped (first: bytes {first['offset']}-{first['end']}: "
                f"{first['reason']})"
            )
        other = len(report.skipped) - report.bad_chunks - (1 if torn else 0)
        if other > 0:
            reasons.append(
                f"{other} damaged stretches skipped (first: bytes {report.skipped[0]['offset']}-"
                f"{report.skipped[0]['end']}: {report.skipped[0]['reason']})"
            )
        if report.orphan_messages:
            reasons.append(f"{report.orphan_messages} messages dropped (their channel record was lost)")
        if not report.messages and not report.chunks and not report.complete:
            reasons.append("no MCAP records found" if not report.skipped else "nothing readable")
        report.reason = "; ".join(reasons)
        writer.add_metadata("bushwhack.recovered", {k: str(v) for k, v in report.as_dict().items() if k != "skipped"})
        writer.finish()
    return report


def _summary_records(source: Path) -> tuple[dict[int, Schema], dict[int, Channel]]:
    """The schemas and channels the source's summary repeats, if its footer and summary still read."""
    try:
        with open(source, "rb") as f:
            summary = make_reader(f).get_summary()
    except READ_ERRORS:
        return {}, {}
    return (dict(summary.schemas), dict(summary.channels)) if summary else ({}, {})
