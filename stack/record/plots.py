"""`bushwhack log plot`: true vs estimated trajectory over the semantic map, commanded vs realized speed."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np

from stack.msgs.grid import msg_to_grid
from stack.msgs.layers import LABEL_FIELD, class_names_of
from stack.record.patterns import topic_path
from stack.record.reading import LogError, bushwhack_metadata, decode, iter_messages, open_log

TRUE_POSE, EST_POSE, SPEED = "sim/ground_truth", "sim/odom", "sim/speed"
MAPS = ("sim/truth_map", "mapping/semantic_map")  # first found wins


def class_names(path: str | Path, maps: dict[str, Any]) -> list[str]:
    """Terrain class names, index = label: the log's metadata (what the launch ran with), else the
    `p_<class>` fields of the semantic map, in order."""
    try:
        with open_log(path) as reader:
            names = bushwhack_metadata(reader).get("class_names")
    except LogError:
        names = None
    if isinstance(names, list) and names and all(isinstance(n, str) for n in names):
        return names
    semantic = maps.get("mapping/semantic_map")
    if semantic is not None:
        return class_names_of([f.name for f in semantic.fields])
    return []


def collect(path: str | Path, robot: str | None = None) -> dict[str, Any]:
    """The series the plot needs, by topic path (any namespace unless `robot` is given)."""
    wanted = {TRUE_POSE, EST_POSE, SPEED, *MAPS}

    def pick(topic: str) -> bool:
        return topic_path(topic) in wanted and (robot is None or topic.startswith(f"bw/{robot}/"))

    poses: dict[str, list[tuple[float, float]]] = {TRUE_POSE: [], EST_POSE: []}
    speed: list[tuple[int, float, float]] = []
    maps: dict[str, Any] = {}
    for schema, channel, message in iter_messages(path, pick):
        name = topic_path(channel.topic)
        msg = decode(schema, message)
        if msg is None:
            continue
        if name in poses:
            poses[name].append((msg.pose.position.x, msg.pose.position.y))
        elif name == SPEED:
            speed.append((message.publish_time, msg.commanded_speed, msg.realized_speed))
        else:
            maps[name] = msg  # the last one: the most complete map
    grid = None
    for name in MAPS:
        if name in maps:
            try:
                fields, origin, res = msg_to_grid(maps[name])
            except ValueError:
                continue
            if LABEL_FIELD in fields:
                grid = {
                    "topic": name,
                    "label": fields[LABEL_FIELD],
                    "origin": origin,
                    "resolution": res,
                    "frame": maps[name].frame_id,
                }
                break
    return {
        "true": np.array(poses[TRUE_POSE]).reshape(-1, 2),
        "estimated": np.array(poses[EST_POSE]).reshape(-1, 2),
        "speed": np.array(speed, dtype=float).reshape(-1, 3),
        "map": grid,
        "classes": class_names(path, maps),
    }


def _draw_classes(ax, grid: dict[str, Any], names: list[str]) -> list[str]:
    """The label grid in one colour per class, with a legend naming each class present; returns
    the legend entries."""
    import matplotlib.pyplot as plt
    from matplotlib.colors import BoundaryNorm, ListedColormap
    from matplotlib.patches import Patch

    labels = np.asarray(grid["label"]).astype(int)
    top = max(int(labels.max()) + 1 if labels.size else 0, len(names), 1)
    palette: Any = cast(ListedColormap, plt.get_cmap("tab10")).colors
    colours = [palette[i % len(palette)] for i in range(top)]
    h, w = labels.shape
    ox, oy = grid["origin"]
    ext = [ox, ox + w * grid["resolution"], oy, oy + h * grid["resolution"]]
    ax.imshow(
        np.ma.masked_less(labels, 0),
        origin="lower",
        extent=ext,
        interpolation="nearest",
        alpha=0.6,
        cmap=ListedColormap(colours),
        norm=BoundaryNorm(np.arange(top + 1) - 0.5, top),
    )
    present = sorted(set(np.unique(labels[labels >= 0]).tolist()))
    entries = [names[i] if i < len(names) else f"class {i}" for i in present]
    handles = [Patch(facecolor=colours[i], alpha=0.6, label=entry) for i, entry in zip(present, entries)]
    if (labels < 0).any():
        handles.append(Patch(facecolor="white", edgecolor="0.6", label="unknown"))
    if handles:
        legend = ax.legend(
            handles=handles,
            loc="lower right",
            fontsize=8,
            framealpha=0.85,
            title=f"class ({grid['topic']}, {grid['frame'] or '?'})",
            title_fontsize=8,
        )
        ax.add_artist(legend)  # the trajectory legend comes on top of it, not instead of it
    return entries


def plot(path: str | Path, output: str | Path, robot: str | None = None) -> dict[str, Any]:
    """Write the PNG; returns what was drawn (counts per series)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    data = collect(path, robot)
    fig, (ax_map, ax_speed) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.3]})
    grid = data["map"]
    drawn_classes = _draw_classes(ax_map, grid, data["classes"]) if grid is not None else []
    for key, style, name in (
        ("true", "k-", "true (sim/ground_truth, world)"),
        ("estimated", "r--", "estimated (sim/odom, odom)"),
    ):
        xy = data[key]
        if len(xy):
            ax_map.plot(xy[:, 0], xy[:, 1], style, lw=1.5, label=name)
            ax_map.plot(xy[0, 0], xy[0, 1], style[0] + "o")
    ax_map.set(xlabel="x [m]", ylabel="y [m]", title="trajectory over the semantic map", aspect="equal")
    if len(data["true"]) or len(data["estimated"]):
        ax_map.legend(loc="upper left", fontsize=8)
    else:
        ax_map.text(0.5, 0.5, "no pose messages", ha="center", transform=ax_map.transAxes)
    sp = data["speed"]
    if len(sp):
        t = (sp[:, 0] - sp[0, 0]) * 1e-9
        ax_speed.plot(t, sp[:, 1], "b-", lw=1, label="commanded")
        ax_speed.plot(t, sp[:, 2], "g-", lw=1, label="realized")
        ax_speed.legend(loc="best")
    else:
        ax_speed.text(0.5, 0.5, "no sim/speed messages", ha="center", transform=ax_speed.transAxes)
    ax_speed.set(xlabel="time [s]", ylabel="speed [m/s]", title="commanded vs realized speed (sim/speed)")
    ax_speed.grid(alpha=0.3)
    fig.suptitle(Path(path).name)
    fig.tight_layout()
    fig.savefig(output, dpi=110)
    plt.close(fig)
    return {
        "output": str(output),
        "true_poses": len(data["true"]),
        "estimated_poses": len(data["estimated"]),
        "speed_samples": len(sp),
        "map": grid["topic"] if grid else None,
        "classes": drawn_classes,
    }
