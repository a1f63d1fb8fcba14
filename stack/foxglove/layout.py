"""The Foxglove layout shipped in configs/foxglove/bushwhack_layout.json, and how it is made.

Topic names are full keys (`bw/<robot>/sim/speed`): the MCAP recorder and the live bridge both use
them, so the same layout opens a recorded log and a live run. The file is generated from this module
(a test fails when it is stale); for another robot namespace write your own copy:

    bushwhack view --robot other --write-layout other_layout.json
    python -m stack.foxglove.layout --robot other -o other_layout.json
    bushwhack log layout logs/demo/nav_corridor.mcap -o nav_corridor.layout.json   # fitted to a log

`bushwhack demo` and the benchmark run each stack in a namespace of its own (`demo0n0`, `nav3`), so
the layout for a log is made for the namespace found in it (`layout_for_log`); the demo writes one
beside each log it records.

Panels: a tab of three 3D views (speed map + plan, semantic map, ground truth), the commanded vs
realized speed plot, the navigation status and the parameter panel. Colour ranges are taken from
configs/ (speed-map layers and s_max, mapping classes), so they match what the modules publish.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from stack.config import CONFIG_DIR, load_yaml
from stack.foxglove.bridge import GOAL_MARKER_TOPIC, FoxgloveBridge
from stack.msgs.catalog import key_expr
from stack.msgs.layers import layer_field_names

LAYOUT_PATH = CONFIG_DIR / "foxglove" / "bushwhack_layout.json"
SLOW_RGBA, FAST_RGBA = "#d7301fff", "#1a9850ff"  # speed map: red = 0 m/s (and unknown), green = s_max
SOFT_BUSH_RGBA = "#2e7d32aa"  # bushes as the robot could know them: all alike


def speed_map_colouring() -> tuple[str, float]:
    """(layer field shown by default, s_max): the middle commanded-speed layer of configs/speedmap.yaml."""
    cfg = load_yaml(CONFIG_DIR / "speedmap.yaml")
    num_layers, s_max = int(cfg["map"]["num_layers"]), float(cfg["model"]["s_max"])
    return layer_field_names(num_layers, s_max)[num_layers // 2], s_max


def class_count() -> int:
    return len(load_yaml(CONFIG_DIR / "mapping.yaml")["node"]["class_names"])


def world_view() -> tuple[list[float], float]:
    """(camera target offset, distance) that frame the whole default world (configs/worlds/default.yaml)."""
    width, height = (float(v) for v in load_yaml(CONFIG_DIR / "worlds" / "default.yaml")["size"])
    return [width / 2, height / 2, 0.0], round(1.1 * max(width, height), 1)


def _three_d(
    topics: dict[str, dict[str, Any]],
    follow_tf: str,
    distance: float,
    follow_mode: str,
    target_offset: list[float] | None = None,
) -> dict:
    """A top-down 3D panel config with a 1 m ground grid."""
    return {
        "cameraState": {
            "perspective": False,
            "distance": distance,
            "phi": 0,
            "thetaOffset": 90,
            "target": [0, 0, 0],
            "targetOffset": target_offset or [0, 0, 0],
            "targetOrientation": [0, 0, 0, 1],
            "fovy": 45,
            "near": 0.5,
            "far": 5000,
        },
        "followTf": follow_tf,
        "followMode": follow_mode,
        "scene": {"transforms": {"showLabel": True, "axisScale": 1.5}, "backgroundColor": "#1b1d22ff"},
        "layers": {
            "grid": {
                "layerId": "foxglove.Grid",
                "instanceId": "grid",
                "label": "1 m grid",
                "visible": True,
                "frameId": "world",
                "size": 200,
                "divisions": 200,
                "lineWidth": 0.5,
                "color": "#ffffff22",
                "position": [0, 0, -0.01],
                "rotation": [0, 0, 0],
                "order": 1,
            }
        },
        "topics": topics,
        "transforms": {},
    }


def build_layout(robot: str = "warthog") -> dict[str, Any]:
    """The layout as a dict (Foxglove's layout file format: configById + a mosaic of panel ids)."""

    def k(path: str) -> str:
        module, _, topic = path.partition("/")
        return key_expr(robot, module, topic)

    layer, s_max = speed_map_colouring()
    classes = class_count()
    world_centre, world_distance = world_view()
    goal = k(f"{FoxgloveBridge.module}/{GOAL_MARKER_TOPIC}")
    robot_arrow = {"visible": True, "type": "arrow", "arrowScale": [2.0, 0.4, 0.4], "color": "#ffffffff"}
    label_colours = {
        "colorMode": "colormap",
        "colorMap": "turbo",
        "colorField": "label",
        "minValue": -1,
        "maxValue": classes - 1,
        "explicitAlpha": 0.9,
        "frameLocked": True,
    }
    plan: dict[str, dict[str, Any]] = {
        k("speedmap/speed_map"): {
            "visible": True,
            "colorMode": "gradient",
            "colorField": layer,
            "gradient": [SLOW_RGBA, FAST_RGBA],
            "minValue": 0.0,
            "maxValue": s_max,
            "frameLocked": True,
        },
        k("control/rollouts"): {"visible": True},
        k("control/trajectory"): {"visible": True},
        goal: {"visible": True},
        k("sim/scene"): {"visible": True, "color": SOFT_BUSH_RGBA},
        k("sim/odom"): robot_arrow,
    }
    labelled_cloud = {  # point clouds coloured by their label field
        "visible": True,
        "colorMode": "colormap",
        "colorMap": "turbo",
        "colorField": "label",
        "minValue": -1,
        "maxValue": classes - 1,
        "pointSize": 3,
    }
    semantic: dict[str, dict[str, Any]] = {
        k("mapping/semantic_map"): {"visible": True, **label_colours},
        k("sim/patch"): labelled_cloud,
        k("sim/lidar"): labelled_cloud,
        k("sim/segmentation"): labelled_cloud,  # what the segmentation sensor read (most likely class)
        k("control/trajectory"): {"visible": True},
        k("sim/odom"): robot_arrow,
    }
    truth: dict[str, dict[str, Any]] = {
        k("sim/truth_map"): {"visible": True, **label_colours},
        k("sim/scene"): {"visible": True},  # soft bushes green, rigid ones red: only in this view
        k("sim/ground_truth"): robot_arrow,
        goal: {"visible": True},
    }
    config_by_id: dict[str, Any] = {
        "Tab!views": {
            "activeTabIdx": 0,
            "tabs": [
                {"title": "Speed map + plan", "layout": "3D!plan"},
                {"title": "Semantic map", "layout": "3D!semantic"},
                {"title": "Ground truth", "layout": "3D!truth"},
            ],
        },
        "3D!plan": _three_d(plan, "base_link", 45.0, "follow-position"),
        "3D!semantic": _three_d(semantic, "base_link", 45.0, "follow-position"),
        "3D!truth": _three_d(truth, "world", world_distance, "follow-none", world_centre),
        "Plot!speed": {
            "title": "Commanded vs realized speed (m/s)",
            "paths": [
                {
                    "value": f"{k('sim/speed')}.commanded_speed",
                    "enabled": True,
                    "label": "commanded",
                    "color": "#4e98e2",
                    "timestampMethod": "receiveTime",
                },
                {
                    "value": f"{k('sim/speed')}.realized_speed",
                    "enabled": True,
                    "label": "realized",
                    "color": "#f5774d",
                    "timestampMethod": "receiveTime",
                },
            ],
            "minYValue": -s_max / 2,  # backing out (recovery, the collection driver) is a negative speed
            "maxYValue": s_max + 0.5,
            "showLegend": True,
            "legendDisplay": "floating",
            "showXAxisLabels": True,
            "showYAxisLabels": True,
            "isSynced": True,
            "xAxisVal": "timestamp",
            "followingViewWidth": 30,
        },
        "RawMessages!nav": {
            "topicPath": k("mission/nav_status"),
            "diffEnabled": False,
            "diffMethod": "custom",
            "diffTopicPath": "",
            "showFullMessageForDiff": False,
            "expansion": "all",
        },
        "StateTransitions!states": {
            "paths": [
                {"value": f"{k('mission/nav_status')}.state", "label": "mission", "timestampMethod": "receiveTime"},
                {"value": f"{k('control/state')}.state", "label": "controller", "timestampMethod": "receiveTime"},
            ],
            "isSynced": True,
        },
        "Parameters!params": {"title": "Parameters (live: <node>.<name>)"},
    }
    mosaic = {
        "direction": "row",
        "splitPercentage": 62,
        "first": "Tab!views",
        "second": {
            "direction": "column",
            "splitPercentage": 34,
            "first": "Plot!speed",
            "second": {
                "direction": "column",
                "splitPercentage": 42,
                "first": {
                    "direction": "column",
                    "splitPercentage": 62,
                    "first": "RawMessages!nav",
                    "second": "StateTransitions!states",
                },
                "second": "Parameters!params",
            },
        },
    }
    return {
        "configById": config_by_id,
        "globalVariables": {},
        "userNodes": {},
        "linkedGlobalVariables": [],
        "playbackConfig": {"speed": 1.0},
        "layout": mosaic,
    }


def panel_topics(layout: dict[str, Any]) -> dict[str, set[str]]:
    """Panel id → the topics it shows (panels that read no topic, like Parameters, are left out)."""
    out = {}
    for panel_id, config in layout["configById"].items():
        topics = layout_topics({"configById": {panel_id: config}})
        if topics:
            out[panel_id] = set(topics)
    return out


def layout_for_log(path: str | Path, robot: str | None = None) -> tuple[dict[str, Any], dict[str, Any]]:
    """(layout, fit report) for a recorded log: the layout made for the namespace the log holds (the
    one most of whose layout topics it has, when there are several; `robot` to choose), and which
    layout topics and panels the log fills. LogError when the log has no Bushwhack topics."""
    from stack.record.patterns import key_robot
    from stack.record.reading import LogError, read_index

    topics = {c.topic for c in read_index(path).channels.values()}
    robots = sorted({r for r in map(key_robot, topics) if r})
    if robot is None:
        if not robots:
            raise LogError(f"'{path}' has no Bushwhack topics (bw/<robot>/...): nothing for a layout to show")
        robot = max(
            robots,
            key=lambda r: (len(set(layout_topics(build_layout(r))) & topics), sum(key_robot(t) == r for t in topics)),
        )
    layout = build_layout(robot)
    wanted = set(layout_topics(layout))
    panels = panel_topics(layout)
    report = {
        "log": str(path),
        "robot": robot,
        "robots_in_log": robots,
        "layout_topics": len(wanted),
        "in_log": len(wanted & topics),
        "missing": sorted(wanted - topics),
        "panels": len(panels),
        "empty_panels": sorted(p for p, ts in panels.items() if not ts & topics),
    }
    return layout, report


def write_log_layout(log: str | Path, output: str | Path, robot: str | None = None) -> dict[str, Any]:
    """Write the layout fitted to `log` to `output`; returns the fit report (with 'output')."""
    layout, report = layout_for_log(log, robot)
    out = Path(output)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(layout, indent=2) + "\n")
    return {**report, "output": str(out)}


def write_layout_beside(log: str | Path) -> str | None:
    """`<log>.layout.json`, fitted to the log (what the demo and the benchmark write beside their logs);
    None, with nothing written, when the log cannot be read or has no Bushwhack topics."""
    from stack.record.reading import LogError

    log = Path(log)
    try:
        return write_log_layout(log, log.with_suffix(".layout.json"))["output"]
    except (LogError, OSError):
        return None


def format_fit(report: dict[str, Any]) -> str:
    line = (
        f"wrote {report['output']}: layout for robot '{report['robot']}', {report['in_log']} of "
        f"{report['layout_topics']} layout topics in the log, "
        f"{report['panels'] - len(report['empty_panels'])} of {report['panels']} panels with data"
    )
    if report["missing"]:
        line += f"; not in the log: {', '.join(report['missing'])}"
    if GOAL_MARKER_TOPIC in " ".join(report["missing"]):
        line += f" (the goal marker is drawn by the bridge: record with 'bushwhack view --robot {report['robot']}' up)"
    return line


def layout_topics(layout: dict[str, Any]) -> dict[str, set[str]]:
    """Every topic a layout reads → the fields (message paths) it reads from it ('' = the whole message)."""
    topics: dict[str, set[str]] = {}

    def add_path(path: str) -> None:
        topic, _, field = path.partition(".")
        topics.setdefault(topic, set()).add(field)

    for config in layout["configById"].values():
        for topic in config.get("topics", {}):
            topics.setdefault(topic, set()).add("")
        for series in config.get("paths", []):
            add_path(series["value"])
        if "topicPath" in config:
            add_path(config["topicPath"])
    return topics


def render(robot: str = "warthog") -> str:
    return json.dumps(build_layout(robot), indent=2) + "\n"


def write_layout(path: str | Path = LAYOUT_PATH, robot: str = "warthog") -> Path:
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(render(robot))
    return out


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m stack.foxglove.layout", description="write the Foxglove layout for a robot namespace"
    )
    ap.add_argument("--robot", default="warthog")
    ap.add_argument("-o", "--output", default=str(LAYOUT_PATH))
    args = ap.parse_args(argv)
    print(write_layout(args.output, args.robot))
    return 0


if __name__ == "__main__":
    sys.exit(main())
