"""`bushwhack log info --verify`: read every byte of a log and check it against its own CRCs.

Every chunk is decompressed and checked against its uncompressed CRC, the data section against the
DataEnd record's CRC and the summary against the footer's; what cannot be read is reported with its
byte range and reason. The indexed read that `log info` and `replay` use only opens the chunks
it needs, so damage in a chunk nobody asked for, or in the bytes between chunks, shows only here.
"""

from __future__ import annotations

import mmap
from pathlib import Path
from typing import Any

from mcap.records import Chunk, DataEnd, Footer, Message

from stack.record.scan import data_section_crc, map_file, summary_crc, walk


def verify(path: str | Path) -> dict[str, Any]:
    """Problems found (empty = every CRC matched and every byte was read), with counts of what was read."""
    path = Path(path)
    buf = map_file(path)
    report: dict[str, Any] = {
        "file": str(path),
        "size_bytes": len(buf),
        "chunks": 0,
        "messages": 0,
        "data_crc": "absent",
        "summary_crc": "absent",
        "footer": False,
        "bad_chunks": [],
        "problems": [],
    }
    try:
        for piece in walk(buf):
            if piece.problem:
                entry = {"offset": piece.offset, "end": piece.end, "reason": piece.problem}
                if isinstance(piece.record, Chunk):
                    entry["log_time_ns"] = [piece.record.message_start_time, piece.record.message_end_time]
                if piece.problem.startswith("chunk"):
                    report["bad_chunks"].append(entry)
                report["problems"].append(entry)
            elif piece.inner is not None:
                report["chunks"] += 1
                report["messages"] += sum(isinstance(r, Message) for r in piece.inner)
            elif isinstance(piece.record, Message):
                report["messages"] += 1
            elif isinstance(piece.record, DataEnd):
                report["data_crc"] = _check(piece.record.data_section_crc, data_section_crc(buf, piece.offset))
            elif isinstance(piece.record, Footer):
                report["footer"] = True
                report["summary_crc"] = _check(
                    piece.record.summary_crc, summary_crc(buf, piece.record.summary_start, piece.offset)
                )
    finally:
        if isinstance(buf, mmap.mmap):
            buf.close()
    for name, what in (("data_crc", "data section"), ("summary_crc", "summary")):
        if report[name] == "mismatch":
            report["problems"].append({"reason": f"{what} CRC does not match its bytes"})
    if not report["footer"]:
        report["problems"].append({"reason": "no footer: the file was not finished (recorder killed?)"})
    report["ok"] = not report["problems"]
    return report


def _check(expected: int, actual: int) -> str:
    if expected == 0:
        return "absent"  # the writer chose not to compute it (allowed by the format)
    return "ok" if expected == actual else "mismatch"


def format_verify(report: dict[str, Any]) -> str:
    lines = [
        f"verify:    {report['chunks']} chunks and {report['messages']} messages read; data CRC "
        f"{report['data_crc']}, summary CRC {report['summary_crc']}; "
        + ("OK" if report["ok"] else f"{len(report['problems'])} problems ({len(report['bad_chunks'])} bad chunks)")
    ]
    for p in report["problems"]:
        where = f"bytes {p['offset']}-{p['end']}: " if "offset" in p else ""
        span = ""
        if "log_time_ns" in p:
            span = f" [log time {p['log_time_ns'][0] * 1e-9:.3f}-{p['log_time_ns'][1] * 1e-9:.3f} s]"
        lines.append(f"  BAD {where}{p['reason']}{span}")
    return "\n".join(lines)
