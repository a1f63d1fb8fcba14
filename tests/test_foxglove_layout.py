"""The shipped Foxglove layout: current, and it opens both a recorded log and the live bridge.

One run of the real modules (sim, mapping, speed map, controller, mission) is recorded to MCAP while
the bridge serves it; every topic the layout reads must be a channel of the file and an advertised
live channel, with the same schema, holding the fields the panels read.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

from mcap.reader import make_reader

from stack.foxglove.layout import LAYOUT_PATH, build_layout, layout_topics, render
from stack.speedmap.model import SpeedModel
from tests.conftest import free_port, wait_until
from tests.fakes import FoxgloveClient, class_from_schema

THREE_D_TYPES = {"foxglove.Grid", "foxglove.SceneUpdate", "foxglove.PoseInFrame", "foxglove.PointCloud"}


def test_layout_file_is_the_generated_one():
    assert LAYOUT_PATH.read_text() == render("warthog"), (
        "configs/foxglove/bushwhack_layout.json is stale: run python -m stack.foxglove.layout"
    )
    layout = json.loads(LAYOUT_PATH.read_text())
    panels = {panel_id.split("!")[0] for panel_id in layout["configById"]}
    assert {"3D", "Plot", "RawMessages", "Parameters"} <= panels
    assert all(t.startswith("bw/warthog/") for t in layout_topics(layout))
    assert json.loads(render("other")) == build_layout("other")
    assert all(t.startswith("bw/other/") for t in layout_topics(build_layout("other")))


def _layout_for(robot: str) -> dict:
    return json.loads(LAYOUT_PATH.read_text().replace("bw/warthog/", f"bw/{robot}/"))


def _grid_colour_fields(layout: dict) -> dict[str, set[str]]:
    """Grid topic → the fields the 3D panels colour it by."""
    out: dict[str, set[str]] = {}
    for config in layout["configById"].values():
        for topic, settings in config.get("topics", {}).items():
            if "colorField" in settings:
                out.setdefault(topic, set()).add(settings["colorField"])
    return out


def _read_channels(path: Path) -> tuple[dict[str, tuple[str, bytes]], dict[str, bytes]]:
    """topic → (schema name, FileDescriptorSet) and topic → the last payload, straight from the file."""
    channels, last = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if schema is not None and schema.encoding == "protobuf":
                channels[channel.topic] = (schema.name, schema.data)
                last[channel.topic] = message.data
    return channels, last


def test_layout_opens_a_recorded_run_and_the_live_bridge_serves_the_same_topics(robot, spawn, tmp_path):
    model = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model)
    log = tmp_path / "run.mcap"
    port = free_port()
    rec = spawn("stack.record.recorder", "--robot", robot, "--set", f"output={log}")
    spawn("stack.foxglove.bridge", "--robot", robot, "--port", str(port))
    spawn(
        "sim.node",
        "--robot",
        robot,
        "--set",
        "mode=realtime",
        "--set",
        "perception=all",
        "--set",
        "start=[62.0, 30.0, 0.0]",
        "--set",
        "truth_map_period_s=1.0",
    )
    spawn("stack.estimation.node", "--robot", robot, "--params", "estimation.yaml")  # the pose mapping and control use
    spawn("stack.mapping.node", "--robot", robot, "--params", "mapping.yaml")
    spawn("stack.speedmap.node", "--robot", robot, "--params", "speedmap.yaml", "--set", f"model_path={model}")
    spawn("stack.control.node", "--robot", robot, "--params", "mppi.yaml", "--set", "mppi.num_rollouts=200")
    spawn("stack.control.mission_node", "--robot", robot, "--params", "mission.yaml", "--set", "goals=[[85.0, 30.0]]")

    layout = _layout_for(robot)
    wanted = layout_topics(layout)
    with FoxgloveClient(port) as client:

        def live_topics() -> set[str]:
            return {c["topic"] for c in list(client.channels.values())}

        assert wait_until(lambda: set(wanted) <= live_topics(), 40, 0.2), sorted(set(wanted) - live_topics())
        live = {t: client.channel(t)["schemaName"] for t in wanted}
        for topic in _grid_colour_fields(layout):
            client.subscribe(topic)
        assert wait_until(lambda: all(client.received(t) for t in _grid_colour_fields(layout)), 10)
        for topic, colour_fields in _grid_colour_fields(layout).items():
            grid = client.received(topic)[-1][1]
            assert colour_fields <= {f.name for f in grid.fields}, (topic, [f.name for f in grid.fields])

    rec.send_signal(signal.SIGINT)
    assert rec.wait(20) == 0, rec.stdout.read()
    channels, last = _read_channels(log)
    missing = sorted(set(wanted) - set(channels))
    assert not missing, f"layout topics not in the recorded file: {missing}"
    assert channels[f"bw/{robot}/sim/tf"][0] == "foxglove.FrameTransforms"  # places everything in 3D
    for topic, fields in wanted.items():
        schema_name, fds = channels[topic]
        assert live[topic] == schema_name, f"{topic}: live {live[topic]}, recorded {schema_name}"
        descriptor = class_from_schema(schema_name, _b64(fds)).DESCRIPTOR
        for field in fields - {""}:
            assert field in descriptor.fields_by_name, f"{topic} ({schema_name}) has no field '{field}'"
    for config in layout["configById"].values():
        for topic in config.get("topics", {}):
            assert channels[topic][0] in THREE_D_TYPES, (topic, channels[topic][0])
    for topic, colour_fields in _grid_colour_fields(layout).items():
        grid = class_from_schema(channels[topic][0], _b64(channels[topic][1])).FromString(last[topic])
        assert colour_fields <= {f.name for f in grid.fields}, (topic, [f.name for f in grid.fields])
    # `bushwhack log layout` fits the layout to the log's namespace: every layout topic is in it
    fitted = tmp_path / "run.layout.json"
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "log", "layout", str(log), "-o", str(fitted), "--json"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    fit = json.loads(res.stdout)
    assert json.loads(fitted.read_text()) == layout
    assert (fit["robot"], fit["missing"], fit["empty_panels"]) == (robot, [], [])
    assert fit["in_log"] == fit["layout_topics"] == len(wanted)


def _b64(data: bytes) -> str:
    import base64

    return base64.b64encode(data).decode()


def test_log_layout_picks_the_namespace_in_the_log_and_says_what_is_missing(tmp_path):
    from stack.foxglove.layout import layout_for_log, panel_topics
    from stack.msgs import bushwhack_pb2 as bw
    from stack.msgs import encoding_for
    from stack.record.writer import LogWriter
    from stack.runtime.wire import Header

    log = tmp_path / "nav.mcap"
    sample, status = bw.SpeedSample().SerializeToString(), bw.NavStatus().SerializeToString()
    items = [
        ("bw/demo0n0/sim/speed", encoding_for("bushwhack.SpeedSample"), Header(10, 1, 1), 10, sample),
        ("bw/demo0n0/mission/nav_status", encoding_for("bushwhack.NavStatus"), Header(11, 1, 1), 11, status),
        ("bw/cf1/sim/speed", encoding_for("bushwhack.SpeedSample"), Header(12, 1, 2), 12, sample),
    ]
    w = LogWriter(log)
    w.write_batch(items)
    w.close()
    layout, fit = layout_for_log(log)
    assert layout == build_layout("demo0n0") and fit["robots_in_log"] == ["cf1", "demo0n0"]
    assert fit["in_log"] == 2 and "bw/demo0n0/speedmap/speed_map" in fit["missing"]
    panels = panel_topics(layout)
    assert set(fit["empty_panels"]) == {
        p for p, ts in panels.items() if not ts & {"bw/demo0n0/sim/speed", "bw/demo0n0/mission/nav_status"}
    }
    assert "Plot!speed" in panels and "Plot!speed" not in fit["empty_panels"]
    assert layout_for_log(log, robot="cf1")[0] == build_layout("cf1")
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "log", "layout", str(log)], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 0 and "layout for robot 'demo0n0', 2 of 15 layout topics" in res.stdout
    assert json.loads((tmp_path / "nav.layout.json").read_text()) == layout
    plain = tmp_path / "plain.mcap"
    w = LogWriter(plain)
    w.write_batch([("example", "text/plain", None, 5, b"x")])
    w.close()
    res = subprocess.run(
        [sys.executable, "-m", "stack.cli", "log", "layout", str(plain)], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 2 and "no Bushwhack topics" in res.stderr and "Traceback" not in res.stderr


def test_speed_plot_shows_backing_out_below_zero():
    layout = build_layout("warthog")
    plot = layout["configById"]["Plot!speed"] if "configById" in layout else layout["Plot!speed"]
    assert plot["minYValue"] < 0 < plot["maxYValue"]
