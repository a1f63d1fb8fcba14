"""`bushwhack log plot`: the trajectory over the semantic map — the true pose, the pose the controller drove on,
wheel odometry, the goal disc, the bushes (rigid ones marked), detected stalls and recoveries — and commanded vs
realized speed."""

from __future__ import annotations

from pathlib import Path
from typing import Any, cast

import numpy as np

from stack.msgs.grid import msg_to_grid
from stack.msgs.layers import LABEL_FIELD, class_names_of
from stack.record.patterns import topic_path
from stack.record.reading import LogError, bushwhack_metadata, decode, iter_messages, open_log

TRUE_POSE, EST_POSE, SPEED = "sim/ground_truth", "sim/odom", "sim/speed"
FUSED_POSE, EST_STATE, CONTROL_STATE = "estimation/pose", "estimation/state", "control/state"
GOAL, SCENE = "mission/goal", "sim/scene"
MAPS = ("sim/truth_map", "mapping/semantic_map")  # first found wins
RECOVERING = "recovering"  # control/state while backing out of a stall (stack/control/interface.py)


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
    wanted = {TRUE_POSE, EST_POSE, FUSED_POSE, SPEED, EST_STATE, CONTROL_STATE, GOAL, SCENE, *MAPS}

    def pick(topic: str) -> bool:
        return topic_path(topic) in wanted and (robot is None or topic.startswith(f"bw/{robot}/"))

    poses: dict[str, list[tuple[float, float, float]]] = {TRUE_POSE: [], EST_POSE: [], FUSED_POSE: []}
    speed: list[tuple[int, float, float]] = []
    maps: dict[str, Any] = {}
    goals: dict[tuple[float, float], float] = {}
    stalls: list[tuple[float, float]] = []
    recovering: list[tuple[int, bool]] = []
    bushes: dict[str, np.ndarray] = {}
    last_stalls = 0
    for schema, channel, message in iter_messages(path, pick):
        name = topic_path(channel.topic)
        msg = decode(schema, message)
        if msg is None:
            continue
        if name in poses:
            poses[name].append((message.publish_time, msg.pose.position.x, msg.pose.position.y))
        elif name == SPEED:
            speed.append((message.publish_time, msg.commanded_speed, msg.realized_speed))
        elif name == GOAL:
            goals[(msg.x, msg.y)] = msg.tolerance
        elif name == EST_STATE:
            if msg.stall_count > last_stalls:
                stalls.append((msg.stall_x, msg.stall_y))
            last_stalls = msg.stall_count
        elif name == CONTROL_STATE:
            recovering.append((message.publish_time, msg.state == RECOVERING))
        elif name == SCENE:
            for entity in msg.entities:
                if entity.id.startswith("bushes_"):
                    bushes[entity.id] = np.array(
                        [(c.pose.position.x, c.pose.position.y, c.size.x / 2) for c in entity.cylinders]
                    ).reshape(-1, 3)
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
    controller = FUSED_POSE if poses[FUSED_POSE] else EST_POSE
    drove = np.array(poses[controller]).reshape(-1, 3)
    return {
        "true": np.array(poses[TRUE_POSE]).reshape(-1, 3)[:, 1:],
        "estimated": drove[:, 1:],
        "estimated_topic": controller,
        "odometry": np.array(poses[EST_POSE]).reshape(-1, 3)[:, 1:] if controller != EST_POSE else np.zeros((0, 2)),
        "recovering": _recovery_segments(drove, recovering),
        "speed": np.array(speed, dtype=float).reshape(-1, 3),
        "map": grid,
        "classes": class_names(path, maps),
        "goals": [(x, y, tol) for (x, y), tol in goals.items()],
        "stalls": np.array(stalls).reshape(-1, 2),
        "bushes_soft": bushes.get("bushes_soft", np.zeros((0, 3))),
        "bushes_rigid": bushes.get("bushes_rigid", np.zeros((0, 3))),
    }


def _recovery_segments(poses: np.ndarray, states: list[tuple[int, bool]]) -> list[np.ndarray]:
    """The stretches of the controller's pose series (stamp, x, y) driven while control/state said recovering."""
    if not len(poses) or not states:
        return []
    stamps = np.array([t for t, _ in states], dtype=np.int64)
    flags = np.array([f for _, f in states], dtype=bool)
    at = np.searchsorted(stamps, poses[:, 0].astype(np.int64), side="right") - 1  # the state in force
    on = np.where(at >= 0, flags[np.clip(at, 0, None)], False)
    edges = np.flatnonzero(np.diff(np.concatenate([[0], on.astype(np.int8), [0]])))
    return [poses[a:b, 1:] for a, b in zip(edges[::2], edges[1::2]) if b > a]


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
    from matplotlib.patches import Circle

    data = collect(path, robot)
    fig, (ax_map, ax_speed) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1, 1.3]})
    grid = data["map"]
    drawn_classes = _draw_classes(ax_map, grid, data["classes"]) if grid is not None else []
    for kind, colour, label in (("bushes_soft", "#2e7d32", "soft bush"), ("bushes_rigid", "#b71c1c", "rigid bush")):
        discs = data[kind]
        for x, y, r in discs:
            ax_map.add_patch(
                Circle((x, y), r, facecolor=colour, edgecolor="none", alpha=0.55 if "soft" in kind else 0.9)
            )
        if len(discs):
            ax_map.plot([], [], "o", color=colour, label=f"{label} ({len(discs)})")
    for i, (x, y, tol) in enumerate(data["goals"]):
        ax_map.add_patch(Circle((x, y), tol or 0.5, facecolor="none", edgecolor="#6a1b9a", lw=2))
        ax_map.plot(x, y, "+", color="#6a1b9a", ms=10, label=f"goal ({tol:g} m)" if i == 0 else None)
    controller = "fused estimate" if data["estimated_topic"] == FUSED_POSE else "wheel odometry"
    for key, style, name in (
        ("true", "k-", "true pose"),
        ("estimated", "r--", f"pose the controller used ({controller})"),
        ("odometry", "c:", "wheel odometry"),
    ):
        xy = data[key]
        if len(xy):
            ax_map.plot(xy[:, 0], xy[:, 1], style, lw=1.5, label=name)
            ax_map.plot(xy[0, 0], xy[0, 1], style[0] + "o")
    for i, seg in enumerate(data["recovering"]):
        ax_map.plot(
            seg[:, 0], seg[:, 1], "-", color="#ff9800", lw=4, alpha=0.8, label="backing out" if i == 0 else None
        )
    if len(data["stalls"]):
        st = data["stalls"]
        ax_map.plot(st[:, 0], st[:, 1], "X", color="#d50000", ms=10, mec="k", label=f"stall detected ({len(st)})")
    ax_map.set(xlabel="x [m]", ylabel="y [m]", title="trajectory over the terrain", aspect="equal")
    if len(data["true"]) or len(data["estimated"]):
        ax_map.legend(loc="upper left", fontsize=8, framealpha=0.85)
    else:
        ax_map.text(0.5, 0.5, "no pose messages", ha="center", transform=ax_map.transAxes)
    sp = data["speed"]
    if len(sp):
        t = (sp[:, 0] - sp[0, 0]) * 1e-9
        ax_speed.plot(t, sp[:, 1], "b-", lw=1, label="commanded speed")
        ax_speed.plot(t, sp[:, 2], "g-", lw=1, label="realized speed")
        ax_speed.legend(loc="best")
    else:
        ax_speed.text(0.5, 0.5, "no sim/speed messages", ha="center", transform=ax_speed.transAxes)
    ax_speed.set(xlabel="time [s]", ylabel="speed [m/s]", title="commanded vs realized speed")
    ax_speed.grid(alpha=0.3)
    fig.suptitle(_title(path))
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
        "controller_pose": data["estimated_topic"],
        "goals": len(data["goals"]),
        "bushes": {"soft": len(data["bushes_soft"]), "rigid": len(data["bushes_rigid"])},
        "stalls": len(data["stalls"]),
        "recoveries": len(data["recovering"]),
        "title": _title(path),
    }


def _title(path: str | Path) -> str:
    """What the run was, from the log's metadata (launch file, robot), the file name only as a fallback."""
    try:
        with open_log(path) as reader:
            meta = bushwhack_metadata(reader)
    except LogError:
        meta = {}
    launch = Path(str(meta.get("launch_file") or "")).stem
    parts = [f"{launch} run" if launch else "run", f"robot {meta['robot']}" if meta.get("robot") else ""]
    return ", ".join(p for p in parts if p) + f" — {Path(path).name}"
