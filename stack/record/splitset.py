"""Split sets: the files one recording wrote, read as one log (pure: no middleware).

A recorder that starts on an output path another instance of the same recording already wrote (the
launcher restarted it after a crash) never overwrites it: it continues into the next free numbered
file, `run.mcap` → `run_001.mcap`, `run_002.mcap`, ... Size and duration splits number their files
the same way (`run_000.mcap`, ...). Every file carries a `bushwhack.split` metadata record, written
before any message so it survives a SIGKILL: the set id (launch id + recorder node id, or a fresh id
for a standalone recorder), the member index, the file it continues and why it was opened.

Given the path of the first file (or the base name when only numbered files exist), `members()`
lists the set in order: numbered files next to it with the same set id; files of other recordings
that happen to share the name are left out.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from mcap.records import Channel, Chunk, Message, Metadata, Schema

from stack.record.reading import StreamReader

SPLIT_METADATA = "bushwhack.split"
_NUMBERED = re.compile(r"^(?P<stem>.+)_(?P<index>\d{3,})$")


def new_set_id(launch_id: str = "", node: str = "") -> str:
    """The id every member of one recording carries: stable across restarts within one launch."""
    return f"{launch_id}/{node}" if launch_id else uuid.uuid4().hex


def numbered_path(base: Path, index: int) -> Path:
    """logs/run.mcap, 3 → logs/run_003.mcap"""
    return base.with_name(f"{base.stem}_{index:03d}{base.suffix or '.mcap'}")


def numbered_files(base: Path) -> list[tuple[int, Path]]:
    """(index, path) of every `<stem>_NNN<suffix>` file beside `base`, by index."""
    base = Path(base)
    suffix = base.suffix or ".mcap"
    out = []
    if base.parent.is_dir():
        for p in base.parent.iterdir():
            m = _NUMBERED.match(p.stem) if p.suffix == suffix else None
            if m and m["stem"] == base.stem:
                out.append((int(m["index"]), p))
    return sorted(out)


def read_split_info(path: Path) -> dict[str, str] | None:
    """The `bushwhack.split` record of a file (read from the start, so a torn file has it too)."""
    try:
        with open(path, "rb") as f:
            reader = StreamReader(f, skip_magic=False, emit_chunks=True)
            for n, record in enumerate(reader.records):
                if isinstance(record, Metadata) and record.name == SPLIT_METADATA:
                    return dict(record.metadata)
                if isinstance(record, (Chunk, Message, Schema, Channel)) or n > 16:
                    return None  # the recorder writes its metadata before any data
    except Exception:  # not MCAP, unreadable, torn at the very start: not a member
        return None
    return None


def file_summary(path: Path) -> Any:
    """The MCAP summary of one file, or None when it has none (a recorder killed while writing it)."""
    from stack.record.reading import make_reader

    try:
        with open(path, "rb") as f:
            return make_reader(f).get_summary()
    except Exception:  # torn: no footer to find the summary from
        return None


def first_member(path: Path) -> Path:
    """The file a set named `path` starts with: `path` itself, or its lowest numbered file."""
    path = Path(path)
    if path.exists():
        return path
    numbered = numbered_files(path)
    return numbered[0][1] if numbered else path


def base_of(path: Path) -> Path:
    """run_002.mcap → run.mcap; run.mcap → run.mcap"""
    path = Path(path)
    m = _NUMBERED.match(path.stem)
    return path.with_name(m["stem"] + path.suffix) if m else path


def members(path: str | Path) -> list[Path]:
    """The files of the set `path` names, in recording order (just [path] for a plain file)."""
    first = first_member(Path(path))
    info = read_split_info(first) if first.exists() else None
    if info is None or not info.get("set_id"):
        return [first]
    set_id = info["set_id"]
    out = [first]
    for _, p in numbered_files(base_of(first)):
        if p != first and (read_split_info(p) or {}).get("set_id") == set_id:
            out.append(p)
    return sorted(out, key=lambda p: int((read_split_info(p) or {}).get("index", "0") or 0))


def continuation(base: Path, set_id: str) -> tuple[int, Path | None]:
    """Where a recorder of set `set_id` writing to `base` starts: (0, None) for a fresh recording,
    else (index of the next member, the last file of the set so far)."""
    existing = [p for p in [Path(base), *(p for _, p in numbered_files(base))] if p.exists()]
    ours = [p for p in existing if (read_split_info(p) or {}).get("set_id") == set_id]
    if not ours:
        return 0, None
    last = max(ours, key=lambda p: int((read_split_info(p) or {}).get("index", "0") or 0))
    return int((read_split_info(last) or {}).get("index", "0") or 0) + 1, last


def next_free_index(base: Path, start: int) -> int:
    """The lowest index >= start whose numbered file does not exist (a continuation never overwrites)."""
    taken = {i for i, _ in numbered_files(base)}
    while start in taken:
        start += 1
    return start


def split_record(set_id: str, index: int, previous: Path | None, reason: str) -> dict[str, str]:
    return {"set_id": set_id, "index": str(index), "continues": previous.name if previous else "", "reason": reason}


def set_summary(path: str | Path) -> list[dict[str, Any]]:
    """Per member: file, index, what it continues and why it was opened (for `log info`)."""
    rows = []
    for p in members(path):
        info = read_split_info(p) or {}
        rows.append(
            {
                "file": str(p),
                "index": int(info.get("index", "0") or 0),
                "continues": info.get("continues", ""),
                "reason": info.get("reason", ""),
                "size_bytes": p.stat().st_size if p.exists() else 0,
            }
        )
    return rows


def iter_set_messages(
    path: str | Path,
    topics: Any = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    damaged: list[str] | None = None,
) -> Iterator[tuple]:
    """(schema, channel, message) of every member in turn, each in log-time order. A member a crash
    left without a summary is read record by record up to its tear (reported in `damaged`); a plain
    file goes through the per-file reader unchanged."""
    from stack.record.reading import iter_messages

    files = members(path)
    if len(files) == 1:
        yield from iter_messages(files[0], topics, start_ns, end_ns)
        return
    for member in files:
        if file_summary(member) is not None:
            yield from iter_messages(member, topics, start_ns, end_ns)
            continue
        for schema, channel, message in _read_to_tear(member, damaged):
            if (
                (topics is None or topics(channel.topic))
                and (start_ns is None or message.log_time >= start_ns)
                and (end_ns is None or message.log_time < end_ns)
            ):
                yield schema, channel, message


def _read_to_tear(path: Path, damaged: list[str] | None) -> Iterator[tuple]:
    """Messages of a file without summary, chunk by chunk in file order, until the first bad record."""
    import struct
    import zlib

    from mcap.exceptions import McapError

    from stack.record.reading import breakup_chunk

    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}

    def records() -> Iterator[Any]:
        with open(path, "rb") as f:
            for record in StreamReader(f, emit_chunks=True, record_size_limit=1 << 31).records:
                if isinstance(record, Chunk):
                    batch = breakup_chunk(record, validate_crc=True)
                    yield from sorted(batch, key=lambda r: r.log_time if isinstance(r, Message) else -1)
                else:
                    yield record

    try:
        for record in records():
            if isinstance(record, Schema):
                schemas[record.id] = record
            elif isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Message) and record.channel_id in channels:
                channel = channels[record.channel_id]
                yield schemas.get(channel.schema_id), channel, record
    except (McapError, EOFError, ValueError, struct.error, zlib.error, RuntimeError, MemoryError) as e:
        if damaged is not None:
            damaged.append(f"'{path}' torn ({type(e).__name__}); read up to the tear")


def recover_set(path: str | Path, output: str | Path | None = None) -> dict[str, Any]:
    """`log recover` of a split set: salvage every member (recover.py, file by file) and join them,
    in order, into one valid file (default <base>.recovered.mcap). Returns the per-member reports."""
    import tempfile

    from mcap.writer import CompressionType, Writer

    from stack.record.reading import LogError, make_reader
    from stack.record.recover import default_output, recover

    files = members(path)
    output = Path(output) if output else default_output(base_of(files[0]))
    if any(output.resolve() == f.resolve() for f in files):
        raise LogError(f"recover: output '{output}' must differ from the set's files")
    reports = []
    try:
        out = open(output, "wb")  # noqa: SIM115
    except OSError as e:
        raise LogError(f"cannot write '{output}': {e.strerror or e}") from None
    with out, tempfile.TemporaryDirectory() as tmp:
        writer = Writer(out, compression=CompressionType.ZSTD)
        writer.start(profile="", library="bushwhack-recover")
        schemas: dict[tuple[str, bytes], int] = {}
        for n, member in enumerate(files):
            part = Path(tmp) / f"{n}.mcap"
            report = recover(member, part)
            reports.append(report.as_dict())
            with open(part, "rb") as f:
                reader = make_reader(f)
                for record in reader.iter_metadata():
                    writer.add_metadata(record.name, dict(record.metadata))
                channels: dict[int, int] = {}
                for schema, channel, message in reader.iter_messages(log_time_order=True):
                    if channel.id not in channels:
                        sid = 0
                        if schema is not None:
                            ident = (schema.name, schema.data)
                            if ident not in schemas:
                                schemas[ident] = writer.register_schema(schema.name, schema.encoding, schema.data)
                            sid = schemas[ident]
                        channels[channel.id] = writer.register_channel(
                            channel.topic, channel.message_encoding, sid, dict(channel.metadata)
                        )
                    writer.add_message(
                        channels[channel.id], message.log_time, message.data, message.publish_time, message.sequence
                    )
        writer.finish()
    return {
        "source": str(path),
        "output": str(output),
        "members": reports,
        "messages": sum(r["messages"] for r in reports),
        "complete": all(r["complete"] for r in reports),
    }
