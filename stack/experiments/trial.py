"""Run a launch file as a subprocess for an experiment, and stop it when a condition holds.

Each run gets its own robot namespace and its own Zenoh hub port on loopback, so runs side by side
(the navigation benchmark runs trials in parallel) never hear each other.
"""

from __future__ import annotations

import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class LaunchRun:
    """A running `bushwhack launch`; its output lines are kept (and optionally echoed)."""

    launch_file: str
    sets: list[str]
    robot: str
    log_dir: str = "logs"
    echo: Callable[[str], None] | None = None
    lines: list[str] = field(default_factory=list)
    proc: subprocess.Popen | None = None
    hub: str = ""  # Zenoh hub endpoint; default: a free port on loopback

    def start(self) -> LaunchRun:
        self.hub = self.hub or f"tcp/127.0.0.1:{free_port()}"
        env = {**os.environ, "BW_ZENOH_HUB": self.hub}
        cmd = [
            sys.executable,
            "-m",
            "stack.cli",
            "launch",
            self.launch_file,
            "--robot",
            self.robot,
            "--quiet",
            "--log-dir",
            self.log_dir,
        ]
        for s in self.sets:
            cmd += ["--set", s]
        self.proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=env, start_new_session=True
        )
        threading.Thread(target=self._read, daemon=True).start()
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            self.lines.append(line)
            if self.echo is not None:
                self.echo(line)

    def saw(self, text: str) -> bool:
        return any(text in line for line in self.lines)

    def wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Wait for `done()` (True), the launch ending by itself, or the timeout (False)."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if done():
                return True
            if self.proc is not None and self.proc.poll() is not None:
                return done()
            time.sleep(0.1)
        return False

    def stop(self, timeout_s: float = 10.0) -> int:
        """SIGINT (as Ctrl-C) → the launcher stops every module; SIGKILL the group if it hangs."""
        if self.proc is None:
            return 0
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait(5)
        return self.proc.returncode


def yaml_value(value: object) -> str:
    """A Python value as the YAML text `--set` takes (lists without spaces)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (list, tuple)):
        return "[" + ",".join(yaml_value(v) for v in value) + "]"
    return str(value)


AUTO_BETA = "auto"


def beta_sets(beta: float | str) -> list[str]:
    """Launch overrides for a fixed β, or for online β ("auto": the speed map's online_beta bounds,
    starting from its configured β)."""
    return ["speedmap.online_beta.enabled=true"] if beta == AUTO_BETA else [f"speedmap.beta={beta}"]


def lost_input_tick(line: str) -> int | None:
    """The tick of a 'lockstep: inputs announced for tick N did not arrive' warning, else None."""
    match = re.search(r"announced for tick (\d+) did not arrive", line)
    return int(match.group(1)) if match else None


def unclean_line(line: str) -> bool:
    """A launch output line saying the lockstep run was not the reproducible one: the simulator stepped
    on without a participant, a module was restarted mid-run, or a node handled a tick without an input
    it was told of (at any tick: the tick-0 handshake proves every route lockstep uses, and a slow
    module is waited for, so an input is lost only when something is wrong)."""
    if "WARNING" in line and "lockstep: " in line:
        return True
    return "restart " in line and "/" in line and " in " in line


def run_navigation(
    *,
    model: Path,
    start: list[float],
    goal: list[float],
    beta: float | str,
    alpha: float,
    seed: int,
    robot: str,
    result_file: Path,
    world: str = "worlds/default.yaml",
    record: Path | None = None,
    timeout_s: float = 40.0,
    wall_timeout_s: float = 300.0,
    extra_sets: list[str] | None = None,
    echo: Callable[[str], None] | None = None,
    log_dir: str = "logs",
    launch_file: str | None = None,
) -> dict:
    """One navigation trial with the full multi-process stack in lockstep; returns its result.
    Launch file: `launch_file`, else nav.yaml when recording and nav_bench.yaml when not."""
    import json

    result_file.unlink(missing_ok=True)
    sets = [
        f"speedmap.model_path={model}",
        *beta_sets(beta),
        f"speedmap.alpha={alpha}",
        f"sim.start={yaml_value(start)}",
        f"sim.seed={seed}",
        f"sim.world={world}",
        f"mission.goals={yaml_value([goal])}",
        f"mission.timeout={timeout_s}",
        f"mission.result_file={result_file}",
        *(extra_sets or []),
    ]
    if record is not None:
        sets.append(f"recorder.output={record}")
    launch_file = launch_file or ("nav.yaml" if record is not None else "nav_bench.yaml")
    run = LaunchRun(launch_file, sets, robot, log_dir, echo).start()
    t0 = time.monotonic()
    finished = run.wait_until(result_file.exists, wall_timeout_s)
    code = run.stop()
    wall = time.monotonic() - t0
    if not finished:
        tail = "\n".join(run.lines[-15:])
        return {
            "ok": False,
            "error": f"no result within {wall_timeout_s:.0f} s (launch exit {code})",
            "tail": tail,
            "wall_s": wall,
        }
    result = json.loads(result_file.read_text())
    result.update(
        ok=True,
        wall_s=wall,
        launch_exit=code,
        lockstep_warnings=[line for line in run.lines if unclean_line(line)],
        early_lost_inputs=sum(1 for line in run.lines if lost_input_tick(line) is not None),
    )
    return result


@dataclass(frozen=True)
class TrialSpec:
    """One navigation trial: a (world, route, seed) triple under one β, and where its files go.

    `run_trial(spec)` runs it and returns the result record; the benchmark builds one spec per trial,
    so any runner (threads here; a cluster later) only needs this pair."""

    world: str  # world file (absolute path, or under configs/)
    world_name: str  # label in the results (e.g. the generator seed)
    route: str
    start: tuple[float, float, float]
    goal: tuple[float, float]
    seed: int  # simulator seed: bushes, sensor noise
    beta: float | str  # fixed β, or AUTO_BETA
    alpha: float
    model: str  # speed model file (absolute path)
    robot: str  # namespace, unique among trials running at the same time
    out_dir: str  # result file, launch logs
    timeout_s: float = 40.0  # sim seconds
    reference_time_s: float | None = None  # t_ref for SCT (sim.worldgen.route_reference_time)
    extra_sets: tuple[str, ...] = ()
    launch_file: str | None = None  # default: nav_bench.yaml (nav.yaml when recording)
    record: str | None = None  # MCAP file to record the trial to
    variant: str | None = None  # stack variant (stack/experiments/variants.py), set through resets


# A busy machine must slow a trial down, never change it: wait long for modules to start and for acks.
PATIENT_LOCKSTEP_SETS = ("sim.participant_timeout_s=300", "sim.lockstep_timeout_s=120")


def run_trial(spec: TrialSpec) -> dict:
    """Run one trial (the full stack in lockstep) and return its record: the spec's keys, success, time,
    distance, average speed, final true position, wall time, and an error when the run itself failed —
    including a lockstep that stepped on without a participant (then it was not the reproducible trial)."""
    out = Path(spec.out_dir)
    res = run_navigation(
        model=Path(spec.model),
        start=list(spec.start),
        goal=list(spec.goal),
        beta=spec.beta,
        alpha=spec.alpha,
        seed=spec.seed,
        robot=spec.robot,
        result_file=out / "trials" / f"{spec.robot}.json",
        world=spec.world,
        record=Path(spec.record) if spec.record else None,
        timeout_s=spec.timeout_s,
        extra_sets=[*PATIENT_LOCKSTEP_SETS, *spec.extra_sets],
        log_dir=str(out / "launch"),
        launch_file=spec.launch_file,
    )
    if spec.record and Path(spec.record).exists():  # Foxglove: the layout for this trial's namespace
        from stack.foxglove.layout import write_layout_beside

        write_layout_beside(spec.record)
    if res.get("ok") and res.get("lockstep_warnings"):
        res.update(ok=False, error=f"not a clean lockstep run: {res['lockstep_warnings'][0].strip()}")
    return trial_record(spec, res)


def trial_record(spec: TrialSpec, res: dict) -> dict:
    """A trial's record in results.json from its spec and what its run returned (fresh launch or serving
    stack; the stack's counters are None for a fresh launch)."""
    final = res.get("results", [{}])[-1] if res.get("results") else {}
    stats = res.get("stats") or {}
    return {
        "world": spec.world_name,
        "route": spec.route,
        "seed": spec.seed,
        "beta": spec.variant if spec.variant else spec.beta,
        "variant": spec.variant,
        "risk_beta": spec.beta,
        "model": spec.model,
        "ok": res.get("ok", False),
        "success": res.get("state") == "succeeded",
        "time_s": final.get("time_s"),
        "distance_m": final.get("distance_m"),
        "average_speed": final.get("average_speed"),
        "reference_time_s": spec.reference_time_s,
        "final_position": res.get("final_position"),
        "map_accuracy": res.get("map_accuracy"),  # the mission's mean of mapping/map_quality (None: no maps)
        "seen_fraction": res.get("seen_fraction"),
        "left_world": bool(res.get("left_world", False)),  # the vehicle left the world or fell (sim/boundary.py)
        "early_lost_inputs": res.get("early_lost_inputs"),
        "wall_s": res.get("wall_s"),
        "error": res.get("error"),
        "ticks": stats.get("ticks"),
        "sim_s": stats.get("sim_s"),
        "messages": stats.get("published"),
        "wheel_commands": stats.get("wheel_commands"),
        "overhead_s": res.get("overhead_s"),
        "stack_trial": res.get("stack_trial"),
        "attempts": res.get("attempts", 1),
        "retried_because": res.get("retried_because"),
    }
