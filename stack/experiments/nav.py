"""`bushwhack experiment nav`: the paper's min-time navigation benchmark in the simulator.

Start/goal pairs in the unseen test area (the world config's routes, up to ~35 m apart), 3 trials
each with different seeds, β in {0, 0.15, 0.3, 0.45, 0.6, 1.0}, α = 0.1, goal tolerance 3 m, timeout
40 s. Each trial is the full multi-process stack (launch/nav_bench.yaml) in lockstep, in its own
namespace and Zenoh hub, using the speed model learned from a training-area log and the drifting
odometry estimate. Success is judged on the true pose. Trials run in parallel (--jobs).

Beyond the paper: `--betas ... auto` adds trials with online β (the speed map moves β within its
online_beta bounds from speed surprise; configs/speedmap.yaml, stack/speedmap/ONLINE_BETA.md), and
`--ood` runs in worlds/ood.yaml (mud in the test area, never in the training area) with
launch/nav_ood.yaml; `--set speedmap.ood.enabled=false` turns the OOD handling off for comparison.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from stack.experiments.trial import AUTO_BETA, LaunchRun, run_navigation, yaml_value

PAPER_BETAS = [0.0, 0.15, 0.3, 0.45, 0.6, 1.0]
DEFAULT_WORLD = "worlds/default.yaml"
OOD_WORLD = "worlds/ood.yaml"
OOD_LAUNCH = "nav_ood.yaml"


def beta_arg(text: str) -> float | str:
    """A β value for --betas: a number in [0, 1] or 'auto' (online β)."""
    if text.strip().lower() == AUTO_BETA:
        return AUTO_BETA
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"β must be a number in [0, 1] or '{AUTO_BETA}', got {text!r}") from None
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"β must be in [0, 1], got {value}")
    return value


def fmt_beta(beta: float | str, spec: str) -> str:
    """β as the tables print it: numbers with `spec` + 'g', 'auto' padded alike."""
    return format(beta, spec + "g") if beta != AUTO_BETA else format(beta, spec)


def beta_order(beta: float | str) -> tuple[int, float]:
    return (1, 0.0) if beta == AUTO_BETA else (0, float(beta))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", help="speed model file; default: collect and train one first (into --out)")
    p.add_argument("--world", default=None, help=f"world config (default {DEFAULT_WORLD}; {OOD_WORLD} with --ood)")
    p.add_argument("--ood", action="store_true", help=f"out-of-distribution variant: {OOD_WORLD} with launch/"
                   f"{OOD_LAUNCH} (turn the handling off with --set speedmap.ood.enabled=false)")
    p.add_argument("--betas", nargs="+", type=beta_arg, default=PAPER_BETAS,
                   help=f"fixed β values and/or '{AUTO_BETA}' (online β within the speed map's online_beta bounds)")
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--trials", type=int, default=3, help="trials (seeds) per start/goal pair (default 3)")
    p.add_argument("--routes", nargs="*", help="route names (default: every route of the world)")
    p.add_argument("--jobs", type=int, default=2, help="trials in parallel (default 2 = cores here)")
    p.add_argument("--timeout", type=float, default=40.0, help="sim seconds per trial (default 40)")
    p.add_argument("--collect-s", type=float, default=180.0, help="data collection when no --model (sim s)")
    p.add_argument("--seed", type=int, default=0, help="first trial seed")
    p.add_argument("--out", default="logs/nav", help="output folder (default logs/nav)")
    p.add_argument("--set", action="append", default=[], metavar="MODULE.PARAM=VALUE",
                   help="extra launch overrides for every trial (e.g. mapping.node.source=lidar)")
    p.add_argument("--json", action="store_true")


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def train_default_model(out: Path, world: str, collect_s: float, seed: int) -> Path:
    """Collect in the training area and train, as the demo does (the paper's learn-from-logs pipeline)."""
    log, model = out / "collect.mcap", out / "model.pt"
    _say(f"no --model: collecting {collect_s:.0f} s in the training area and training {model}")
    run = LaunchRun("collect.yaml", [f"sim.duration_s={collect_s}", f"sim.seed={seed}", f"sim.world={world}",
                                     f"recorder.output={log}"], f"navc{seed}", str(out)).start()
    ok = run.wait_until(lambda: run.saw("sim: finished"), 120 + collect_s)
    run.stop()
    if not ok:
        raise RuntimeError("data collection did not finish:\n" + "\n".join(run.lines[-20:]))
    subprocess.run([sys.executable, "-m", "stack.cli", "train", str(log), "-o", str(model), "--seed", str(seed),
                    "--quiet"], check=True, capture_output=True, text=True)
    return model


def variant_sets(launch_file: str, module_ids: tuple[str, ...] = ("mapping", "speedmap")) -> list[str]:
    """A launch variant's `set` entries for these modules as --set overrides (so a recorded trial, which
    runs nav.yaml, gets the same settings as the variant's unrecorded trials)."""
    from stack.launcher.spec import load_launch

    spec = load_launch(launch_file, check_modules=False)
    return [f"{m}.{k}={yaml_value(v)}" for m in module_ids for k, v in spec.module(m).set.items()]


def world_class_sets(world_classes: list[str]) -> list[str]:
    """mapping.node.class_names for a world whose class list differs from configs/mapping.yaml."""
    from stack.config import CONFIG_DIR, load_yaml

    mapping_classes = load_yaml(CONFIG_DIR / "mapping.yaml")["node"]["class_names"]
    return [] if list(world_classes) == list(mapping_classes) else [
        f"mapping.node.class_names={yaml_value(list(world_classes))}"]


def run(args: argparse.Namespace) -> int:
    from sim.config import load_world_config

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    args.world = args.world or (OOD_WORLD if args.ood else DEFAULT_WORLD)
    world_config = load_world_config(args.world)
    routes = world_config.routes
    if args.routes:
        known = {r.name for r in routes}
        if unknown := [n for n in args.routes if n not in known]:
            _say(f"bushwhack experiment nav: unknown route(s) {unknown}; known: {sorted(known)}")
            return 2
        routes = [r for r in routes if r.name in args.routes]
    model = Path(args.model) if args.model else train_default_model(out, args.world, args.collect_s, args.seed)
    model = model.resolve()
    trial_launch, record_sets = None, []  # run_navigation's defaults: nav_bench.yaml, nav.yaml when recording
    if args.ood:
        trial_launch, record_sets = OOD_LAUNCH, variant_sets(OOD_LAUNCH)
    extra_sets = [*world_class_sets(world_config.classes), *args.set]
    example_route = routes[0].name
    trials = [(beta, route, args.seed + k) for route in routes for k in range(args.trials) for beta in args.betas]
    _say(f"{len(trials)} trials: {len(routes)} start/goal pairs × {args.trials} seeds × β {args.betas}, "
         f"α = {args.alpha}, {args.jobs} in parallel")
    results: list[dict] = []
    t0 = time.monotonic()

    def one(index: int, beta: float, route, seed: int) -> dict:
        record = None
        if route.name == example_route and seed == args.seed and beta in (0.0, 0.6):
            record = out / f"example_beta{beta:g}.mcap"
        res = run_navigation(model=model, start=list(route.start), goal=list(route.goal), beta=beta, alpha=args.alpha,
                             seed=seed, robot=f"nav{index}", result_file=out / "trials" / f"{index}.json",
                             world=args.world, record=record, timeout_s=args.timeout,
                             extra_sets=[*(record_sets if record is not None else []), *extra_sets],
                             log_dir=str(out / "launch"), launch_file=None if record is not None else trial_launch)
        if record is not None and record.exists():  # Foxglove: the layout for this trial's namespace
            from stack.record.foxglove_layout import write_layout_beside
            write_layout_beside(record)
        final = res.get("results", [{}])[-1] if res.get("results") else {}
        return {"beta": beta, "route": route.name, "seed": seed, "ok": res.get("ok", False),
                "success": res.get("state") == "succeeded", "time_s": final.get("time_s"),
                "distance_m": final.get("distance_m"), "average_speed": final.get("average_speed"),
                "final_position": res.get("final_position"), "wall_s": res.get("wall_s"), "error": res.get("error")}

    with ThreadPoolExecutor(max_workers=max(1, args.jobs)) as pool:
        futures = [pool.submit(one, i, *t) for i, t in enumerate(trials)]
        for n, future in enumerate(as_completed(futures), 1):
            r = future.result()
            results.append(r)
            eta = (time.monotonic() - t0) / n * (len(trials) - n)
            outcome = "success" if r["success"] else ("failure" if r["ok"] else f"ERROR {r['error']}")
            took = "" if r["time_s"] is None else f" {r['time_s']:.1f} s"
            _say(f"[{n}/{len(trials)}] β={fmt_beta(r['beta'], '<5')} {r['route']:<12} seed {r['seed']}: {outcome}{took}"
                 f"   (eta {eta / 60:.1f} min)")
    summary = summarise(results, args.betas)
    report = {"world": args.world, "model": str(model), "alpha": args.alpha, "trials_per_pair": args.trials,
              "pairs": [r.name for r in routes], "summary": summary,
              "trials": sorted(results, key=lambda r: (beta_order(r["beta"]), r["route"], r["seed"])),
              "wall_s": time.monotonic() - t0}
    if args.ood:
        report["ood"] = {"launch": OOD_LAUNCH, "sets": record_sets}
    if AUTO_BETA in args.betas:
        report["online_beta"] = online_beta_settings(args.set)
    (out / "results.json").write_text(json.dumps(report, indent=2))
    figure = plot_summary(summary, out / "nav_benchmark.png")
    example = plot_examples(out, example_route)
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(table(summary))
        print(f"wrote {out / 'results.json'}, {figure}" + (f", {example}" if example else ""))
    return 0 if all(r["ok"] for r in results) else 1


def online_beta_settings(sets: list[str]) -> dict:
    """The online-β settings the auto trials ran with: configs/speedmap.yaml plus speedmap.* overrides."""
    from dataclasses import asdict

    from stack.config import parse_override
    from stack.speedmap.config import load_config

    overrides = {}
    for text in sets:
        key, value = parse_override(text)
        if key.startswith("speedmap."):
            overrides["map." + key.removeprefix("speedmap.")] = value
    config = load_config(overrides=overrides).map
    return {"start_beta": config.beta, **asdict(config.online_beta), "enabled": True}


def summarise(results: list[dict], betas: list[float | str]) -> list[dict]:
    rows = []
    for beta in betas:
        rs = [r for r in results if r["beta"] == beta]
        ok = [r for r in rs if r["success"]]
        speeds = [r["average_speed"] for r in ok if r["average_speed"] is not None]
        rows.append({"beta": beta, "trials": len(rs), "successes": len(ok), "errors": sum(not r["ok"] for r in rs),
                     "success_rate": len(ok) / len(rs) if rs else 0.0,
                     "average_speed": float(np.mean(speeds)) if speeds else None,
                     "average_speed_std": float(np.std(speeds)) if speeds else None,
                     "time_to_goal_s": float(np.mean([r["time_s"] for r in ok])) if ok else None})
    return rows


def table(summary: list[dict]) -> str:
    lines = [f"{'beta':>5} {'trials':>6} {'success':>8} {'rate':>6} {'avg speed m/s':>14} {'time s':>7}"]
    for r in summary:
        speed = "-" if r["average_speed"] is None else f"{r['average_speed']:.2f} ± {r['average_speed_std']:.2f}"
        t = "-" if r["time_to_goal_s"] is None else f"{r['time_to_goal_s']:.1f}"
        lines.append(f"{fmt_beta(r['beta'], '>5')} {r['trials']:>6} {r['successes']:>8} {r['success_rate']:>6.0%} "
                     f"{speed:>14} {t:>7}")
    return "\n".join(lines)


def plot_summary(summary: list[dict], path: Path) -> Path:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fixed = [r for r in summary if r["beta"] != AUTO_BETA]
    auto = [r for r in summary if r["beta"] == AUTO_BETA]
    betas = [r["beta"] for r in fixed]
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(betas, [100 * r["success_rate"] for r in fixed], "o-", color="tab:blue", label="success rate")
    ax.set_xlabel("risk weight β (α = 0.1)")
    ax.set_ylabel("success rate (%)", color="tab:blue")
    ax.set_ylim(0, 100)
    ax2 = ax.twinx()
    speeds = [np.nan if r["average_speed"] is None else r["average_speed"] for r in fixed]
    ax2.plot(betas, speeds, "s--", color="tab:red", label="average speed (successful)")
    ax2.set_ylabel("average speed of successful trials (m/s)", color="tab:red")
    if auto:  # online β: its own column right of the fixed values, marked with stars
        x = (max(betas) if betas else 0.0) + 0.2
        ax.plot([x], [100 * auto[0]["success_rate"]], "*", ms=14, color="tab:blue")
        if auto[0]["average_speed"] is not None:
            ax2.plot([x], [auto[0]["average_speed"]], "*", ms=14, color="tab:red")
        ticks = [*betas, x]
        ax.set_xticks(ticks, [f"{b:g}" for b in betas] + [AUTO_BETA])
    ax.set_title(f"navigation benchmark ({summary[0]['trials']} trials per β)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_examples(out: Path, route: str) -> Path | None:
    """Trajectories for β = 0 and β = 0.6 from the same start and goal, over the true semantic map."""
    from stack.record.plots import collect

    logs = {beta: out / f"example_beta{beta:g}.mcap" for beta in (0.0, 0.6)}
    if not all(p.exists() for p in logs.values()):
        return None
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    drawn_map = False
    for beta, color in ((0.0, "tab:red"), (0.6, "tab:blue")):
        try:
            data = collect(logs[beta])
        except Exception as e:  # a damaged example log must not lose the benchmark's results
            _say(f"example plot: cannot read {logs[beta]}: {e}")
            continue
        grid = data["map"]
        if grid is not None and not drawn_map:
            h, w = grid["label"].shape
            x0, y0 = grid["origin"]
            res = grid["resolution"]
            ax.imshow(np.where(grid["label"] < 0, np.nan, grid["label"]), origin="lower", cmap="Greens", alpha=0.5,
                      extent=(x0, x0 + w * res, y0, y0 + h * res), vmin=0, vmax=1.5)
            drawn_map = True
        true = data["true"]
        if len(true):
            ax.plot(true[:, 0], true[:, 1], color=color, lw=2, label=f"β = {beta:g} (true)")
            ax.plot(true[0, 0], true[0, 1], "ko")
        est = data["estimated"]
        if len(est):
            ax.plot(est[:, 0], est[:, 1], color=color, lw=1, ls="--", label=f"β = {beta:g} (odometry)")
    ax.set_xlim(62, 120)
    ax.set_ylim(0, 60)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"route {route}: green = vegetation")
    ax.legend(loc="upper left", fontsize=8)
    path = out / "example_trajectories.png"
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
