"""Closed-loop re-run of a recorded run: "would the robot have reached the goal with β = 0.9?".

The launcher records in every log's "bushwhack" metadata which launch file ran and each module's
effective parameters (world, seed and start pose of the sim, the mission's goals, the speed map's
model and β, ...). A re-run starts that launch file again through the experiment trial machinery
(its own namespace and Zenoh hub, lockstep as the launch file says), with `--set` overrides that
restore every recorded parameter the launch file now gives differently, then the user's changes,
and records to a new file. The two runs' outcomes (from each log's mission/nav_status and
sim/ground_truth) are reported side by side with the point where the true trajectories part.
"""

from __future__ import annotations

import math
import shlex
import tempfile
import uuid
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
import yaml

from stack.config import ConfigError, parse_override
from stack.record.patterns import topic_path
from stack.record.reading import bushwhack_metadata, decode, iter_messages, open_log

# Per-run plumbing the re-run sets itself; restoring the original's would overwrite its files.
RUN_OWN_KEYS = {("recorder", "output"), ("mission", "result_file"), ("mission", "exit_when_done")}
STATUS, TRUE_POSE = "mission/nav_status", "sim/ground_truth"
# A late module is stepped past after these (configs/sim.yaml), or a node handled a tick without an input
# it was told of (stack/runtime/node.py LOST_INPUT_S): the run is then no longer reproducible.
# The re-run waits longer, so a loaded machine slows it down instead of changing it.
PATIENT_SIM = ["sim.participant_timeout_s=600.0", "sim.lockstep_timeout_s=300.0"]
LOCKSTEP_TROUBLE = ("lockstep: no ack from", "lockstep: starting without", "did not arrive")
DIVERGENCE_M = 0.05
_STATES = {0: "idle", 1: "active", 2: "succeeded", 3: "failed_timeout", 4: "aborted"}


class RerunError(ValueError):
    """The log cannot be re-run; the message names the file (and field) and the reason."""


@dataclass
class Scenario:
    """What the log says was run: launch file and each module's effective parameters."""

    log: Path
    launch_file: Path
    configs: dict[str, dict[str, Any]]
    robot: str = ""
    seeds: dict[str, Any] = field(default_factory=dict)


def load_scenario(log: str | Path) -> Scenario:
    log = Path(log)
    with open_log(log) as reader:
        meta = bushwhack_metadata(reader)
    if not meta:
        raise RerunError(f"'{log}': no 'bushwhack' metadata record (not written by the Bushwhack recorder)")
    recorded = meta.get("launch_file", "")
    if not recorded:
        raise RerunError(
            f"'{log}': metadata field launch_file is empty (the run was not started with "
            f"'bushwhack launch', so its scenario is unknown)"
        )
    configs = meta.get("configs")
    if not isinstance(configs, dict) or not configs:
        raise RerunError(f"'{log}': metadata field configs is missing or not a JSON object")
    launch_file = Path(recorded)
    if not launch_file.exists():
        from stack.launcher.spec import LAUNCH_DIR

        local = LAUNCH_DIR / launch_file.name  # a log from another checkout: the same file of this one
        if not local.exists():
            raise RerunError(f"'{log}': metadata launch_file '{recorded}' does not exist here (nor {local})")
        launch_file = local
    params = {mid: (c.get("params") if isinstance(c, dict) else None) for mid, c in configs.items()}
    if bad := [mid for mid, p in params.items() if not isinstance(p, dict)]:
        raise RerunError(f"'{log}': metadata configs.{bad[0]}.params is missing or not an object")
    seeds = meta.get("seeds") if isinstance(meta.get("seeds"), dict) else {}
    return Scenario(
        log, launch_file, cast(dict[str, dict[str, Any]], params), meta.get("robot", ""), cast(dict[str, Any], seeds)
    )


def yaml_text(value: Any) -> str:
    """A value as `--set` text that parses back to the same value (floats keep a '.', e.g. 1.0e-05)."""
    text = yaml.safe_dump(value, default_flow_style=True, width=math.inf).strip()
    return text.removesuffix("...").strip()


def _differences(
    recorded: dict[str, Any], current: dict[str, Any], prefix: str = ""
) -> tuple[list[tuple[str, Any]], list[str]]:
    """(dotted keys whose recorded value differs from the current one, keys only the current has)."""
    changed: list[tuple[str, Any]] = []
    unrecorded: list[str] = []
    for key, value in recorded.items():
        now = current.get(key)
        if isinstance(value, dict) and isinstance(now, dict):
            c, u = _differences(value, now, f"{prefix}{key}.")
            changed += c
            unrecorded += u
        elif key not in current or now != value:
            changed.append((prefix + key, value))
    unrecorded += [prefix + k for k in current if k not in recorded]
    return changed, unrecorded


def restore_overrides(scenario: Scenario) -> tuple[list[str], list[str]]:
    """`module.param=value` overrides that give the launch file the recorded parameters, and notes
    on what cannot be restored (modules or keys the recording does not know)."""
    from stack.launcher.spec import load_launch

    try:
        spec = load_launch(scenario.launch_file, check_modules=False)
    except ConfigError as e:
        raise RerunError(f"'{scenario.log}': its launch file does not load: {e}") from None
    current = {mid: c["params"] for mid, c in spec.provenance()["configs"].items()}
    sets, notes = [], []
    for mid, recorded in scenario.configs.items():
        if mid not in current:
            notes.append(f"module '{mid}' of the recorded run is not in {scenario.launch_file.name}: not started")
            continue
        changed, unrecorded = _differences(recorded, current[mid])
        sets += [f"{mid}.{key}={yaml_text(value)}" for key, value in changed if (mid, key) not in RUN_OWN_KEYS]
        notes += [f"{mid}.{key} was not recorded: the launch file's value is used" for key in unrecorded]
    notes += [
        f"module '{mid}' was not in the recorded run: started as the launch file says"
        for mid in current
        if mid not in scenario.configs
    ]
    return sets, notes


def module_swap_file(launch_file: Path, swaps: list[str], path: Path, module_ids: set[str]) -> Path:
    """A launch file that includes the original and replaces modules' entry points ('ID=module args')."""
    entries = []
    for text in swaps:
        mid, sep, what = text.partition("=")
        words = shlex.split(what)
        if not sep or not mid.strip() or not words:
            raise RerunError(f"--module '{text}': expected ID=python.module [args], e.g. control=stack.control.node")
        if mid.strip() not in module_ids:
            raise RerunError(
                f"--module '{text}': {launch_file.name} has no module '{mid.strip()}' "
                f"(modules: {', '.join(sorted(module_ids))})"
            )
        entries.append({"id": mid.strip(), "module": words[0], "args": words[1:]})
    path.write_text(
        yaml.safe_dump(
            {
                "include": str(launch_file.resolve()),
                "description": f"re-run of {launch_file.name} with modules swapped",
                "modules": entries,
            },
            sort_keys=False,
        )
    )
    return path


# ----- outcomes ------------------------------------------------------------------------------------
def run_outcome(log: str | Path) -> dict[str, Any]:
    """How the run ended (its last mission/nav_status), where the robot truly was then, and its true
    trajectory up to that stamp: stamps [N] ns, xy [N, 2] m."""
    status, status_stamp = None, None
    stamps, xy = [], []

    late = 0

    def wanted(topic: str) -> bool:
        return topic_path(topic) in (STATUS, TRUE_POSE) or topic_path(topic).endswith("/log")

    for schema, channel, message in iter_messages(log, wanted):
        msg = decode(schema, message)
        if msg is None:
            continue
        if topic_path(channel.topic).endswith("/log"):
            late += any(text in getattr(msg, "message", "") for text in LOCKSTEP_TROUBLE)
        elif topic_path(channel.topic) == STATUS:
            status, status_stamp = msg, message.publish_time
        else:
            stamps.append(message.publish_time)
            xy.append((msg.pose.position.x, msg.pose.position.y))
    if status is None:
        raise RerunError(f"'{log}': no {STATUS} messages (no mission ran, so there is no outcome)")
    assert status_stamp is not None  # set together with status
    t = np.asarray(stamps, dtype=np.int64)
    p = np.asarray(xy, dtype=float).reshape(-1, 2)
    order = np.argsort(t, kind="stable")
    t, p = t[order], p[order]
    upto = t <= status_stamp
    t, p = t[upto], p[upto]
    state = _STATES.get(status.state, str(status.state))
    return {
        "state": state,
        "success": state == "succeeded",
        "message": status.message,
        "time_s": status.time_to_goal_s if state == "succeeded" else status.elapsed_s,
        "distance_m": status.distance_travelled_m,
        "average_speed": status.average_speed,
        "final_position": p[-1].tolist() if len(p) else None,
        "end_stamp_ns": int(status_stamp),
        "lockstep_warnings": late,
        "trajectory": {"stamps_ns": t, "xy": p},
    }


def divergence(a: dict[str, np.ndarray], b: dict[str, np.ndarray], tolerance_m: float = DIVERGENCE_M) -> dict[str, Any]:
    """Where two true trajectories part: the first common stamp at which they are more than
    `tolerance_m` apart (seconds after the first common stamp), and their largest separation."""
    common, ia, ib = np.intersect1d(a["stamps_ns"], b["stamps_ns"], assume_unique=False, return_indices=True)
    if not len(common):
        return {"matched": 0, "diverged": None, "max_separation_m": None}
    gap = np.linalg.norm(a["xy"][ia] - b["xy"][ib], axis=1)
    out: dict[str, Any] = {
        "matched": int(len(common)),
        "tolerance_m": tolerance_m,
        "max_separation_m": float(gap.max()),
    }
    apart = np.flatnonzero(gap > tolerance_m)
    out["diverged"] = bool(len(apart))
    if len(apart):
        k = int(apart[0])
        out.update(
            t_s=float((common[k] - common[0]) * 1e-9),
            original=a["xy"][ia[k]].tolist(),
            new=b["xy"][ib[k]].tolist(),
            separation_m=float(gap[k]),
        )
    return out


def public(outcome: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in outcome.items() if k != "trajectory"}


# ----- the re-run ----------------------------------------------------------------------------------
def plan_rerun(
    log: str | Path,
    output: str | Path,
    changes: list[str],
    swaps: list[str] | None = None,
    result_file: Path | None = None,
) -> dict[str, Any]:
    """Everything the re-run will start, checked (the launch file loads with every override)."""
    from stack.launcher.spec import load_launch

    scenario = load_scenario(log)
    output = Path(output)
    if output.resolve() == Path(log).resolve():
        raise RerunError(f"-o {output}: that is the log being re-run; give a new file")
    if output.exists():
        raise RerunError(f"-o {output}: the file exists (a re-run never overwrites a log)")
    for text in changes:
        try:
            key, _ = parse_override(text)
        except ConfigError as e:
            raise RerunError(f"--set {e}") from None
        except yaml.YAMLError as e:
            problem = getattr(e, "problem", None) or "not YAML"
            raise RerunError(f"--set '{text}': the value is not valid YAML ({problem})") from None
        if "." not in key:
            raise RerunError(f"--set '{text}': expected MODULE.PARAM=VALUE, e.g. speedmap.beta=0.9")
    restored, notes = restore_overrides(scenario)
    launch_file = scenario.launch_file
    try:
        present = {m.id for m in load_launch(launch_file, check_modules=False).modules}
    except ConfigError as e:
        raise RerunError(f"{e}") from None
    for needed in ("sim", "recorder", "mission"):
        if needed not in present:
            raise RerunError(
                f"'{log}': launch file {launch_file.name} has no '{needed}' module, so a "
                f"closed-loop re-run cannot drive, record and judge it"
            )
    if swaps:
        output.parent.mkdir(parents=True, exist_ok=True)
        launch_file = module_swap_file(launch_file, swaps, output.with_suffix(".launch.yaml"), present)
    result_file = result_file or Path(tempfile.gettempdir()) / f"bw_rerun_{uuid.uuid4().hex[:8]}.json"
    own = [
        f"recorder.output={output}",
        f"mission.result_file={result_file}",
        "mission.exit_when_done=true",
        *PATIENT_SIM,
    ]
    sets = [*restored, *changes, *own]
    try:
        # entry points are looked up only for swapped-in modules (finding sim.node imports pybullet)
        spec = load_launch(launch_file, sets, check_modules=bool(swaps))
    except ConfigError as e:
        raise RerunError(f"{e}") from None
    mission_timeout = float(spec.provenance()["configs"]["mission"]["params"].get("timeout", 40.0) or 40.0)
    return {
        "scenario": scenario,
        "launch_file": launch_file,
        "restored": restored,
        "changes": list(changes),
        "swaps": list(swaps or []),
        "sets": sets,
        "notes": notes,
        "output": output,
        "result_file": result_file,
        "mission_timeout_s": mission_timeout,
    }


def run_rerun(
    log: str | Path,
    output: str | Path,
    changes: list[str] | None = None,
    swaps: list[str] | None = None,
    *,
    tolerance_m: float = DIVERGENCE_M,
    wall_timeout_s: float | None = None,
    echo: Callable[[str], None] | None = None,
    say: Callable[[str], None] | None = None,
) -> dict[str, Any]:
    """Re-run LOG's scenario with `changes` (module.param=value) and module `swaps`, record it to
    `output`, and return both outcomes and the divergence of the true trajectories."""
    from stack.experiments.trial import LaunchRun

    plan = plan_rerun(log, output, changes or [], swaps)
    output, result_file = cast(Path, plan["output"]), cast(Path, plan["result_file"])
    output.parent.mkdir(parents=True, exist_ok=True)
    original = run_outcome(log)
    say = say or (lambda _text: None)
    robot = "rerun" + uuid.uuid4().hex[:8]
    say(
        f"rerun: {plan['launch_file'].name} in namespace {robot}, {len(plan['restored'])} recorded parameters "
        f"restored, changes: {' '.join(plan['changes'] + plan['swaps']) or 'none'}"
    )
    for note in plan["notes"]:
        say(f"rerun: note: {note}")
    timeout = wall_timeout_s or 120.0 + 10.0 * plan["mission_timeout_s"]

    def show(line: str) -> None:
        if echo is not None:
            echo(line)
        elif line.startswith("[mission]") or "failed" in line or "Traceback" in line:
            say("    " + line)

    run = LaunchRun(str(plan["launch_file"]), plan["sets"], robot, str(output.parent), show).start()
    try:
        finished = run.wait_until(result_file.exists, timeout)
    finally:
        code = run.stop()
    if not finished:
        raise RuntimeError(
            f"rerun: the mission did not end within {timeout:.0f} s (launch exit {code}):\n"
            + "\n".join(run.lines[-15:])
        )
    result_file.unlink(missing_ok=True)
    if not output.exists():
        raise RuntimeError(f"rerun: the recorder wrote no {output} (launch exit {code})")
    new = run_outcome(output)
    return {
        "original_log": str(log),
        "new_log": str(output),
        "launch_file": str(plan["launch_file"]),
        "namespace": robot,
        "changes": plan["changes"],
        "swaps": plan["swaps"],
        "restored": plan["restored"],
        "notes": plan["notes"],
        "original": public(original),
        "new": public(new),
        "same_outcome": original["state"] == new["state"] and original["final_position"] == new["final_position"],
        "divergence": divergence(original["trajectory"], new["trajectory"], tolerance_m),
    }


def format_rerun(report: dict[str, Any]) -> str:
    a, b = report["original"], report["new"]

    def pos(p: list[float] | None) -> str:
        return "-" if p is None else f"({p[0]:.2f}, {p[1]:.2f})"

    rows = [
        ("outcome", a["state"], b["state"]),
        ("time s", f"{a['time_s']:.2f}", f"{b['time_s']:.2f}"),
        ("distance m", f"{a['distance_m']:.2f}", f"{b['distance_m']:.2f}"),
        ("average speed m/s", f"{a['average_speed']:.2f}", f"{b['average_speed']:.2f}"),
        ("final position m", pos(a["final_position"]), pos(b["final_position"])),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max([len(r[1]) for r in rows] + [len("original")])
    lines = [
        f"original: {report['original_log']}",
        f"re-run:   {report['new_log']}  (changes: {' '.join(report['changes'] + report['swaps']) or 'none'})",
        "",
        f"{'':<{w0}}  {'original':<{w1}}  re-run",
    ]
    lines += [f"{name:<{w0}}  {x:<{w1}}  {y}" for name, x, y in rows]
    d = report["divergence"]
    if not d["matched"]:
        lines.append("trajectories: no common stamps to compare")
    elif d["diverged"]:
        lines.append(
            f"trajectories part at t = {d['t_s']:.2f} s (more than {d['tolerance_m']:g} m apart): "
            f"{pos(d['original'])} vs {pos(d['new'])}; largest separation {d['max_separation_m']:.2f} m"
        )
    else:
        lines.append(
            f"trajectories identical within {d['tolerance_m']:g} m over {d['matched']} common stamps "
            f"(largest separation {d['max_separation_m']:.3g} m)"
        )
    if report["same_outcome"]:
        lines.append("same outcome and final position as the original")
    for side, name in ((a, "original"), (b, "re-run")):
        if side.get("lockstep_warnings"):
            lines.append(
                f"note: the {name} logged {side['lockstep_warnings']} lockstep warnings (a late module "
                f"stepped past, or an input lost): that run depended on machine speed"
            )
    return "\n".join(lines)
