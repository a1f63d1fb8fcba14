"""A record-by-record walk over the bytes of an MCAP file that survives damage (pure: no middleware).

The mcap library's readers stop at the first bad byte. `walk` instead frames every record itself,
parses each from its own bytes only (a corrupt inner length cannot read past its record), opens every
chunk and checks its CRC, and after anything it cannot read searches forward for the next intact
chunk — a chunk header whose fields agree with each other and whose records decompress, match the
CRC and parse — so one bad record costs only itself. `log info --verify` and `log recover` use it.
"""

from __future__ import annotations

import dataclasses
import io
import mmap
import struct
import zlib
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from stack.record.reading import LogError, breakup_chunk

MAGIC = b"\x89MCAP0\r\n"
FRAME = 9  # opcode (1 byte) + record length (8 bytes)
CHUNK_FIXED = 8 + 8 + 8 + 4 + 4 + 8  # a chunk body without its compression name and records
COMPRESSIONS = ("", "zstd", "lz4")

_READERS: dict[int, Callable[[ReadDataStream], McapRecord]] = {
    Opcode.HEADER: Header.read,
    Opcode.FOOTER: Footer.read,
    Opcode.SCHEMA: Schema.read,
    Opcode.CHANNEL: Channel.read,
    Opcode.CHUNK: Chunk.read,
    Opcode.MESSAGE_INDEX: MessageIndex.read,
    Opcode.CHUNK_INDEX: ChunkIndex.read,
    Opcode.ATTACHMENT: Attachment.read,
    Opcode.ATTACHMENT_INDEX: AttachmentIndex.read,
    Opcode.STATISTICS: Statistics.read,
    Opcode.METADATA: Metadata.read,
    Opcode.METADATA_INDEX: MetadataIndex.read,
    Opcode.SUMMARY_OFFSET: SummaryOffset.read,
    Opcode.DATA_END: DataEnd.read,
}


@dataclasses.dataclass
class Piece:
    """One stretch of the file: a record (a chunk with the records inside it), or skipped bytes."""

    offset: int
    end: int
    opcode: int = 0
    record: McapRecord | None = None
    inner: list[McapRecord] | None = None  # a chunk's records
    problem: str = ""  # why [offset, end) was skipped ('' = read fine)


def parse_record(opcode: int, body: bytes | memoryview) -> McapRecord | None:
    """The record in `body` (None for opcodes the format reserves for extensions)."""
    if opcode == Opcode.MESSAGE:
        return Message.read(ReadDataStream(io.BytesIO(body)), len(body))
    reader = _READERS.get(opcode)
    return reader(ReadDataStream(io.BytesIO(body))) if reader else None


def open_chunk(chunk: Chunk) -> list[McapRecord]:
    """The records of a chunk, its CRC checked (ValueError naming the reason when it is bad)."""
    if chunk.compression not in COMPRESSIONS:
        raise ValueError(f"unknown compression '{chunk.compression}'")
    if chunk.compression == "" and chunk.uncompressed_size != len(chunk.data):
        raise ValueError(f"uncompressed size {chunk.uncompressed_size} != its {len(chunk.data)} bytes")
    try:  # (breakup_chunk decompresses within reading.chunk_limit(): a damaged size allocates nothing)
        return breakup_chunk(chunk, validate_crc=True)
    except Exception as e:  # damaged bytes make the parsers and decompressors raise anything
        raise ValueError(_reason(e)) from None


def _reason(e: BaseException) -> str:
    text = str(e)
    return f"{type(e).__name__}: {text}" if text else type(e).__name__


def _plausible_chunk_header(buf: Any, at: int) -> bool:
    """Do the fixed fields of a chunk starting at `at` agree with each other and with the file size?"""
    n = len(buf)
    if at + FRAME + CHUNK_FIXED > n:
        return False
    (length,) = struct.unpack_from("<Q", buf, at + 1)
    body = at + FRAME
    if length < CHUNK_FIXED or body + length > n:
        return False
    (name_len,) = struct.unpack_from("<I", buf, body + 28)
    if name_len > 4 or body + 32 + name_len + 8 > n:
        return False
    if bytes(buf[body + 32 : body + 32 + name_len]) not in (b"", b"zstd", b"lz4"):
        return False
    (records_len,) = struct.unpack_from("<Q", buf, body + 32 + name_len)
    return records_len == length - CHUNK_FIXED - name_len


def next_intact_chunk(buf: Any, start: int) -> Piece | None:
    """The first chunk at or after `start` that frames, decompresses, matches its CRC and parses."""
    n = len(buf)
    at = start
    chunk_byte = bytes([Opcode.CHUNK])
    while True:
        at = buf.find(chunk_byte, at, n)
        if at < 0:
            return None
        if _plausible_chunk_header(buf, at):
            (length,) = struct.unpack_from("<Q", buf, at + 1)
            end = at + FRAME + length
            try:
                chunk = parse_record(Opcode.CHUNK, buf[at + FRAME : end])
                inner = open_chunk(chunk)  # type: ignore[arg-type]
            except Exception:  # not a chunk after all: a byte that happened to be 0x06
                pass
            else:
                return Piece(at, end, Opcode.CHUNK, chunk, inner)
        at += 1


def _footer_at_end(buf: Any, after: int) -> Piece | None:
    """The footer of a finished file (footer + magic are its last 37 bytes), if it lies after `after`."""
    at = len(buf) - FRAME - 20 - len(MAGIC)
    if at <= after or buf[at] != Opcode.FOOTER or bytes(buf[-len(MAGIC) :]) != MAGIC:
        return None
    try:
        return Piece(at, at + FRAME + 20, Opcode.FOOTER, parse_record(Opcode.FOOTER, buf[at + FRAME : at + FRAME + 20]))
    except Exception:  # damaged bytes make the parsers raise anything
        return None


def _resync(buf: Any, bad: int) -> Piece | None:
    """Where reading can go on after a bad record at `bad`: the next intact chunk, else the footer."""
    return next_intact_chunk(buf, bad + 1) or _footer_at_end(buf, bad)


def walk(buf: Any) -> Iterator[Piece]:
    """Every record of an MCAP file's bytes (bytes, mmap) in file order, and the stretches skipped.

    Stops after the footer, or at the end of the bytes. A stretch that cannot be read is one Piece
    with a `problem` (and, for a chunk that framed but failed its CRC, the chunk's header fields in
    `record`); it ends where reading goes on: at the next intact chunk if one starts inside the bad
    record (its length was what got damaged), else after the bad record when it framed, else at the
    next intact chunk or the footer.
    """
    n = len(buf)
    if bytes(buf[: len(MAGIC)]) == MAGIC:
        pos = len(MAGIC)
    else:
        found = _resync(buf, -1)
        yield Piece(0, found.offset if found else n, problem="no MCAP magic at the start")
        if found is None:
            return
        pos = found.offset
    while pos < n:
        framed_end, opcode, record = 0, 0, None
        if n - pos < FRAME:
            problem = f"{n - pos} stray bytes (a torn record)"
        else:
            opcode = buf[pos]
            (length,) = struct.unpack_from("<Q", buf, pos + 1)
            end = pos + FRAME + length
            if end > n:
                problem = f"record (opcode 0x{opcode:02x}) of {length} bytes runs past the end of the file"
            elif opcode == 0 or (Opcode.DATA_END < opcode < 0x80):
                problem = f"unknown record opcode 0x{opcode:02x}"
            else:
                framed_end = end
                try:
                    record = parse_record(opcode, buf[pos + FRAME : end])
                    inner = open_chunk(record) if isinstance(record, Chunk) else None
                except Exception as e:  # damaged bytes make the parsers raise anything
                    kind = "chunk" if opcode == Opcode.CHUNK else f"record (opcode 0x{opcode:02x})"
                    problem = f"{kind} unreadable: {e if isinstance(e, ValueError) else _reason(e)}"
                else:
                    yield Piece(pos, end, opcode, record, inner)
                    if isinstance(record, Footer):
                        return
                    pos = end
                    continue
        found = _resync(buf, pos)
        if framed_end and (found is None or found.offset >= framed_end):
            yield Piece(pos, framed_end, opcode, record if isinstance(record, Chunk) else None, problem=problem)
            pos = framed_end
            continue
        yield Piece(pos, found.offset if found else n, opcode, problem=problem)
        if found is None:
            return
        yield found
        if isinstance(found.record, Footer):
            return
        pos = found.end


def map_file(path: Path) -> Any:
    """The file's bytes, memory-mapped (b'' for an empty file); LogError naming it when unreadable."""
    try:
        with open(path, "rb") as f:
            if f.seek(0, 2) == 0:
                return b""
            return mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except OSError as e:
        raise LogError(f"cannot read '{path}': {e.strerror or e}") from None


def data_section_crc(buf: Any, data_end_offset: int) -> int:
    """CRC32 of every byte before the DataEnd record (what DataEnd.data_section_crc holds)."""
    return zlib.crc32(buf[:data_end_offset])


def summary_crc(buf: Any, summary_start: int, footer_offset: int) -> int:
    """CRC32 from the summary's start (or the footer's, without a summary) through summary_offset_start."""
    start = summary_start or footer_offset
    return zlib.crc32(buf[start : footer_offset + FRAME + 16])
