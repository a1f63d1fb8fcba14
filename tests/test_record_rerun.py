"""Closed-loop re-run (`bushwhack log rerun`) and the counterfactual with the goal replayed.

Pure parts on synthetic logs (scenario from metadata, outcome, divergence, bad input); end to end on
one short navigation run (a goal 8 m ahead on dirt, the whole stack in lockstep, an untrained model),
recorded once per module and re-run through the real launcher."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from stack.experiments.trial import run_navigation
from stack.launcher.spec import LAUNCH_DIR, load_launch
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for, message_class
from stack.record.counterfactual import with_command_inputs
from stack.record.reading import bushwhack_metadata, open_log
from stack.record.rerun import (
    PATIENT_SIM,
    RerunError,
    divergence,
    load_scenario,
    plan_rerun,
    restore_overrides,
    run_outcome,
)
from stack.record.writer import LogWriter
from stack.runtime.wire import Header
from stack.speedmap.model import SpeedModel

NAV = str(LAUNCH_DIR / "nav.yaml")
RECORDED_SETS = [
    "sim.seed=3",
    "sim.start=[66.0,30.0,0.0]",
    "mission.goals=[[74.0,30.0]]",
    "mission.timeout=15.0",
    "speedmap.beta=0.6",
    "speedmap.alpha=0.1",
    "mapping.grid.decay_half_life_s=1.0e-05",
    "recorder.output=/x/orig.mcap",
    "mission.result_file=/x/orig.json",
]


def _cli(*args: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "stack.cli", *args], capture_output=True, text=True, timeout=timeout)


def _log_with_metadata(path: Path, meta: dict | None, items: list | None = None) -> Path:
    w = LogWriter(path, metadata={"bushwhack": meta} if meta is not None else None)
    w.write_batch(sorted(items or [], key=lambda it: it[3]))
    w.close()
    return path


def _recorded_meta(sets: list[str], launch_file: str = NAV) -> dict[str, str]:
    """What the launcher hands the recorder for `bushwhack launch nav.yaml --set ...`."""
    prov = load_launch(launch_file, sets, check_modules=False).provenance()
    return {
        "robot": "orig",
        "launch_file": prov["launch_file"],
        "configs": json.dumps(prov["configs"]),
        "seeds": json.dumps(prov["seeds"]),
    }


def test_restore_overrides_give_the_launch_file_back_the_recorded_parameters(tmp_path):
    log = _log_with_metadata(tmp_path / "run.mcap", _recorded_meta(RECORDED_SETS))
    scenario = load_scenario(log)
    assert scenario.launch_file == Path(NAV) and scenario.robot == "orig"
    sets, notes = restore_overrides(scenario)
    # every recorded override comes back except the run's own files; seeds and floats keep their type
    assert sorted(sets) == sorted(
        [
            "sim.seed=3",
            "sim.start=[66.0, 30.0, 0.0]",
            "mission.goals=[[74.0, 30.0]]",
            "mission.timeout=15.0",
            "speedmap.beta=0.6",
            "speedmap.alpha=0.1",
            "mapping.grid.decay_half_life_s=1.0e-05",
        ]
    )
    assert notes == []
    again = load_launch(NAV, sets, check_modules=False).provenance()["configs"]
    recorded = scenario.configs
    for mid in recorded:
        if mid not in ("recorder", "mission"):
            assert again[mid]["params"] == recorded[mid], mid
    assert again["mission"]["params"]["goals"] == [[74.0, 30.0]] and again["sim"]["params"]["seed"] == 3


def test_plan_puts_the_changes_after_the_recorded_parameters(tmp_path):
    log = _log_with_metadata(tmp_path / "run.mcap", _recorded_meta([*RECORDED_SETS, "speedmap.beta=0.3"]))
    plan = plan_rerun(log, tmp_path / "new.mcap", ["speedmap.beta=0.9"], ["control=stack.control.node"])
    assert plan["sets"].index("speedmap.beta=0.3") < plan["sets"].index("speedmap.beta=0.9")
    assert f"recorder.output={tmp_path / 'new.mcap'}" in plan["sets"]
    spec = load_launch(plan["launch_file"], plan["sets"])  # the swap file includes nav.yaml
    assert spec.module("speedmap").set["beta"] == 0.9 and spec.module("sim").set["seed"] == 3
    assert plan["launch_file"] == tmp_path / "new.launch.yaml" and spec.module("control").module == "stack.control.node"


@pytest.mark.parametrize(
    ("meta", "args", "reason"),
    [
        (None, [], "no 'bushwhack' metadata record"),
        ({"robot": "r", "launch_file": ""}, [], "metadata field launch_file is empty"),
        ({"robot": "r", "launch_file": NAV, "configs": "{}"}, [], "metadata field configs is missing"),
        ("recorded", ["--set", "beta=0.9"], "expected MODULE.PARAM=VALUE"),
        ("recorded", ["--set", "planner.beta=0.9"], "no module 'planner'"),
        ("recorded", ["--module", "control"], "expected ID=python.module"),
        ("recorded", ["--module", "planner=my.planner"], "nav.yaml has no module 'planner'"),
        ("recorded", ["--set", "speedmap.beta=["], "the value is not valid YAML"),
        ("collect", [], "launch file collect.yaml has no 'mission' module"),
    ],
)
def test_rerun_refuses_bad_input_with_one_line(tmp_path, meta, args, reason):
    if meta == "recorded":
        meta = _recorded_meta(RECORDED_SETS)
    elif meta == "collect":
        meta = _recorded_meta(["sim.duration_s=10.0"], str(LAUNCH_DIR / "collect.yaml"))
    log = _log_with_metadata(tmp_path / "run.mcap", meta)
    res = _cli("log", "rerun", str(log), "-o", str(tmp_path / "new.mcap"), *args)
    assert res.returncode == 2 and reason in res.stderr, res.stderr
    assert res.stderr.startswith("bushwhack log rerun: ") and "Traceback" not in res.stderr
    assert not (tmp_path / "new.mcap").exists()


def _pose(x: float, y: float):
    p = message_class("foxglove.PoseInFrame")(frame_id="world")
    p.pose.position.x, p.pose.position.y = x, y
    return p


def _item(topic: str, t: int, msg, seq: int) -> tuple:
    return (f"bw/r/{topic}", encoding_for(type(msg)), Header(t, seq, 1), t + 1000, msg.SerializeToString())


def test_outcome_is_the_last_nav_status_and_the_true_pose_at_its_stamp(tmp_path):
    items = [_item("sim/ground_truth", i * 50_000_000, _pose(0.1 * i, 1.0), i) for i in range(30)]
    items += [
        _item("mission/nav_status", i * 50_000_000, bw.NavStatus(state=bw.NavStatus.ACTIVE, elapsed_s=0.05 * i), i)
        for i in range(20)
    ]
    items.append(
        _item(
            "mission/nav_status",
            20 * 50_000_000,
            bw.NavStatus(
                state=bw.NavStatus.SUCCEEDED,
                elapsed_s=1.0,
                time_to_goal_s=1.0,
                distance_travelled_m=2.0,
                average_speed=2.0,
                message="reached",
            ),
            20,
        )
    )
    items.append(
        _item(
            "sim/log",
            5 * 50_000_000,
            message_class("foxglove.Log")(level=3, message="lockstep: no ack from 'control' for tick 5 within 10.0 s"),
            1,
        )
    )
    out = run_outcome(_log_with_metadata(tmp_path / "run.mcap", {"robot": "r"}, items))
    assert out["state"] == "succeeded" and out["success"] and out["time_s"] == 1.0 and out["distance_m"] == 2.0
    assert out["final_position"] == [2.0, 1.0], "the pose of the final status's stamp, not the last one recorded"
    assert len(out["trajectory"]["xy"]) == 21
    assert out["lockstep_warnings"] == 1, "a late module stepped past: the run depended on machine speed"
    with pytest.raises(RerunError, match="no mission/nav_status"):
        run_outcome(_log_with_metadata(tmp_path / "none.mcap", {"robot": "r"}, items[:30]))


def test_divergence_is_the_first_common_stamp_the_trajectories_are_apart():
    t = np.arange(0, 100, dtype=np.int64) * 50_000_000
    xy = np.stack([np.linspace(0, 10, 100), np.zeros(100)], axis=1)
    other = xy.copy()
    other[40:, 1] = np.linspace(0.0, 3.0, 60)  # leaves the line at stamp 40, 0.0508 m off at stamp 41
    d = divergence({"stamps_ns": t, "xy": xy}, {"stamps_ns": t[5:], "xy": other[5:]}, tolerance_m=0.05)
    assert d["matched"] == 95 and d["diverged"] and d["t_s"] == pytest.approx((41 - 5) * 0.05)
    assert d["original"] == xy[41].tolist() and d["new"] == other[41].tolist()
    assert d["max_separation_m"] == pytest.approx(3.0)
    same = divergence({"stamps_ns": t, "xy": xy}, {"stamps_ns": t, "xy": xy})
    assert same["diverged"] is False and same["max_separation_m"] == 0.0


# ----- end to end ----------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def nav_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    """A short recorded navigation run: goal 8 m ahead (reached within 3 m in about 1.5 s of sim time)."""
    out = tmp_path_factory.mktemp("nav")
    model = SpeedModel(["dirt", "vegetation"], seed=1).save(out / "model.pt")
    result = run_navigation(
        model=model.resolve(),
        start=[66.0, 30.0, 0.0],
        goal=[74.0, 30.0],
        beta=0.6,
        alpha=0.1,
        seed=0,
        robot="rerunorig",
        result_file=out / "orig.json",
        record=out / "orig.mcap",
        timeout_s=15.0,
        log_dir=str(out / "launch"),
        extra_sets=PATIENT_SIM,
    )
    assert result["ok"], result
    return out, result


def test_rerun_without_changes_reproduces_the_outcome_exactly(nav_run):
    out, original = nav_run
    assert original["early_lost_inputs"] == 0, "no tick of a fresh stack is handled without its inputs"
    res = _cli("log", "rerun", str(out / "orig.mcap"), "-o", str(out / "same.mcap"), "--json", timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads(res.stdout)
    a, b = report["original"], report["new"]
    assert a["state"] == original["state"] == "succeeded"
    assert a["final_position"] == original["final_position"], "the log's outcome is the mission's own"
    for key in ("state", "time_s", "distance_m", "average_speed", "final_position", "end_stamp_ns"):
        assert b[key] == a[key], key
    assert report["same_outcome"] and report["changes"] == []
    assert a["lockstep_warnings"] == b["lockstep_warnings"] == 0
    assert report["divergence"]["diverged"] is False and report["divergence"]["max_separation_m"] == 0.0
    assert report["divergence"]["matched"] > 20
    with open_log(out / "same.mcap") as reader:
        configs = bushwhack_metadata(reader)["configs"]
    assert configs["mission"]["params"]["goals"] == [[74.0, 30.0]] and configs["sim"]["params"]["seed"] == 0
    again = _cli("log", "rerun", str(out / "orig.mcap"), "-o", str(out / "same.mcap"))
    assert again.returncode == 2 and "exists" in again.stderr, "a re-run never overwrites a log"


@pytest.mark.slow
def test_rerun_with_another_beta_reports_both_outcomes_side_by_side(nav_run):
    out, _ = nav_run
    res = _cli(
        "log",
        "rerun",
        str(out / "orig.mcap"),
        "-o",
        str(out / "beta1.mcap"),
        "--set",
        "speedmap.beta=1.0",
        "--set",
        "speedmap.alpha=0.02",
        timeout=300,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    lines = res.stdout.splitlines()
    assert "changes: speedmap.beta=1.0 speedmap.alpha=0.02" in lines[1]
    assert lines[3].split() == ["original", "re-run"] and lines[4].startswith("outcome")
    with open_log(out / "beta1.mcap") as reader:
        params = bushwhack_metadata(reader)["configs"]["speedmap"]["params"]
    assert params["beta"] == 1.0 and params["alpha"] == 0.02
    cmp_ = _cli(
        "log", "compare", str(out / "orig.mcap"), str(out / "beta1.mcap"), "--topics", "speedmap/risk", "--json"
    )
    (risk,) = json.loads(cmp_.stdout)["topics"]
    assert risk["fields"]["beta"]["original"] == 0.6 and risk["fields"]["beta"]["new"] == 1.0


def test_counterfactual_inputs_take_the_goal_along_unless_covered():
    assert with_command_inputs(["sim/*"]) == ["sim/*", "mission/goal"]
    assert with_command_inputs(["sim/*", "mission/*"]) == ["sim/*", "mission/*"]
    assert with_command_inputs(["*"]) == ["*"]


@pytest.mark.slow
def test_counterfactual_controller_with_the_replayed_goal_repeats_the_original_commands(nav_run):
    """Only sensors and speed maps go in, yet a fresh controller with the original parameters drives
    exactly as the original did, tick by tick: the goal is replayed too, ahead of its tick."""
    out, _ = nav_run
    res = _cli(
        "log",
        "counterfactual",
        str(out / "orig.mcap"),
        "-o",
        str(out / "cf.mcap"),
        "--inputs",
        "sim/*",
        "speedmap/speed_map",
        "--module",
        "stack.control.node --params mppi.yaml",
        "--compare",
        "control/wheel_cmd",
        "mission/goal",
        "--lockstep",
        "--json",
        timeout=180,
    )
    assert res.returncode == 0, res.stderr[-3000:]
    report = json.loads(res.stdout)
    assert "mission/goal" in report["inputs"]
    rows = {r["topic"]: r for r in report["topics"]}
    cmd = rows["control/wheel_cmd"]
    assert cmd["matched"] > 20 and cmd["fields"]["left"]["original"] > 5.0, cmd
    assert cmd["identical"] == cmd["matched"] == cmd["original"], "every original command, in order"
    assert cmd["mean_abs_diff"] == {"left": 0.0, "right": 0.0}
