"""`bushwhack demo`: the whole story in one command.

1. collect — the data-collection driver drives about 3 minutes (sim time) in the training area, recorded;
2. train — the speed-distribution model is learned from that MCAP log;
3. navigate — the full multi-process stack (launch/nav.yaml, lockstep, recorded) drives to goals in the
   unseen test area with the learned model;
4. report — success, times, speeds, the learned-map figure and the trajectory plots.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from stack.experiments.trial import LaunchRun, run_navigation


def add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="collect → train → navigate → report")
    p.add_argument("--out", default="logs/demo", help="output folder (default logs/demo)")
    p.add_argument("--world", default="worlds/default.yaml")
    p.add_argument("--collect-s", type=float, default=180.0, help="sim seconds of data collection (default 180)")
    p.add_argument(
        "--routes",
        nargs="*",
        default=["sw_block", "corridor"],
        help="test-area routes of the world config to drive (default: sw_block corridor)",
    )
    p.add_argument("--beta", type=float, default=0.6)
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--epochs", type=int, default=10)
    p.add_argument("--timeout", type=float, default=40.0, help="sim seconds per goal (default 40)")
    p.add_argument("--verbose", action="store_true", help="show every module's output")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=run_demo)


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


class SimTimeBar:
    """A progress bar of a launch's sim time (its sim/clock) toward `total_s`, on a terminal only; off a
    terminal it subscribes nothing and draws nothing."""

    def __init__(self, run: LaunchRun, total_s: float, desc: str):
        from stack.progress import bar

        self.bar = bar(total_s, desc, "sim s", bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} sim s [{elapsed}]")
        self.run = run
        self.client: Any = None
        self.unsubscribe: Any = None

    def __enter__(self) -> SimTimeBar:
        if not self.bar.disable:
            from stack.runtime.client import GraphClient

            self.client = GraphClient(self.run.robot, hub=self.run.hub)
            self.unsubscribe = self.client.subscribe("sim/clock", self._on_clock)
        return self

    def _on_clock(self, key: str, header: object, msg: object) -> None:
        seconds = getattr(msg, "stamp_ns", 0) * 1e-9
        if seconds > self.bar.n:
            self.bar.update(min(seconds, self.bar.total) - self.bar.n)

    def __exit__(self, *exc: object) -> None:
        if self.unsubscribe is not None:
            self.unsubscribe()
        if self.client is not None:
            self.client.close()
        self.bar.close()


def run_demo(args: argparse.Namespace) -> int:
    from sim.config import load_world_config  # imported here: pybullet is not needed to parse the CLI

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    echo = (lambda line: _say("    " + line)) if args.verbose else None
    routes = {r.name: r for r in load_world_config(args.world).routes}
    unknown = [r for r in args.routes if r not in routes]
    if unknown:
        _say(f"bushwhack demo: unknown route(s) {unknown}; {args.world} has {sorted(routes)}")
        return 2
    report: dict = {"world": args.world, "beta": args.beta, "alpha": args.alpha, "seed": args.seed}
    t_start = time.monotonic()

    # 1. collect
    collect_log = out / "collect.mcap"
    _say(f"[1/4] collect: {args.collect_s:.0f} s of sim time with the data-collection driver (training area)")
    t0 = time.monotonic()
    run = LaunchRun(
        "collect.yaml",
        [
            f"sim.duration_s={args.collect_s}",
            f"sim.seed={args.seed}",
            f"sim.world={args.world}",
            f"recorder.output={collect_log}",
        ],
        f"demo{args.seed}c",
        str(out),
        echo,
    ).start()
    with SimTimeBar(run, args.collect_s, "collect"):
        finished = run.wait_until(lambda: run.saw("sim: finished"), 120 + args.collect_s)
    run.stop()
    if not finished or not collect_log.exists():
        _say("bushwhack demo: data collection did not finish:\n" + "\n".join(run.lines[-20:]))
        return 1
    report["collect"] = {
        "log": str(collect_log),
        "wall_s": round(time.monotonic() - t0, 1),
        "layout": _write_layout(collect_log),
    }
    _say(f"      wrote {collect_log} in {report['collect']['wall_s']} s")

    # 2. train
    model = out / "model.pt"
    _say("[2/4] train: the speed-distribution model from the log")
    t0 = time.monotonic()
    train = subprocess.run(
        [
            sys.executable,
            "-m",
            "stack.cli",
            "train",
            str(collect_log),
            "-o",
            str(model),
            "--seed",
            str(args.seed),
            "--epochs",
            str(args.epochs),
            "--json",
        ],
        capture_output=True,
        text=True,
    )
    if train.returncode != 0:
        _say(f"bushwhack demo: training failed:\n{train.stderr[-2000:]}")
        return 1
    report["train"] = {**json.loads(train.stdout), "wall_s": round(time.monotonic() - t0, 1)}
    figure = out / "learned_map.png"
    subprocess.run(
        [sys.executable, "-m", "stack.cli", "model", "show", str(model), "--figure", str(figure)],
        capture_output=True,
        text=True,
        check=False,
    )
    report["learned_map_figure"] = str(figure)
    _say(f"      wrote {model} and {figure}")

    # 3. navigate
    report["runs"] = []
    for i, name in enumerate(args.routes):
        route = routes[name]
        _say(
            f"[3/4] navigate: route {name} {list(route.start[:2])} → {list(route.goal)}, β = {args.beta}, "
            f"full stack in lockstep"
        )
        log = out / f"nav_{name}.mcap"
        result = run_navigation(
            model=model.resolve(),
            start=list(route.start),
            goal=list(route.goal),
            beta=args.beta,
            alpha=args.alpha,
            seed=args.seed + i,
            robot=f"demo{args.seed}n{i}",
            result_file=out / f"nav_{name}.json",
            world=args.world,
            record=log,
            timeout_s=args.timeout,
            echo=echo,
            log_dir=str(out),
        )
        entry = {"route": name, "log": str(log), **_summary(result)}
        if log.exists():
            entry["layout"] = _write_layout(log)
            plot = out / f"nav_{name}.png"
            subprocess.run(
                [sys.executable, "-m", "stack.cli", "log", "plot", str(log), "-o", str(plot)],
                capture_output=True,
                text=True,
                check=False,
            )
            entry["plot"] = str(plot)
        report["runs"].append(entry)
        _say(f"      {entry['outcome']}: {entry.get('message', entry.get('error', ''))}")

    # 4. report
    report["wall_s"] = round(time.monotonic() - t_start, 1)
    (out / "report.json").write_text(json.dumps(report, indent=2))
    (out / "report.md").write_text(_markdown(report))
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(_markdown(report))
    return 0 if all(r["ok"] for r in report["runs"]) else 1


def _write_layout(log: Path) -> str | None:
    """The Foxglove layout fitted to the log's namespace (demo{seed}c, demo{seed}n{i}), beside it."""
    from stack.foxglove.layout import write_layout_beside

    path = write_layout_beside(log)
    if path is None:
        _say(f"      no Foxglove layout for {log} (no Bushwhack topics in it?)")
    return path


def _summary(result: dict) -> dict:
    if not result.get("ok"):
        return {"ok": False, "outcome": "error", "error": result.get("error", "")}
    goal = result["results"][-1] if result.get("results") else {}
    return {
        "ok": True,
        "outcome": "success" if result["state"] == "succeeded" else "failure",
        "message": result["message"],
        "time_s": round(goal.get("time_s", 0.0), 2),
        "distance_m": round(goal.get("distance_m", 0.0), 1),
        "average_speed": round(goal.get("average_speed", 0.0), 2),
        "wall_s": round(result["wall_s"], 1),
    }


def _nats(value: object) -> str:
    """An NLL as a reader wants it: 4 significant digits and its unit (the JSON report keeps every digit)."""
    return f"{value:.4g} nats" if isinstance(value, (int, float)) else "?"


def _markdown(report: dict) -> str:
    t = report["train"]
    lines = [
        "# Bushwhack demo report",
        "",
        f"- world {report['world']}, β = {report['beta']}, α = {report['alpha']}, seed {report['seed']}",
        f"- collected: {report['collect']['log']} ({report['collect']['wall_s']} s wall)",
        f"- trained: {t.get('samples', '?')} samples, validation NLL {_nats(t.get('val_nll'))}; "
        f"learned map: {report['learned_map_figure']}",
        "",
        "| route | outcome | time s | distance m | avg speed m/s | plot |",
        "|---|---|---|---|---|---|",
    ]
    for r in report["runs"]:
        lines.append(
            f"| {r['route']} | {r['outcome']} | {r.get('time_s', '')} | {r.get('distance_m', '')} | "
            f"{r.get('average_speed', '')} | {r.get('plot', '')} |"
        )
    layouts = [r["layout"] for r in report["runs"] if r.get("layout")]
    if layouts:
        lines += ["", f"Foxglove: open a log, then import its layout ({', '.join(layouts)})"]
    lines += ["", f"total wall time {report['wall_s']} s", ""]
    return "\n".join(lines)
