"""`bushwhack log info`: what is in a log — duration, topics, types, counts, rates, gaps, lost messages.

Loss is counted from the recorded sequence numbers, per topic and publisher: a publisher numbers its
messages 1, 2, 3, ... on each key, so a hole between the first and the last number it was heard with
is a message that never reached the recorder.
"""

from __future__ import annotations

import os
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stack.record.reading import bushwhack_metadata, open_log, read_summary, type_name
from stack.record.splitset import file_summary, iter_set_messages, members, set_summary
from stack.record.writer import SEQ_MOD


@dataclass
class _PublisherSeqs:
    count: int = 0
    first: int | None = None
    last: int = 0
    distinct: set = field(default_factory=set)
    base: int = 0  # added to unwrap the 32-bit MCAP sequence
    previous: int = 0

    def add(self, seq: int) -> None:
        if self.count and seq < self.previous and self.previous - seq > SEQ_MOD // 2:
            self.base += SEQ_MOD
        self.previous = seq
        full = self.base + seq
        self.count += 1
        self.first = full if self.first is None else min(self.first, full)
        self.last = max(self.last, full)
        self.distinct.add(full)

    @property
    def lost(self) -> int:
        return 0 if self.first is None else (self.last - self.first + 1) - len(self.distinct)


@dataclass
class _TopicStats:
    type: str = ""
    encoding: str = ""
    count: int = 0
    bytes: int = 0
    first_ns: int = 0
    last_ns: int = 0
    max_gap_ns: int = 0
    max_gap_at_ns: int = 0
    stamp_regressions: int = 0
    last_stamp: int = 0
    min_stamp: int | None = None  # the messages' own stamps (sim time in a lockstep log), 0 = none
    max_stamp: int = 0
    stamped: int = 0
    publishers: dict[str, _PublisherSeqs] = field(default_factory=lambda: defaultdict(_PublisherSeqs))


def summarise(path: str | Path) -> dict[str, Any]:
    """Everything `log info` prints, as a JSON-ready dict; a split set (splitset.py) counts as one log."""
    topics: dict[str, _TopicStats] = defaultdict(_TopicStats)
    start = end = None
    total = 0
    damaged: list[str] = []
    files = members(path)
    for schema, channel, message in iter_set_messages(path, damaged=damaged):
        t = topics[channel.topic]
        if not t.count:
            t.type, t.encoding, t.first_ns = type_name(schema, channel), channel.message_encoding, message.log_time
        else:
            gap = message.log_time - t.last_ns
            if gap > t.max_gap_ns:
                t.max_gap_ns, t.max_gap_at_ns = gap, t.last_ns
            if message.publish_time < t.last_stamp:
                t.stamp_regressions += 1
        t.count += 1
        t.bytes += len(message.data)
        t.last_ns = message.log_time
        t.last_stamp = message.publish_time
        if message.publish_time > 0:
            t.stamped += 1
            t.min_stamp = message.publish_time if t.min_stamp is None else min(t.min_stamp, message.publish_time)
            t.max_stamp = max(t.max_stamp, message.publish_time)
        pid = channel.metadata.get("publisher_id")
        if pid is not None and message.sequence:
            t.publishers[pid].add(message.sequence)
        start = message.log_time if start is None else min(start, message.log_time)
        end = message.log_time if end is None else max(end, message.log_time)
        total += 1
    with open_log(files[0]) as reader:
        meta = bushwhack_metadata(reader)
        summaries = [read_summary(reader, files[0])] if len(files) == 1 else None
    summaries = summaries or [file_summary(member) for member in files]
    summary = summaries[-1]
    start = start or 0
    duration = ((end or 0) - start) * 1e-9
    rows = []
    for topic, t in sorted(topics.items()):
        span = (t.last_ns - t.first_ns) * 1e-9
        receipt_rate = (t.count - 1) / span if span > 0 else 0.0
        # The rate on the log's own clock: the messages' stamps (sim time in a lockstep log), which the
        # recorder's receipt times only follow at a distance (bursts, a faster-than-realtime run); topics
        # without stamps fall back to receipt time.
        stamp_span = (t.max_stamp - (t.min_stamp or 0)) * 1e-9
        stamp_rate = (t.stamped - 1) / stamp_span if t.stamped > 1 and stamp_span > 0 else None
        pubs: list[dict[str, Any]] = [
            {"publisher_id": pid, "count": s.count, "first_seq": s.first, "last_seq": s.last, "lost": s.lost}
            for pid, s in sorted(t.publishers.items())
        ]
        rows.append(
            {
                "topic": topic,
                "type": t.type,
                "message_encoding": t.encoding,
                "count": t.count,
                "bytes": t.bytes,
                "rate_hz": stamp_rate if stamp_rate is not None else receipt_rate,
                "rate_clock": "stamps" if stamp_rate is not None else "receipt",
                "receipt_rate_hz": receipt_rate,
                "first_s": (t.first_ns - start) * 1e-9,
                "last_s": (t.last_ns - start) * 1e-9,
                "max_gap_s": t.max_gap_ns * 1e-9,
                "max_gap_at_s": (t.max_gap_at_ns - start) * 1e-9 if t.max_gap_ns else 0,
                "stamp_regressions": t.stamp_regressions,
                "lost": sum(p["lost"] for p in pubs),
                "publishers": pubs,
            }
        )
    return {
        "file": str(path),
        "size_bytes": sum(os.path.getsize(m) for m in files),
        "has_summary": all(s is not None for s in summaries),
        "chunks": sum(_chunk_count(s) or 0 for s in summaries if s) if summary else None,
        "split_set": set_summary(path) if len(files) > 1 else [],
        "damaged": damaged,
        "start_ns": start,
        "end_ns": end or 0,
        "duration_s": duration,
        "messages": total,
        "lost": sum(r["lost"] for r in rows),
        "topics": rows,
        "metadata": meta,
    }


def _chunk_count(summary: Any) -> int | None:
    """From the statistics, else the chunk index; None when the summary says neither."""
    if summary is None:
        return None
    if summary.statistics is not None:
        return summary.statistics.chunk_count
    return len(summary.chunk_indexes) if summary.chunk_indexes else None


def format_info(info: dict[str, Any]) -> str:
    """The human-readable table."""
    meta = info["metadata"]
    lines = [
        f"file:      {info['file']} ({info['size_bytes'] / 1e6:.1f} MB, "
        f"{info['chunks'] if info['chunks'] is not None else '?'} chunks"
        f"{'' if info['has_summary'] else ', no summary: read end to end; log recover writes an indexed copy'})",
        f"duration:  {info['duration_s']:.3f} s, {info['messages']} messages, {info['lost']} lost",
    ]
    if meta:
        lines.append(
            f"recorded:  robot {meta.get('robot', '?')}, git {meta.get('git_revision', '')[:12] or '?'}"
            f"{' (dirty)' if meta.get('git_dirty') == 'true' else ''}, launch "
            f"{meta.get('launch_file') or '-'}, seeds {meta.get('seeds') or '-'}"
        )
    for m in info.get("split_set", []):
        lines.append(
            f"member:    {m['file']} ({m['size_bytes'] / 1e6:.1f} MB, {m['reason'] or '?'}"
            f"{', continues ' + m['continues'] if m['continues'] else ''})"
        )
    lines += [f"damaged:   {d}" for d in info.get("damaged", [])]
    width = max([len(r["topic"]) for r in info["topics"]] + [5])
    tw = max([len(r["type"]) for r in info["topics"]] + [4])
    lines.append("")
    lines.append(
        f"{'topic':<{width}}  {'type':<{tw}}  {'count':>7}  {'rate Hz':>8}  {'MB':>7}  "
        f"{'max gap s':>9}  {'lost':>5}  pubs"
    )
    for r in info["topics"]:
        lines.append(
            f"{r['topic']:<{width}}  {r['type']:<{tw}}  {r['count']:>7}  {r['rate_hz']:>7.1f}"
            f"{'r' if r.get('rate_clock') == 'receipt' else ' '}  "
            f"{r['bytes'] / 1e6:>7.2f}  {r['max_gap_s']:>9.3f}  {r['lost']:>5}  {len(r['publishers'])}"
        )
    if any(r.get("rate_clock") == "receipt" for r in info["topics"]):
        lines.append("rates from the messages' stamps; r: from receipt time (a topic without stamps)")
    return "\n".join(lines)
