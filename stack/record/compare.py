"""Compare two logs topic by topic (the counterfactual's report): counts, identical messages, field
summaries, and differences over matched stamps.

Topics are matched by path (the namespace is ignored, so a replay remapped into another namespace
lines up with the original). Messages are compared in order, ignoring stamp-like fields. Every scalar
field counts with its value, also when it is at its protobuf default (0, false, ""): a stopped
controller's wheel commands average 0, not "missing". Numbers are summarised by their means,
strings and enums by their most frequent value (foxglove.Grid: the mean of each layer over known
cells). Messages of the two logs with the same stamp (publish_time) are paired, and the mean
absolute difference of each numeric field over those pairs says how far the outputs moved tick by tick.
A side with no messages on a topic has no summary (None), printed as "no messages".
"""

from __future__ import annotations

from collections import Counter, defaultdict
from pathlib import Path
from typing import Any

import numpy as np
from google.protobuf.descriptor import FieldDescriptor
from google.protobuf.message import Message

from stack.msgs.grid import msg_to_grid
from stack.record.patterns import TopicFilter, topic_path
from stack.record.reading import decode, iter_messages

IGNORED = {"timestamp", "stamp_ns", "stamp", "published", "uptime_s", "pid", "compute_s", "compute_ms", "file", "line"}
NUMERIC_TYPES = {
    FieldDescriptor.TYPE_DOUBLE,
    FieldDescriptor.TYPE_FLOAT,
    FieldDescriptor.TYPE_INT32,
    FieldDescriptor.TYPE_INT64,
    FieldDescriptor.TYPE_UINT32,
    FieldDescriptor.TYPE_UINT64,
    FieldDescriptor.TYPE_SINT32,
    FieldDescriptor.TYPE_SINT64,
    FieldDescriptor.TYPE_FIXED32,
    FieldDescriptor.TYPE_FIXED64,
    FieldDescriptor.TYPE_SFIXED32,
    FieldDescriptor.TYPE_SFIXED64,
    FieldDescriptor.TYPE_BOOL,
}
GRID_MEMORY_MB = 512.0  # the original's grids kept for cell-by-cell differences; beyond it, grids go unpaired
MAX_DEPTH = 3  # nested singular messages are flattened this deep (pose.position.x)


def _repeated(fd: FieldDescriptor) -> bool:
    repeated = getattr(fd, "is_repeated", None)  # protobuf ≥ 5.29; `label` before (and gone since 6.x)
    return bool(repeated) if repeated is not None else fd.label == FieldDescriptor.LABEL_REPEATED


def _flatten(msg: Message, prefix: str, numbers: dict[str, float], labels: dict[str, str], depth: int) -> None:
    """Every singular field by its dotted name, read with its value even when it is the default."""
    for fd in msg.DESCRIPTOR.fields:
        if fd.name in IGNORED or _repeated(fd):
            continue
        name = prefix + fd.name
        value = getattr(msg, fd.name)
        if fd.type == FieldDescriptor.TYPE_MESSAGE:
            if depth < MAX_DEPTH:
                _flatten(value, name + ".", numbers, labels, depth + 1)
        elif fd.type in NUMERIC_TYPES:
            numbers[name] = float(value)
        elif fd.type == FieldDescriptor.TYPE_ENUM:
            enum_value = fd.enum_type.values_by_number.get(value)
            labels[name] = enum_value.name if enum_value is not None else str(value)
        elif fd.type == FieldDescriptor.TYPE_STRING:
            labels[name] = value


def known_cells(name: str, layer: np.ndarray) -> np.ndarray:
    """Mask of the known cells of a grid layer: finite and not negative (the unknown marker)."""
    return np.isfinite(layer) & (layer >= 0)


def summarise_message(msg: Message) -> tuple[dict[str, float], dict[str, str]]:
    """(numeric fields, string/enum fields) of one message, in declaration order; a grid gives the
    mean of each layer over its known cells."""
    numbers: dict[str, float] = {}
    labels: dict[str, str] = {}
    if msg.DESCRIPTOR.full_name == "foxglove.Grid":
        try:
            fields, _, _ = msg_to_grid(msg)
        except ValueError:
            return numbers, labels
        for name, a in fields.items():
            known = a[known_cells(name, a)]
            numbers[f"mean({name})"] = float(known.mean()) if known.size else float("nan")
        return numbers, labels
    _flatten(msg, "", numbers, labels, 0)
    return numbers, labels


def _canonical(msg: Message | None, data: bytes) -> bytes:
    if msg is None:
        return data
    copy = type(msg)()
    copy.CopyFrom(msg)
    for name in IGNORED:
        if name in copy.DESCRIPTOR.fields_by_name:
            copy.ClearField(name)
    return copy.SerializeToString(deterministic=True)


class _Topic:
    """What one log says on one topic path."""

    def __init__(self) -> None:
        self.type = ""
        self.messages: list[bytes] = []
        self.numbers: dict[str, list[float]] = defaultdict(list)
        self.labels: dict[str, Counter] = defaultdict(Counter)
        self.by_stamp: dict[int, dict[str, float]] = {}  # the last message of each stamp, non-grid topics
        self.grids: dict[int, tuple] = {}  # original's grids by stamp: (origin, res, layers)
        self.grid_pairs = 0  # new's grids paired with an original one
        self.grid_diff: dict[str, list[float]] = defaultdict(lambda: [0.0, 0])  # layer → [Σ|Δ|, cells]


class _Budget:
    """Bytes of the original's grids kept in memory for cell-by-cell differences."""

    def __init__(self, limit: int):
        self.left = limit


def _pair_grid(
    t: _Topic, ref: _Topic | None, stamp: int, origin, resolution: float, fields: dict[str, np.ndarray]
) -> None:
    """Accumulate |new − original| over the cells known in both grids of one stamp (same geometry)."""
    if ref is None or stamp not in ref.grids:
        return
    r_origin, r_res, r_fields = ref.grids[stamp]
    if not (np.allclose(origin, r_origin) and np.isclose(resolution, r_res)):
        return
    paired = False
    for name, b in fields.items():
        a = r_fields.get(name)
        if a is None or a.shape != b.shape:
            continue
        b = b.astype(np.float32)
        both = known_cells(name, a) & known_cells(name, b)
        acc = t.grid_diff[f"mean({name})"]
        acc[0] += float(np.abs(b[both] - a[both]).sum())
        acc[1] += int(both.sum())
        paired = True
    t.grid_pairs += paired


def _load(
    path: str | Path, keep: TopicFilter, reference: dict[str, _Topic] | None = None, budget: _Budget | None = None
) -> dict[str, _Topic]:
    """One log's topics. The original (`budget` given) keeps its grids by stamp; the new one
    (`reference` = the original) pairs each grid with the original's of the same stamp."""
    topics: dict[str, _Topic] = defaultdict(_Topic)
    for schema, channel, message in iter_messages(path, keep):
        path_ = topic_path(channel.topic)
        t = topics[path_]
        msg = decode(schema, message)
        t.type = schema.name if schema else channel.message_encoding
        t.messages.append(_canonical(msg, message.data))
        if msg is None:
            continue
        numbers, labels = summarise_message(msg)
        for k, v in numbers.items():
            t.numbers[k].append(v)
        for k, label in labels.items():
            t.labels[k][label] += 1
        if msg.DESCRIPTOR.full_name != "foxglove.Grid":
            t.by_stamp[message.publish_time] = numbers
            continue
        try:
            fields, origin, resolution = msg_to_grid(msg)
        except ValueError:
            continue
        if reference is not None:
            _pair_grid(t, reference.get(path_), message.publish_time, origin, resolution, fields)
        elif budget is not None:
            layers = {name: a.astype(np.float32) for name, a in fields.items()}
            size = sum(a.nbytes for a in layers.values())
            if size <= budget.left:
                budget.left -= size
                t.grids[message.publish_time] = (origin, resolution, layers)
    return topics


def _mean(values: list[float] | None) -> float | None:
    """Mean over finite values; None when there are none (JSON has no NaN)."""
    if not values:
        return None
    a = np.asarray(values, dtype=float)
    a = a[np.isfinite(a)]
    return float(a.mean()) if a.size else None


def _mode(counts: Counter | None) -> dict[str, Any] | None:
    if not counts:
        return None
    value, n = counts.most_common(1)[0]
    return {"value": value, "share": n / sum(counts.values())}


def _matched_differences(ta: _Topic, tb: _Topic) -> tuple[int, dict[str, float]]:
    """Pairs by stamp; mean |new − original| of each numeric field over the pairs (vectorised per
    field); for grids, of each layer over the cells known in both maps of a stamp."""
    if tb.grid_pairs:
        return tb.grid_pairs, {k: s / n for k, (s, n) in tb.grid_diff.items() if n}
    stamps = sorted(set(ta.by_stamp) & set(tb.by_stamp))
    if not stamps:
        return 0, {}
    shared = set.intersection(*(set(ta.by_stamp[s]) & set(tb.by_stamp[s]) for s in stamps))
    names = [k for k in ta.by_stamp[stamps[0]] if k in shared]
    out = {}
    for name in names:
        a = np.array([ta.by_stamp[s][name] for s in stamps])
        b = np.array([tb.by_stamp[s][name] for s in stamps])
        both = np.isfinite(a) & np.isfinite(b)
        if both.any():
            out[name] = float(np.abs(b[both] - a[both]).mean())
    return len(stamps), out


def compare(
    original: str | Path,
    new: str | Path,
    include: list[str] | None = None,
    exclude: list[str] | None = None,
    grid_memory_mb: float = GRID_MEMORY_MB,
) -> dict[str, Any]:
    keep = TopicFilter(
        include or [], (exclude or []) + ["*/status", "*/ack", "*/node_event", "recorder/*", "player/*"]
    )  # live-graph state, pids: not outputs
    a = _load(original, keep, budget=_Budget(int(grid_memory_mb * 1e6)))
    b = _load(new, keep, reference=a)
    empty = _Topic()
    rows = []
    for topic in sorted(set(a) | set(b)):
        ta, tb = a.get(topic, empty), b.get(topic, empty)
        same = sum(x == y for x, y in zip(ta.messages, tb.messages))
        fields = {}
        for k in dict.fromkeys([*ta.numbers, *tb.numbers]):  # declaration order
            va, vb = _mean(ta.numbers.get(k)), _mean(tb.numbers.get(k))
            fields[k] = {"original": va, "new": vb, "delta": None if va is None or vb is None else vb - va}
        labels = {
            k: {"original": _mode(ta.labels.get(k)), "new": _mode(tb.labels.get(k))}
            for k in dict.fromkeys([*ta.labels, *tb.labels])
        }
        matched, abs_diff = _matched_differences(ta, tb)
        rows.append(
            {
                "topic": topic,
                "type": ta.type or tb.type,
                "original": len(ta.messages),
                "new": len(tb.messages),
                "identical": same,
                "fields": fields,
                "labels": labels,
                "matched": matched,
                "mean_abs_diff": abs_diff,
            }
        )
    return {"original": str(original), "new": str(new), "topics": rows}


def _number(value: float | None, side_count: int) -> str:
    if side_count == 0:
        return "no messages"
    return "n/a" if value is None else f"{value:.4g}"


def _label(mode: dict[str, Any] | None, side_count: int) -> str:
    if side_count == 0 or mode is None:
        return "no messages"
    shown = str(mode["value"]) or '""'
    shown = shown if len(shown) <= 28 else shown[:27] + "…"
    return f"{shown} {mode['share']:.0%}"


def describe_row(row: dict[str, Any], max_fields: int = 4) -> str:
    """One topic's differences in a line: |Δ| over matched stamps first, then means and frequent values."""
    na, nb = row["original"], row["new"]
    if na == 0 and nb == 0:
        return "no messages"
    parts = []
    diffs = row.get("mean_abs_diff", {})
    for k, v in list(row["fields"].items())[:max_fields]:
        text = f"{k} {_number(v['original'], na)}→{_number(v['new'], nb)}"
        if k in diffs:
            text += f" (|Δ| {diffs[k]:.3g})"
        parts.append(text)
    for k, v in list(row.get("labels", {}).items())[: max(1, max_fields - len(parts))]:
        parts.append(f"{k} {_label(v['original'], na)}→{_label(v['new'], nb)}")
    if not parts:
        side = "original" if na == 0 else "new" if nb == 0 else ""
        return f"no messages in {side}" if side else ""
    return ", ".join(parts)


def format_compare(report: dict[str, Any]) -> str:
    lines = [f"original: {report['original']}", f"new:      {report['new']}", ""]
    width = max([len(r["topic"]) for r in report["topics"]] + [5])
    lines.append(
        f"{'topic':<{width}}  {'original':>8}  {'new':>8}  {'identical':>9}  {'matched':>7}  "
        "fields: original → new (mean |Δ| over matched stamps)"
    )
    for r in report["topics"]:
        lines.append(
            f"{r['topic']:<{width}}  {r['original']:>8}  {r['new']:>8}  {r['identical']:>9}  "
            f"{r['matched']:>7}  {describe_row(r)}"
        )
    return "\n".join(lines)
