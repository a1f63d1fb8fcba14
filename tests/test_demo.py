"""The whole pipeline, reduced: collect (180 s sim, as the paper) → train → navigate one route → report, as
`bushwhack demo` runs it on a fresh machine; and the model learned from the simulator's log has the
paper's shape (vegetation bimodal at speed, dirt unimodal)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from stack.foxglove.layout import layout_for_log, layout_topics
from stack.speedmap.model import SpeedModel, layer_speeds


@pytest.fixture(scope="module")
def demo(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, subprocess.CompletedProcess]:
    out = tmp_path_factory.mktemp("demo")
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "stack.cli",
            "demo",
            "--out",
            str(out),
            "--collect-s",
            "180",
            "--routes",
            "corridor",
            "--timeout",
            "25",
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=600,
    )
    return out, proc


def test_demo_runs_end_to_end_and_reports(demo):
    out, proc = demo
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads(proc.stdout)
    assert report == json.loads((out / "report.json").read_text())
    assert [r["route"] for r in report["runs"]] == ["corridor"]
    run = report["runs"][0]
    assert run["outcome"] == "success" and 0 < run["time_s"] < 25 and run["average_speed"] > 1.0
    for name in ("collect.mcap", "model.pt", "learned_map.png", "nav_corridor.mcap", "nav_corridor.png", "report.md"):
        assert (out / name).stat().st_size > 0, name
    with open(out / "nav_corridor.mcap", "rb") as f:
        topics = {c.topic for c in make_reader(f).get_summary().channels.values()}
    for path in (
        "sim/clock",
        "sim/ground_truth",
        "sim/odom",
        "mapping/semantic_map",
        "speedmap/speed_map",
        "control/wheel_cmd",
        "mission/nav_status",
    ):
        assert any(t.endswith("/" + path) for t in topics), path
    assert "| corridor | success |" in (out / "report.md").read_text()
    # the Foxglove layout beside the log names the log's own namespace: every panel has data
    layout = json.loads((out / "nav_corridor.layout.json").read_text())
    assert run["layout"] == str(out / "nav_corridor.layout.json")
    fitted, fit = layout_for_log(out / "nav_corridor.mcap")
    assert layout == fitted and fit["robot"] == "demo0n0" and fit["empty_panels"] == []
    # not in the demo's log: the goal marker (drawn by a live bridge), the lidar and the patch (the demo
    # senses with the segmentation sensor; the 3D panel shows whichever a run has)
    assert set(layout_topics(layout)) - topics == {
        "bw/demo0n0/viewer/goal_marker",
        "bw/demo0n0/sim/lidar",
        "bw/demo0n0/sim/patch",
    }
    # the launcher told the recorder what ran: launch file, effective configs, seeds
    with open(out / "collect.mcap", "rb") as f:
        meta = {m.name: m.metadata for m in make_reader(f).iter_metadata()}["bushwhack"]
    assert meta["launch_file"].endswith("launch/collect.yaml")
    configs = json.loads(meta["configs"])
    assert configs["sim"]["params"]["driver"] is True and configs["sim"]["params"]["duration_s"] == 180.0
    assert json.loads(meta["seeds"]) == {"sim": 0}
    assert json.loads(meta["class_names"]) == ["dirt", "vegetation"]


def test_model_learned_from_the_sim_log_has_the_papers_shape(demo):
    out, proc = demo
    assert proc.returncode == 0, proc.stderr[-3000:]
    model = SpeedModel.load(out / "model.pt")
    assert list(model.class_names) == ["dirt", "vegetation"]
    table = model.pmf_table(layer_speeds(10, model.s_max))  # [K, C, B]
    centres = (model.edges[:-1] + model.edges[1:]) / 2
    k = 8  # commanded 4.25 m/s
    cmd = layer_speeds(10, model.s_max)[k]
    near_cmd = np.abs(centres - cmd) <= 1.0
    dirt, veg = table[k, 0], table[k, 1]
    # vegetation: stuck on rigid bushes (mass near 0) or through (mass near the command)
    assert veg[0] > 0.15 and veg[near_cmd].sum() > 0.25, veg.round(3)
    # dirt: one mode near the command, nothing stuck
    assert dirt[near_cmd].sum() > 0.8 and dirt[0] < 0.05, dirt.round(3)
    assert int(np.argmax(dirt)) in np.flatnonzero(near_cmd)


def test_report_prints_the_nll_with_four_digits_and_its_unit():
    from stack.experiments.demo import _markdown

    report = {
        "world": "worlds/default.yaml",
        "beta": 0.6,
        "alpha": 0.1,
        "seed": 0,
        "wall_s": 1.0,
        "collect": {"log": "collect.mcap", "wall_s": 1.0},
        "train": {"samples": 10, "val_nll": 0.6772345678901234},
        "learned_map_figure": "learned_map.png",
        "runs": [],
    }
    text = _markdown(report)
    assert "validation NLL 0.6772 nats;" in text and "0.67723" not in text
