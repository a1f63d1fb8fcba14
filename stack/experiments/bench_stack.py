"""`bushwhack bench stack`: one full navigation stack in lockstep (sim, mapping, speedmap, control, mission;
with `--record` the recorder too), as the benchmark runs it: start-up, per-trial overhead (reset to first
tick), real-time factor, and per tick where the wall time goes — per module: handler time, waiting for
its inputs and upstream acks, transport (the rest of clock out → ack back); for the simulator: physics
and sensors, publishing, waiting for every ack, handling what came back.

The trials drive from a test-area start towards a goal they cannot reach in time, so each one runs the
full `--duration` of sim time. `--compare-fresh` also runs the same trial the old way (a new launch for
it) in the same run, for a side-by-side wall time. Figures only: tests never time anything.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

from stack.experiments.stackpool import TrialStack, TrialWorker, stack_key
from stack.experiments.trial import TrialSpec, run_trial

START = (66.0, 8.0, 0.679)  # test area of worlds/default.yaml (launch/nav.yaml's example route)
FAR_GOAL = (118.0, 58.0)  # the far corner: not reached within 40 s


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--model",
        help="speed model file (default: an untrained model; the stack's cost does not depend on what it learned)",
    )
    p.add_argument("--world", default="worlds/default.yaml")
    p.add_argument("--duration", type=float, default=40.0, help="sim seconds per trial (default 40)")
    p.add_argument("--trials", type=int, default=2, help="trials through the one stack (default 2)")
    p.add_argument("--beta", type=float, default=0.6)
    p.add_argument("--record", action="store_true", help="with the recorder (launch/nav.yaml)")
    p.add_argument(
        "--compare-fresh",
        action="store_true",
        help="also run the trial on a fresh launch of its own (the old path), for comparison",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="MODULE.PARAM=VALUE",
        help="launch overrides (e.g. control.visual_rate_hz=2 to measure the rollout scenes)",
    )
    p.add_argument(
        "--perception",
        choices=["realistic", "ideal", "both"],
        default="realistic",
        help="the perception condition (stack/experiments/perception.py); both: ideal, then realistic, each on a "
        "stack of its own in this run, and the ratio of their CPU per tick",
    )
    p.add_argument("--json", action="store_true")


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def run(args: argparse.Namespace) -> int:
    conditions = ["ideal", "realistic"] if args.perception == "both" else [args.perception]
    reports = {name: measure(args, name) for name in conditions}
    if len(reports) == 2:
        cpu = {name: cpu_per_tick(r) for name, r in reports.items()}
        ratio = cpu["realistic"] / cpu["ideal"] if cpu["ideal"] else None
        if args.json:
            print(json.dumps({"perception": reports, "cpu_ms_per_tick": cpu, "realistic_over_ideal": ratio}, indent=2))
            return 0
        for name, r in reports.items():
            print(f"## perception {name}\n{table(r)}\n")
        print(f"CPU per tick: realistic {cpu['realistic']:.1f} ms / ideal {cpu['ideal']:.1f} ms = {ratio:.2f}x")
        return 0
    report = reports[conditions[0]]
    if args.json:
        print(json.dumps(report, indent=2))
        return 0
    print(table(report))
    return 0


def cpu_per_tick(report: dict) -> float:
    """CPU ms per tick of every process of the stack (last trial)."""
    last = report["trials"][-1]
    return float(last["sim"]["cpu_ms"] + sum(m.get("cpu_ms", 0.0) for m in last["modules"].values()))


def measure(args: argparse.Namespace, perception: str) -> dict:
    from stack.experiments.perception import PERCEPTION_SETS

    tmp = Path(tempfile.mkdtemp(prefix="bw-bench-stack-"))
    model = args.model
    if model is None:
        from stack.speedmap.model import SpeedModel

        model = str(SpeedModel(["dirt", "vegetation"], seed=1).save(tmp / "model.pt"))
    record = str(tmp / "bench.mcap") if args.record else None
    spec = TrialSpec(
        world=args.world,
        world_name=Path(args.world).stem,
        route="bench",
        start=START,
        goal=FAR_GOAL,
        seed=0,
        beta=args.beta,
        alpha=0.1,
        model=str(Path(model).resolve()),
        robot="benchstack",
        out_dir=str(tmp),
        timeout_s=args.duration,
        record=record,
        extra_sets=(*PERCEPTION_SETS[perception], *args.set),
    )
    worker = TrialWorker("benchstack", str(tmp / "launch"))
    trials = []
    t0 = time.monotonic()
    try:
        stack: TrialStack = worker.stack_for(stack_key(spec))
        _say(f"stack up in {stack.startup_s:.1f} s; running {args.trials} trial(s) of {args.duration:g} s")
        for k in range(max(1, args.trials)):
            res = stack.run(spec, wall_timeout_s=600.0)
            stats = res["stats"]
            trials.append(
                {
                    "trial": k + 1,
                    "overhead_s": res["overhead_s"],
                    "overhead_parts_s": res["overhead_parts_s"],
                    "wall_s": res["wall_s"],
                    "sim_s": stats["sim_s"],
                    "ticks": stats["ticks"],
                    "rtf": stats["rtf"],
                    "tick_ms": 1e3 * stats["wall_s"] / stats["ticks"] if stats["ticks"] else None,
                    "sim": {
                        k2.removeprefix("sim_"): stats[k2]
                        for k2 in ("sim_step_ms", "sim_publish_ms", "sim_wait_ms", "sim_inputs_ms", "sim_cpu_ms")
                    },
                    "modules": stats["modules"],
                }
            )
            _say(
                f"trial {k + 1}: {stats['rtf']:.1f}x real time, {trials[-1]['tick_ms']:.1f} ms/tick, "
                f"reset to first tick {res['overhead_s']:.2f} s"
            )
        startup = stack.startup_s
    finally:
        worker.close()
    total_wall = time.monotonic() - t0
    sim_total = sum(t["sim_s"] for t in trials)
    report = {
        "launch": stack_key(spec).launch_file,
        "perception": perception,
        "sets": list(spec.extra_sets),
        "duration_s": args.duration,
        "startup_s": startup,
        "trials": trials,
        "rtf": trials[-1]["rtf"],
        "rtf_with_startup": sim_total / total_wall if total_wall > 0 else None,
    }
    if args.compare_fresh:
        _say("the old path: a fresh launch for the same trial")
        f0 = time.monotonic()
        fresh = run_trial(spec)
        fresh_wall = time.monotonic() - f0
        report["fresh_stack"] = {
            "ok": fresh["ok"],
            "wall_s": fresh_wall,
            "error": fresh.get("error"),
            "rtf_with_startup": args.duration / fresh_wall,
        }
    return report


def table(report: dict) -> str:
    last = report["trials"][-1]
    lines = [
        f"one stack ({report['launch']}), {report['duration_s']:g} s trials: start-up {report['startup_s']:.1f} s",
        *(
            f"  trial {t['trial']}: {t['rtf']:.1f}x real time, {t['tick_ms']:.2f} ms per tick, "
            f"reset to first tick {t['overhead_s']:.2f} s"
            for t in report["trials"]
        ),
        f"  with start-up: {report['rtf_with_startup']:.1f}x real time",
        f"per tick (trial {last['trial']}, ms): sim physics {last['sim']['step_ms']:.2f}, publish "
        f"{last['sim']['publish_ms']:.2f}, wait for acks {last['sim']['wait_ms']:.2f}, "
        f"inputs {last['sim']['inputs_ms']:.2f}; its process's CPU {last['sim']['cpu_ms']:.2f}",
        "| module | clock → ack | handler | waiting (inputs, upstream) | transport | process CPU |",
        "|---|---|---|---|---|---|",
    ]
    for name, m in last["modules"].items():
        lines.append(
            f"| {name} | {m['response_ms']:.2f} | {m['handler_ms']:.2f} | {m['waiting_ms']:.2f} | "
            f"{m['transport_ms']:.2f} | {m.get('cpu_ms', float('nan')):.2f} |"
        )
    cpu = [last["sim"]["cpu_ms"], *(m.get("cpu_ms", 0.0) for m in last["modules"].values())]
    lines.append(
        f"CPU per tick, every process of the stack: {sum(cpu):.1f} ms "
        f"({sum(cpu) / last['tick_ms']:.2f} cores busy on average)"
    )
    if "fresh_stack" in report:
        f = report["fresh_stack"]
        lines.append(
            f"old path (a fresh launch for the trial): {f['wall_s']:.1f} s wall, "
            f"{f['rtf_with_startup']:.1f}x real time" + ("" if f["ok"] else f" (ERROR {f['error']})")
        )
    return "\n".join(lines)
