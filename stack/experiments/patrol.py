"""`bushwhack experiment patrol`: a long mission — many goals in sequence, in lockstep — with and without
absolute position fixes, and how far the estimate strays from the truth over time.

The goals are a world file's route start and goal points (distinct within the goal tolerance, in route
order), visited lap after lap until there are `--goals` of them (default: at least 20 goals and 1 km
of straight-line legs). Each run is one launch of launch/patrol.yaml (the navigation stack, recording
only poses, fixes and the mission's status), the mission going on past a timed-out goal. Per run: each
goal's outcome, goals reached, whether the vehicle left the world, and the estimate's position error
against the truth at every estimator pose (p50 / p95 / max over the run). One figure shows the error
over time of every run (fixes on / RTK / off). docs/long-missions.md
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stack.experiments.trial import PATIENT_LOCKSTEP_SETS, LaunchRun, lost_input_tick, unclean_line, yaml_value

FIX_MODES = {"on": "standard", "rtk": "rtk", "off": "none"}  # --fixes → sim.gnss
MIN_GOALS = 20
MIN_LENGTH_M = 1000.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="worlds/default.yaml", help="world file (its routes' end points are the goals)")
    p.add_argument(
        "--goals",
        type=int,
        default=0,
        help=f"goals in the patrol (default: at least {MIN_GOALS} and {MIN_LENGTH_M:g} m of legs)",
    )
    p.add_argument(
        "--fixes",
        default="on,off",
        help="comma list of runs: on (GNSS, metre-level), rtk (centimetre-level), off (dead reckoning); default on,off",
    )
    p.add_argument("--model", help="speed model file; default: collect and train one first (into --out)")
    p.add_argument("--timeout", type=float, default=60.0, help="sim seconds per goal (default 60)")
    p.add_argument("--seed", type=int, default=0, help="simulator seed")
    p.add_argument("--beta", type=float, default=0.6)
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--collect-s", type=float, default=180.0, help="data collection when no --model (sim s)")
    p.add_argument("--out", default="logs/patrol", help="output folder (default logs/patrol)")
    p.add_argument("--set", action="append", default=[], metavar="MODULE.PARAM=VALUE", help="launch overrides")
    p.add_argument(
        "--replay",
        metavar="MCAP",
        help="no new run: re-estimate a recorded patrol's sensors with each --fixes mode (open loop)",
    )
    p.add_argument("--json", action="store_true")


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


# ----- goals -----------------------------------------------------------------------------------------
def patrol_route(
    world_file: str, goals: int = 0, tolerance: float = 3.0
) -> tuple[tuple[float, float, float], list[tuple[float, float]]]:
    """(start pose, goals): the first route's start, then the routes' distinct end points lap after lap.
    `goals` 0: until there are at least MIN_GOALS goals and MIN_LENGTH_M m of straight legs."""
    from sim.config import load_world_config

    cfg = load_world_config(world_file)
    if not cfg.routes:
        raise ValueError(f"{world_file}: routes: a patrol needs a world with routes (their end points are the goals)")
    points: list[tuple[float, float]] = []
    for route in cfg.routes:
        for point in ((route.start[0], route.start[1]), (route.goal[0], route.goal[1])):
            if all(math.hypot(point[0] - q[0], point[1] - q[1]) > tolerance for q in points):
                points.append((float(point[0]), float(point[1])))
    if len(points) < 2:
        raise ValueError(f"{world_file}: routes: fewer than two distinct end points")
    start = cfg.routes[0].start
    out: list[tuple[float, float]] = []
    here, length, i = (start[0], start[1]), 0.0, 1  # points[0] is the start
    while (len(out) < goals) if goals > 0 else (len(out) < MIN_GOALS or length < MIN_LENGTH_M):
        point = points[i % len(points)]
        length += math.hypot(point[0] - here[0], point[1] - here[1])
        out.append(point)
        here, i = point, i + 1
    return (float(start[0]), float(start[1]), float(start[2])), out


def legs_length(start: tuple[float, float, float], goals: list[tuple[float, float]]) -> float:
    """Straight-line length (m) from the start through every goal."""
    pts = np.array([start[:2], *goals], dtype=float)
    return float(np.hypot(*np.diff(pts, axis=0).T).sum())


# ----- the error over time ---------------------------------------------------------------------------
@dataclass(frozen=True)
class ErrorSeries:
    """The estimate's position error against the truth at each estimator pose."""

    t_s: np.ndarray  # [N] s since the first pose
    error_m: np.ndarray  # [N]
    std_m: np.ndarray  # [N] the estimator's own 1-σ (sqrt of the larger of P_xx, P_yy), NaN when not recorded

    def stats(self) -> dict:
        e = self.error_m
        if e.size == 0:
            return {"p50": None, "p95": None, "max": None, "samples": 0}
        return {
            "p50": float(np.percentile(e, 50)),
            "p95": float(np.percentile(e, 95)),
            "max": float(e.max()),
            "samples": int(e.size),
        }


def error_series(log: Path) -> ErrorSeries:
    """estimation/pose against sim/ground_truth (interpolated at the pose stamps) from a patrol's MCAP."""
    from stack.msgs.catalog import split_key
    from stack.msgs.geometry import pose_from_msg
    from stack.record.reading import decode, iter_messages

    truth: list[tuple[int, float, float]] = []
    estimate: list[tuple[int, float, float]] = []
    spread: dict[int, float] = {}
    for schema, channel, message in iter_messages(log):
        parsed = split_key(channel.topic)
        path = parsed[1] if parsed else channel.topic
        if path not in ("sim/ground_truth", "estimation/pose", "estimation/pose_covariance"):
            continue
        msg = decode(schema, message)
        if msg is None:
            continue
        if path == "estimation/pose_covariance":
            cov = list(msg.covariance)
            if len(cov) == 9:
                spread[int(msg.stamp_ns)] = math.sqrt(max(cov[0], cov[4], 0.0))
            continue
        stamp = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
        x, y, _ = pose_from_msg(msg)
        (truth if path == "sim/ground_truth" else estimate).append((stamp, x, y))
    if not truth or not estimate:
        return ErrorSeries(np.zeros(0), np.zeros(0), np.zeros(0))
    tr = np.array(sorted(truth), dtype=float)
    es = np.array(sorted(estimate), dtype=float)
    es = es[(es[:, 0] >= tr[0, 0]) & (es[:, 0] <= tr[-1, 0])]
    tx = np.interp(es[:, 0], tr[:, 0], tr[:, 1])
    ty = np.interp(es[:, 0], tr[:, 0], tr[:, 2])
    error = np.hypot(es[:, 1] - tx, es[:, 2] - ty)
    std = np.array([spread.get(int(s), math.nan) for s in es[:, 0]])
    return ErrorSeries((es[:, 0] - es[0, 0]) * 1e-9, error, std)


# ----- re-estimating a recorded patrol -----------------------------------------------------------------
def replay_estimate(log: Path, fixes: str, seed: int = 0, vehicle: str = "vehicle/warthog.yaml") -> ErrorSeries:
    """The estimator (stack.estimation.filter, configs/estimation.yaml) run again on a recorded patrol's
    sim/imu, sim/wheels and sim/odom, with fixes `off` (dead reckoning), or `on` / `rtk`: fixes made anew
    from the recorded truth by the simulator's receiver model (sim.gnss, the vehicle file's parameters in
    that mode, its own stream of `seed`). Open loop: the trajectory is the recorded one, whatever the
    estimate would have made the controller do. Samples are fed in stamp order (IMU before wheels), each
    fix once its delivery time has passed, as the node does."""
    from sim.config import load_vehicle_config, replace
    from sim.gnss import make_receiver
    from stack.estimation.config import load_estimation_config
    from stack.estimation.filter import StateEstimator
    from stack.msgs.catalog import split_key
    from stack.msgs.geometry import pose_from_msg
    from stack.record.reading import decode, iter_messages

    samples: list[tuple[int, int, tuple]] = []
    truth: list[tuple[int, float, float, float]] = []
    start = None
    for schema, channel, message in iter_messages(log):
        parsed = split_key(channel.topic)
        path = parsed[1] if parsed else channel.topic
        if path not in ("sim/imu", "sim/wheels", "sim/odom", "sim/ground_truth"):
            continue
        msg = decode(schema, message)
        if msg is None:
            continue
        if path == "sim/imu":
            a, w = msg.linear_acceleration, msg.angular_velocity
            samples.append((msg.stamp_ns, 0, ((a.x, a.y, a.z), (w.x, w.y, w.z))))
        elif path == "sim/wheels":
            samples.append((msg.stamp_ns, 1, (list(msg.wheel_speeds),)))
        else:
            stamp = msg.timestamp.seconds * 1_000_000_000 + msg.timestamp.nanos
            x, y, yaw = pose_from_msg(msg)
            if path == "sim/ground_truth":
                truth.append((stamp, x, y, msg.pose.position.z))
            elif start is None:
                start = (stamp, x, y, yaw)
    if start is None or not truth or not samples:
        raise ValueError(
            f"{log}: needs sim/odom, sim/imu, sim/wheels and sim/ground_truth (record them: launch/patrol.yaml)"
        )
    tr = np.array(sorted(truth), dtype=float)
    cfg = load_estimation_config()
    geometry = load_vehicle_config(vehicle)
    receiver = None
    if fixes != "off":
        gnss = replace(geometry.sensors.gnss, mode=FIX_MODES[fixes])
        from sim.config import load_world_config

        receiver = make_receiver(gnss, tuple(load_world_config("worlds/default.yaml").classes), seed)
    est = StateEstimator(cfg.filter, geometry.wheel_radius, replace(cfg.fixes, enabled=fixes != "off"))
    est.reset(start[1], start[2], start[3], start[0])
    period = int(round(1e9 / geometry.sensors.gnss.rate_hz))
    next_fix = (start[0] // period + 1) * period
    out: list[tuple[int, float, float, float]] = []
    for stamp, kind, data in sorted(samples, key=lambda e: (e[0], e[1])):
        if stamp <= start[0]:
            continue
        if receiver is not None:
            while next_fix <= stamp:  # the receiver measures the (interpolated) truth at its own times
                position = np.array([np.interp(next_fix, tr[:, 0], tr[:, k]) for k in (1, 2, 3)])
                receiver.measure(next_fix, position, 0)  # (no canopy: the ground class is not recorded)
                next_fix += period
            for fix in receiver.deliver(stamp):
                v = fix.std_xy**2
                est.fix(fix.stamp_ns, float(fix.position[0]), float(fix.position[1]), (v, 0.0, v))
        if kind == 0:
            est.imu(stamp, *data)
        else:
            est.wheels(stamp, *data)
            out.append((stamp, est.x, est.y, math.sqrt(max(est.p_xx, est.p_yy))))
    es = np.array(out, dtype=float)
    es = es[(es[:, 0] >= tr[0, 0]) & (es[:, 0] <= tr[-1, 0])]
    error = np.hypot(
        es[:, 1] - np.interp(es[:, 0], tr[:, 0], tr[:, 1]), es[:, 2] - np.interp(es[:, 0], tr[:, 0], tr[:, 2])
    )
    return ErrorSeries((es[:, 0] - es[0, 0]) * 1e-9, error, es[:, 3])


# ----- one run ---------------------------------------------------------------------------------------
def run_patrol(
    *,
    fixes: str,
    model: Path,
    world: str,
    start: tuple[float, float, float],
    goals: list[tuple[float, float]],
    out: Path,
    seed: int = 0,
    timeout_s: float = 60.0,
    beta: float = 0.6,
    alpha: float = 0.1,
    extra_sets: list[str] | None = None,
    echo=None,
) -> dict:
    """One patrol with fixes `on`, `rtk` or `off`; returns its report (see the module docstring)."""
    if fixes not in FIX_MODES:
        raise ValueError(f"--fixes: unknown mode '{fixes}' (known: {', '.join(FIX_MODES)})")
    out.mkdir(parents=True, exist_ok=True)
    log, result_file = out / f"patrol_{fixes}.mcap", out / f"patrol_{fixes}.json"
    log.unlink(missing_ok=True)
    result_file.unlink(missing_ok=True)
    sets = [
        f"speedmap.model_path={model}",
        f"speedmap.beta={beta}",
        f"speedmap.alpha={alpha}",
        f"sim.start={yaml_value(list(start))}",
        f"sim.seed={seed}",
        f"sim.world={world}",
        f"sim.gnss={FIX_MODES[fixes]}",
        f"estimation.fixes.enabled={yaml_value(fixes != 'off')}",
        f"mission.goals={yaml_value([list(g) for g in goals])}",
        f"mission.timeout={timeout_s}",
        f"mission.result_file={result_file}",
        f"recorder.output={log}",
        *PATIENT_LOCKSTEP_SETS,
        *(extra_sets or []),
    ]
    wall_limit = 600.0 + 5.0 * timeout_s * len(goals)  # a stalled stack, not a slow machine
    run = LaunchRun("patrol.yaml", sets, f"patrol{fixes}{seed}", str(out / "launch"), echo).start()
    t0 = time.monotonic()
    finished = run.wait_until(result_file.exists, wall_limit)
    code = run.stop()
    wall = time.monotonic() - t0
    report: dict = {"fixes": fixes, "gnss": FIX_MODES[fixes], "log": str(log), "wall_s": wall, "launch_exit": code}
    if not finished:
        why = f"no result within {wall_limit:.0f} s" if wall >= wall_limit else f"the launch exited (code {code})"
        report.update(ok=False, error=f"{why} without a result", tail="\n".join(run.lines[-15:]))
        return report
    result = json.loads(result_file.read_text())
    per_goal = [
        {"index": i, "goal": r["goal"], "outcome": r["outcome"], "time_s": r["time_s"], "distance_m": r["distance_m"]}
        for i, r in enumerate(result.get("results", []))
    ]
    series = error_series(log)
    np.savez_compressed(out / f"patrol_{fixes}_error.npz", t_s=series.t_s, error_m=series.error_m, std_m=series.std_m)
    reached = sum(1 for g in per_goal if g["outcome"] == "reached")
    report.update(
        ok=True,
        state=result.get("state"),
        goals=len(goals),
        goals_reached=reached,
        goals_reached_fraction=reached / len(goals) if goals else None,
        per_goal=per_goal,
        left_world=bool(result.get("left_world", False)),
        message=result.get("message"),
        sim_s=float(series.t_s[-1]) if series.t_s.size else None,
        position_error_m=series.stats(),
        lockstep_warnings=[line for line in run.lines if unclean_line(line)][:5],
        lost_inputs=sum(1 for line in run.lines if lost_input_tick(line) is not None),
        fixes_refused_warnings=sum(1 for line in run.lines if "sim/gnss fix refused" in line),
    )
    return report


def plot_errors(runs: list[dict], out: Path, path: Path, replay: bool = False) -> Path | None:
    """The error over time of each run (from its saved series), one curve per run, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(9, 4))
    drawn = 0
    for r in runs:
        f = out / f"patrol_{r['fixes']}_error.npz"
        if not r.get("ok") or not f.exists():
            continue
        data = np.load(f)
        s = r["position_error_m"]
        label = f"fixes {r['fixes']}: p95 {s['p95']:.2f} m" + (
            "" if replay else f", {r['goals_reached']}/{r['goals']} goals"
        )
        ax.plot(data["t_s"] / 60.0, data["error_m"], lw=0.9, label=label)
        drawn += 1
    if not drawn:
        plt.close(fig)
        return None
    ax.set_xlabel("sim time (min)")
    ax.set_ylabel("position error |estimate − truth| (m)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    ax.set_title("patrol: the estimate's position error over time" + (" (re-estimated, open loop)" if replay else ""))
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run(args: argparse.Namespace) -> int:
    modes = [m.strip() for m in args.fixes.split(",") if m.strip()]
    unknown = [m for m in modes if m not in FIX_MODES]
    if not modes or unknown:
        print(f"error: --fixes: unknown mode(s) {unknown} (known: {', '.join(FIX_MODES)})", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.replay:
        return run_replay(args, modes, out)
    try:
        start, goals = patrol_route(args.world, args.goals)
    except Exception as e:  # a bad world file: ConfigError or ValueError, one line
        print(f"error: {e}", file=sys.stderr)
        return 2
    from stack.config import resolve_config_path

    world = str(resolve_config_path(args.world).resolve())
    if args.model:
        model = Path(args.model).resolve()
    else:
        from stack.experiments.nav import train_default_model

        model = train_default_model(out, args.world, args.collect_s, args.seed).resolve()
    _say(f"patrol: {len(goals)} goals, {legs_length(start, goals):.0f} m of legs, runs: {', '.join(modes)}")
    runs = []
    for mode in modes:
        _say(f"[{mode}] running (lockstep; {args.timeout:g} s per goal at most) ...")
        r = run_patrol(
            fixes=mode,
            model=model,
            world=world,
            start=start,
            goals=goals,
            out=out,
            seed=args.seed,
            timeout_s=args.timeout,
            beta=args.beta,
            alpha=args.alpha,
            extra_sets=args.set,
        )
        runs.append(r)
        if r.get("ok"):
            s = r["position_error_m"]
            _say(
                f"[{mode}] {r['goals_reached']}/{r['goals']} goals reached, error p50 {s['p50']:.2f} p95 "
                f"{s['p95']:.2f} max {s['max']:.2f} m over {r['sim_s'] or 0:.0f} s, left_world {r['left_world']}, "
                f"wall {r['wall_s']:.0f} s"
            )
        else:
            _say(f"[{mode}] ERROR {r.get('error')}\n{r.get('tail', '')}")
    figure = plot_errors(runs, out, out / "patrol_error.png")
    first = runs[0]
    report = {
        **{k: first.get(k) for k in ("fixes", "goals", "goals_reached", "position_error_m", "left_world", "ok")},
        "world": args.world,
        "start": list(start),
        "goal_points": [list(g) for g in goals],
        "legs_m": legs_length(start, goals),
        "seed": args.seed,
        "timeout_s": args.timeout,
        "runs": runs,
        "figure": str(figure) if figure else None,
    }
    (out / "patrol.json").write_text(json.dumps(report, indent=2))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for r in runs:
            if not r.get("ok"):
                print(f"fixes {r['fixes']:<4} ERROR {r.get('error')}")
                continue
            s = r["position_error_m"]
            print(
                f"fixes {r['fixes']:<4} goals {r['goals_reached']}/{r['goals']}  error p50 {s['p50']:.2f}  "
                f"p95 {s['p95']:.2f}  max {s['max']:.2f} m  left_world {r['left_world']}"
            )
        if figure:
            print(f"figure: {figure}")
    return 0 if all(r.get("ok") for r in runs) else 1


def run_replay(args: argparse.Namespace, modes: list[str], out: Path) -> int:
    """`--replay MCAP`: the error of each fix mode on one recorded trajectory (open loop), and its figure."""
    from stack.record.reading import LogError

    runs = []
    for mode in modes:
        try:
            series = replay_estimate(Path(args.replay), mode, args.seed)
        except (ValueError, LogError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
        np.savez_compressed(
            out / f"patrol_{mode}_error.npz", t_s=series.t_s, error_m=series.error_m, std_m=series.std_m
        )
        runs.append(
            {
                "fixes": mode,
                "ok": True,
                "replay": args.replay,
                "position_error_m": series.stats(),
                "sim_s": float(series.t_s[-1]) if series.t_s.size else None,
                "goals": 0,
                "goals_reached": 0,
            }
        )
    figure = plot_errors(runs, out, out / "patrol_replay_error.png", replay=True)
    report = {"replay": args.replay, "runs": runs, "figure": str(figure) if figure else None}
    (out / "patrol_replay.json").write_text(json.dumps(report, indent=2))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        for r in runs:
            s = r["position_error_m"]
            head = f"replay fixes {r['fixes']:<4} error p50 {s['p50']:.2f}  p95 {s['p95']:.2f}"
            print(f"{head}  max {s['max']:.2f} m over {r['sim_s']:.0f} s")
        if figure:
            print(f"figure: {figure}")
    return 0
