"""Compare two logs topic by topic (the counterfactual's report): counts, identical messages, field means.

Topics are matched by path (the namespace is ignored, so a replay remapped into another namespace
lines up with the original). Messages are compared in order, ignoring stamp-like fields; numeric
fields are summarised by their means (foxglove.Grid: the mean of each layer over known cells).
"""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.message import Message

from stack.msgs.grid import msg_to_grid
from stack.record.patterns import TopicFilter, topic_path
from stack.record.reading import decode, iter_messages

IGNORED = {"timestamp", "stamp_ns", "stamp", "published", "uptime_s", "pid", "compute_s", "file", "line"}


def _scalars(msg: Message) -> dict[str, float]:
    if msg.DESCRIPTOR.full_name == "foxglove.Grid":
        try:
            fields, _, _ = msg_to_grid(msg)
        except ValueError:
            return {}
        out = {}
        for name, a in fields.items():
            a = a.astype(float)
            known = a[a >= 0] if name == "label" else a[np.isfinite(a)]
            out[f"mean({name})"] = float(known.mean()) if known.size else float("nan")
        return out
    out = {}
    for fd, value in msg.ListFields():
        if fd.name in IGNORED or getattr(fd, "is_repeated", False):
            continue
        if isinstance(value, (bool, int, float)):
            out[fd.name] = float(value)
    return out


def _canonical(msg: Message | None, data: bytes) -> bytes:
    if msg is None:
        return data
    copy = type(msg)()
    copy.CopyFrom(msg)
    for name in IGNORED:
        if name in copy.DESCRIPTOR.fields_by_name:
            copy.ClearField(name)
    return copy.SerializeToString(deterministic=True)


def _load(path: str | Path, keep: TopicFilter) -> dict[str, dict[str, Any]]:
    topics: dict[str, dict[str, Any]] = defaultdict(lambda: {"type": "", "messages": [], "scalars": defaultdict(list)})
    for schema, channel, message in iter_messages(path, keep):
        t = topics[topic_path(channel.topic)]
        msg = decode(schema, message)
        t["type"] = schema.name if schema else channel.message_encoding
        t["messages"].append(_canonical(msg, message.data))
        if msg is not None:
            for k, v in _scalars(msg).items():
                t["scalars"][k].append(v)
    return topics


def compare(original: str | Path, new: str | Path, include: list[str] | None = None,
            exclude: list[str] | None = None) -> dict[str, Any]:
    keep = TopicFilter(include or [], (exclude or []) + ["*/status", "*/ack", "recorder/*", "player/*"])
    a, b = _load(original, keep), _load(new, keep)
    rows = []
    for topic in sorted(set(a) | set(b)):
        ta, tb = a.get(topic), b.get(topic)
        ma, mb = (ta["messages"] if ta else []), (tb["messages"] if tb else [])
        same = sum(x == y for x, y in zip(ma, mb))
        fields = {}
        for k in sorted(set(ta["scalars"] if ta else {}) | set(tb["scalars"] if tb else {})):
            va = np.nanmean(ta["scalars"][k]) if ta and ta["scalars"].get(k) else float("nan")
            vb = np.nanmean(tb["scalars"][k]) if tb and tb["scalars"].get(k) else float("nan")
            fields[k] = {"original": float(va), "new": float(vb), "delta": float(vb - va)}
        rows.append({"topic": topic, "type": (ta or tb)["type"], "original": len(ma), "new": len(mb),
                     "identical": same, "fields": fields})
    return {"original": str(original), "new": str(new), "topics": rows}


def format_compare(report: dict[str, Any]) -> str:
    lines = [f"original: {report['original']}", f"new:      {report['new']}", ""]
    width = max([len(r["topic"]) for r in report["topics"]] + [5])
    lines.append(f"{'topic':<{width}}  {'original':>8}  {'new':>8}  {'identical':>9}  field means (original → new)")
    for r in report["topics"]:
        fields = ", ".join(f"{k} {v['original']:.4g}→{v['new']:.4g}" for k, v in list(r["fields"].items())[:4])
        lines.append(f"{r['topic']:<{width}}  {r['original']:>8}  {r['new']:>8}  {r['identical']:>9}  {fields}")
    return "\n".join(lines)
