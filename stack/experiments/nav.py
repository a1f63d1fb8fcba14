"""`bushwhack experiment nav`: the paper's min-time navigation benchmark, on held-out generated worlds.

Default (the headline sweep): 10 worlds generated at run time from the evaluation seed range
(sim.worldgen.EVAL_SEED_BASE on; never committed, never tuned on), 8 routes each with every goal inside
vegetation, 2 simulator seeds per route (bushes and sensor noise differ per seed), β in
{0, 0.15, 0.3, 0.45, 0.6, 0.8, 1.0}, α = 0.1, goal tolerance 3 m, timeout 40 s: 160 paired trials per β.
Paired: every β runs the same (world, route, seed) triples. Each trial is the full multi-process stack
(launch/nav_bench.yaml) in lockstep, using the speed model learned from a training-area log and the
drifting odometry estimate; success is judged on the true pose. Each job keeps one stack running (own
namespace and Zenoh hub) and runs trial after trial through it (stack/experiments/stackpool.py; the
same trial gives the same result on a fresh or a reused stack); `--executor ray` runs the jobs as Ray
actors (stack/experiments/ray_executor.py); `--fresh-stacks` launches a stack per trial (the old path).

results.json is rewritten after every trial (every trial record, and the summary over the triples that
are complete for every β), so a sweep stopped early is still readable; `--resume` reuses the records of
an earlier results.json with the same settings. The summary per β: Wilson 95 % interval of the success
rate, exact McNemar p against β = 0 and against the best β, mean time counting failures at the timeout,
SCT (S·t_ref / max(t, t_ref), t_ref from sim.worldgen.route_reference_time), average speed of successes.

`--world FILE` (repeatable) runs given world files instead (their own routes); `--quick` is a small
first look. Beyond the paper: `--betas ... auto` adds online β trials, `--ood` runs worlds/ood.yaml
with launch/nav_ood.yaml (`--set speedmap.ood.enabled=false` turns the OOD handling off).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import cast

import numpy as np

from stack.experiments.perception import DEFAULT_PERCEPTION, PERCEPTION_SETS
from stack.experiments.stats import (
    cluster_bootstrap,
    mcnemar_exact,
    mean_time_with_failures,
    p_text,
    paired_time_ratio,
    sct,
    wilson_interval,
)
from stack.experiments.trial import AUTO_BETA, LaunchRun, TrialSpec, run_trial, yaml_value
from stack.experiments.variants import parse_variants, variant_beta, variant_of

HEADLINE_BETAS = [0.0, 0.15, 0.3, 0.45, 0.6, 0.8, 1.0]
QUICK_BETAS = [0.0, 0.3, 0.6, 1.0]
DEFAULT_WORLD = "worlds/default.yaml"  # the training area (and the old fixed test layout)
OOD_WORLD = "worlds/ood.yaml"
OOD_LAUNCH = "nav_ood.yaml"
HEADLINE = {"worlds": 10, "routes_per_world": 8, "trials": 2}
QUICK = {"worlds": 2, "routes_per_world": 3, "trials": 1}
EXAMPLE_BETAS = (0.0, 0.6)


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
    """β as the tables print it: numbers with `spec` + 'g', 'auto' (or a variant name) padded alike."""
    return format(beta, spec) if isinstance(beta, str) else format(beta, spec + "g")


def beta_order(beta: float | str) -> tuple[int, float]:
    return (1, 0.0) if isinstance(beta, str) else (0, float(beta))


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", help="speed model file; default: collect and train one first (into --out)")
    p.add_argument(
        "--models",
        metavar="M1,M2,...",
        help="several speed model files (e.g. from independent collections, other sim seeds): every condition "
        "runs on the same triples with each model; reported per model and pooled (instead of --model)",
    )
    p.add_argument(
        "--world",
        action="append",
        default=None,
        help="world file(s) to run instead of generated worlds (repeatable; their own routes)",
    )
    p.add_argument(
        "--worlds",
        type=int,
        default=None,
        help=f"generated evaluation worlds (default {HEADLINE['worlds']}, --quick {QUICK['worlds']})",
    )
    p.add_argument(
        "--world-seed",
        type=int,
        default=None,
        help="first generator seed (default: the evaluation range, sim.worldgen.EVAL_SEED_BASE)",
    )
    p.add_argument("--style", default="mixed", help="generator style (mixed | blobs | belts)")
    p.add_argument(
        "--routes-per-world",
        type=int,
        default=None,
        help=f"routes per world (default {HEADLINE['routes_per_world']}, --quick {QUICK['routes_per_world']})",
    )
    p.add_argument(
        "--quick",
        action="store_true",
        help=f"a first look: {QUICK['worlds']} worlds × {QUICK['routes_per_world']} routes × "
        f"{QUICK['trials']} seed, β {QUICK_BETAS}",
    )
    p.add_argument(
        "--ood",
        action="store_true",
        help=f"out-of-distribution variant: {OOD_WORLD} with launch/"
        f"{OOD_LAUNCH} (turn the handling off with --set speedmap.ood.enabled=false)",
    )
    p.add_argument(
        "--betas",
        nargs="+",
        type=beta_arg,
        default=None,
        help=f"fixed β values and/or '{AUTO_BETA}' (default {HEADLINE_BETAS}; --quick {QUICK_BETAS})",
    )
    p.add_argument("--alpha", type=float, default=0.1)
    p.add_argument("--trials", type=int, default=None, help="simulator seeds per route (default 2, --quick 1)")
    p.add_argument("--routes", nargs="*", help="route names (default: every route of each world)")
    p.add_argument(
        "--jobs",
        type=int,
        default=2,
        help="trials in parallel: stacks kept running (default 2 = cores here; ray: actors)",
    )
    p.add_argument(
        "--executor",
        choices=["local", "ray"],
        default="local",
        help="local: a pool of stacks on this machine (default); ray: Ray actors, one stack each "
        "(pip install -e '.[cluster]')",
    )
    p.add_argument(
        "--address",
        default=None,
        help="--executor ray: the cluster to join (e.g. 10.0.0.5:6379 or 'auto'); default: a local Ray on 127.0.0.1",
    )
    p.add_argument(
        "--fresh-stacks", action="store_true", help="the old path: launch a new stack for every trial (for comparison)"
    )
    p.add_argument(
        "--wall-timeout",
        type=float,
        default=300.0,
        help="wall seconds a trial may take before its stack counts as hung (restarted, retried once)",
    )
    p.add_argument("--timeout", type=float, default=40.0, help="sim seconds per trial (default 40)")
    p.add_argument("--collect-s", type=float, default=180.0, help="data collection when no --model (sim s)")
    p.add_argument("--seed", type=int, default=0, help="first simulator seed")
    p.add_argument("--out", default="logs/nav", help="output folder (default logs/nav)")
    p.add_argument(
        "--resume", action="store_true", help="reuse the trials of an earlier OUT/results.json with the same settings"
    )
    p.add_argument(
        "--summarise",
        action="store_true",
        help="run nothing: summarise OUT/results.json (e.g. of a sweep stopped early) and redraw figures",
    )
    p.add_argument(
        "--with",
        dest="with_dirs",
        action="append",
        default=[],
        metavar="DIR",
        help="with --summarise: pair the variants of DIR/results.json too (a later sweep of other variants on "
        "the same worlds, seeds, model and timeout) on the triples both ran; prints the joint table",
    )
    p.add_argument(
        "--allow-other-commits",
        action="store_true",
        help="with --summarise --with: join sweeps that ran at different code commits (refused by default)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="MODULE.PARAM=VALUE",
        help="extra launch overrides for every trial (e.g. mapping.node.source=lidar)",
    )
    p.add_argument(
        "--variants",
        default=None,
        metavar="NAMES",
        help="ablation instead of a β sweep: comma-separated stack variants (paper, full, "
        "full-no-estimator, full-no-hazard, full-no-recovery, full-no-adapt; "
        "stack/experiments/variants.py), all at --variant-beta unless a label says NAME@BETA "
        "(e.g. paper,paper@1,full), paired on the same triples",
    )
    p.add_argument(
        "--variant-beta",
        type=float,
        default=0.3,
        help="fixed β of every variant (default 0.3: the paper stack's best β in docs/results/navigation.md)",
    )
    p.add_argument(
        "--shift",
        choices=["rigid2x"],
        default=None,
        help="shifted test condition: rigid2x doubles the rigid-bush fraction of every generated world "
        "(the model was trained on the unshifted training area); the mud world is --ood",
    )
    p.add_argument(
        "--perception",
        choices=sorted(PERCEPTION_SETS),
        default=DEFAULT_PERCEPTION,
        help="realistic: the segmentation sensor (errors, occlusion, probabilities; the default); ideal: the true "
        "classes around the robot, the paper's setting (stack/experiments/perception.py)",
    )
    p.add_argument("--json", action="store_true")


def _say(text: str) -> None:
    print(text, file=sys.stderr, flush=True)


def train_default_model(out: Path, world: str, collect_s: float, seed: int) -> Path:
    """Collect in the training area and train, as the demo does (the paper's learn-from-logs pipeline)."""
    log, model = out / "collect.mcap", out / "model.pt"
    _say(f"no --model: collecting {collect_s:.0f} s in the training area and training {model}")
    run = LaunchRun(
        "collect.yaml",
        [f"sim.duration_s={collect_s}", f"sim.seed={seed}", f"sim.world={world}", f"recorder.output={log}"],
        f"navc{seed}",
        str(out),
    ).start()
    ok = run.wait_until(lambda: run.saw("sim: finished"), 120 + collect_s)
    run.stop()
    if not ok:
        raise RuntimeError("data collection did not finish:\n" + "\n".join(run.lines[-20:]))
    subprocess.run(
        [sys.executable, "-m", "stack.cli", "train", str(log), "-o", str(model), "--seed", str(seed), "--quiet"],
        check=True,
        capture_output=True,
        text=True,
    )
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
    return (
        []
        if list(world_classes) == list(mapping_classes)
        else [f"mapping.node.class_names={yaml_value(list(world_classes))}"]
    )


@dataclass(frozen=True)
class BenchWorld:
    """A world the benchmark runs: its file, its label in the results, and how it was made."""

    path: Path
    name: str
    generator_seed: int | None = None


def generated_worlds(
    out: Path, count: int, first_seed: int, style: str, routes_per_world: int
) -> tuple[list[BenchWorld], list[dict]]:
    """`count` worlds from consecutive generator seeds (a seed whose layout cannot supply the routes is
    skipped and reported), written to OUT/worlds/."""
    from sim.worldgen import RouteCriteria, generate_world, write_world

    worlds: list[BenchWorld] = []
    skipped: list[dict] = []
    seed = first_seed
    while len(worlds) < count:
        if seed - first_seed > 5 * count + 20:
            raise RuntimeError(f"only {len(worlds)} of {count} worlds from seeds {first_seed}..{seed - 1}")
        try:
            world = generate_world(seed, style, RouteCriteria(count=routes_per_world))
            path = out / "worlds" / f"{style}_{seed}.yaml"
            write_world(world, path)
            worlds.append(BenchWorld(path.resolve(), f"{style}_{seed}", seed))
        except ValueError as e:
            skipped.append({"seed": seed, "reason": str(e)})
        seed += 1
    return worlds, skipped


def settings_key(args: argparse.Namespace, worlds: list[BenchWorld], model: Path) -> dict:
    """What must match for --resume to reuse a trial record."""
    return {
        "worlds": [w.name for w in worlds],
        "model": str(model),
        "alpha": args.alpha,
        "timeout_s": args.timeout,
        "sets": list(args.set),
        "ood": bool(args.ood),
        "variants": args.variants,
        "variant_beta": args.variant_beta if args.variants else None,
        "shift": args.shift,
        "perception": args.perception,
        **({"models": args.models} if getattr(args, "models", None) else {}),
    }


def shifted_worlds(worlds: list[BenchWorld], out: Path, shift: str) -> list[BenchWorld]:
    """Copies of the worlds under the shifted condition (rigid2x: twice the rigid-bush fraction; the rigid
    bushes of a seed are then a superset of the unshifted ones)."""
    import yaml

    from stack.config import load_yaml

    shifted = []
    for w in worlds:
        data = load_yaml(w.path)
        bushes = data.setdefault("bushes", {})
        bushes["rigid_fraction"] = min(1.0, 2.0 * float(bushes.get("rigid_fraction", 0.25)))
        path = out / f"worlds_{shift}" / f"{w.name}_{shift}.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"# {w.name} with {shift} (bushwhack experiment nav --shift)\n" + yaml.safe_dump(data))
        shifted.append(BenchWorld(path.resolve(), f"{w.name}_{shift}", w.generator_seed))
    return shifted


def condition(spec: TrialSpec) -> float | str:
    """What a trial's results are grouped by: its variant, else its β."""
    return spec.variant or spec.beta


def trial_key(r: dict, with_model: bool = False) -> tuple:
    """What identifies a trial in results.json (with several --models: its model file too)."""
    return (r["world"], r["route"], r["seed"], str(r["beta"]), *((r.get("model"),) if with_model else ()))


def parse_models(text: str) -> list[Path]:
    """--models M1,M2,...: existing, distinct model files (resolved); ValueError names the problem."""
    names = [t.strip() for t in text.split(",") if t.strip()]
    if len(names) < 2:
        raise ValueError(f"give at least two comma-separated model files, got {text!r}")
    paths = [Path(n).resolve() for n in names]
    missing = [n for n, p in zip(names, paths, strict=True) if not p.is_file()]
    if missing:
        raise ValueError(f"model file(s) not found: {', '.join(missing)}")
    if len(set(paths)) != len(paths):
        raise ValueError(f"model files repeat: {text!r}")
    return paths


def per_model_summaries(
    results: list[dict], models: list[Path], betas: list[float | str], timeout_s: float, reference: float | str | None
) -> dict[str, list[dict]]:
    """summarise() of each model's own trials, keyed by the model file."""
    return {
        str(m): summarise([r for r in results if r.get("model") == str(m)], betas, timeout_s, reference) for m in models
    }


def run(args: argparse.Namespace) -> int:
    from sim.config import load_world_config
    from sim.world import World
    from sim.worldgen import EVAL_SEED_BASE, route_reference_time

    out = Path(args.out)
    if args.summarise:
        if args.with_dirs:
            return summarise_joint([out, *map(Path, args.with_dirs)], args.json, args.allow_other_commits)
        return summarise_file(out, args.json)
    out.mkdir(parents=True, exist_ok=True)
    preset = QUICK if args.quick else HEADLINE
    betas = args.betas or (QUICK_BETAS if args.quick else HEADLINE_BETAS)
    variants: list[str] = []
    if args.variants:
        try:
            variants = parse_variants(args.variants)
        except ValueError as e:
            _say(f"bushwhack experiment nav: --variants: {e}")
            return 2
        if args.fresh_stacks or args.betas:
            _say(
                "bushwhack experiment nav: --variants runs on serving stacks at --variant-beta "
                "(not with --fresh-stacks or --betas)"
            )
            return 2
        betas = variants
    trials_per_route = args.trials or preset["trials"]
    skipped: list[dict] = []
    if args.ood or args.world:
        worlds = [
            BenchWorld(Path(w).resolve() if Path(w).exists() else Path(w), Path(w).stem)
            for w in (args.world or [OOD_WORLD])
        ]
    else:
        worlds, skipped = generated_worlds(
            out,
            args.worlds or preset["worlds"],
            EVAL_SEED_BASE if args.world_seed is None else args.world_seed,
            args.style,
            args.routes_per_world or preset["routes_per_world"],
        )
    if args.shift:
        worlds = shifted_worlds(worlds, out, args.shift)
    configs = {}
    for w in worlds:
        try:
            configs[w.name] = load_world_config(w.path)
        except ValueError as e:
            _say(f"bushwhack experiment nav: {e}")
            return 2
    routes = {}
    for w in worlds:
        rs = configs[w.name].routes
        if args.routes:
            rs = [r for r in rs if r.name in args.routes]
        elif args.world and (args.quick or args.routes_per_world):
            rs = rs[: args.routes_per_world or preset["routes_per_world"]]
        routes[w.name] = rs
    if args.routes and not any(routes.values()):
        known = sorted({r.name for c in configs.values() for r in c.routes})
        _say(f"bushwhack experiment nav: unknown route(s) {args.routes}; known: {known}")
        return 2
    models: list[Path] = []
    if args.models:
        if args.model:
            _say("bushwhack experiment nav: give --model or --models, not both")
            return 2
        try:
            models = parse_models(args.models)
        except ValueError as e:
            _say(f"bushwhack experiment nav: --models: {e}")
            return 2
    model = (
        models[0]
        if models
        else (Path(args.model) if args.model else train_default_model(out, DEFAULT_WORLD, args.collect_s, args.seed))
    )
    model = model.resolve()
    multi = len(models) > 1
    run_models = models or [model]
    trial_launch, record_sets = None, []  # run_trial's defaults: nav_bench.yaml, nav.yaml when recording
    if args.ood:
        trial_launch, record_sets = OOD_LAUNCH, variant_sets(OOD_LAUNCH)
    seeds = [args.seed + k for k in range(trials_per_route)]
    # triples outer, β inner: the trials of one triple finish close together, so a partial sweep is paired;
    # triples in a fixed random order (seed 0), so a sweep stopped early is a random sample of them
    specs: list[TrialSpec] = []
    world_cache: dict[tuple[str, int], World] = {}
    triples = [(w, route, seed) for w in worlds for route in routes[w.name] for seed in seeds]
    triples = [triples[i] for i in np.random.default_rng(0).permutation(len(triples))]
    example = (triples[0][0].name, triples[0][1].name, triples[0][2]) if triples else None
    for w, route, seed in triples:
        extra = tuple([*PERCEPTION_SETS[args.perception], *world_class_sets(configs[w.name].classes), *args.set])
        world = world_cache.setdefault((w.name, seed), World(configs[w.name], seed))
        t_ref = route_reference_time(world, route.start[:2], route.goal)
        for trial_model, beta in [(m, b) for m in run_models for b in betas]:
            record = None
            if (
                (w.name, route.name, seed) == example
                and beta in EXAMPLE_BETAS
                and not variants
                and trial_model == run_models[0]
            ):
                record = str(out / f"example_beta{beta:g}.mcap")
            specs.append(
                TrialSpec(
                    world=str(w.path),
                    world_name=w.name,
                    route=route.name,
                    start=cast(tuple[float, float, float], tuple(route.start)),
                    goal=cast(tuple[float, float], tuple(route.goal)),
                    seed=seed,
                    beta=variant_beta(cast(str, beta), args.variant_beta) if variants else beta,
                    alpha=args.alpha,
                    model=str(trial_model),
                    robot=f"nav{len(specs)}",
                    out_dir=str(out),
                    timeout_s=args.timeout,
                    reference_time_s=t_ref if np.isfinite(t_ref) else None,
                    extra_sets=tuple([*(record_sets if record else []), *extra]),
                    launch_file=None if record else trial_launch,
                    record=record,
                    variant=cast(str, beta) if variants else None,  # betas = variants then
                )
            )
    settings = settings_key(args, worlds, model)
    done: dict[tuple, dict] = {}
    if args.resume and (out / "results.json").exists():
        previous = json.loads((out / "results.json").read_text())
        if previous.get("settings") == settings:
            done = {trial_key(r, multi): r for r in previous.get("trials", []) if r.get("ok")}
        else:
            _say("--resume: the earlier results.json has other settings; starting afresh")

    def spec_key(s: TrialSpec) -> tuple:
        return trial_key(
            {"world": s.world_name, "route": s.route, "seed": s.seed, "beta": condition(s), "model": s.model}, multi
        )

    pending = [s for s in specs if spec_key(s) not in done]
    n_triples = len(specs) // (len(betas) * len(run_models))
    _say(
        f"{len(specs)} trials: {len(worlds)} worlds, {n_triples} (world, route, seed) triples × β {betas}, "
        f"α = {args.alpha}, {args.jobs} in parallel"
        + (f", {len(run_models)} models" if multi else "")
        + (f"; {len(specs) - len(pending)} reused" if done else "")
    )
    planned = {spec_key(s) for s in specs}
    results: list[dict] = [r for r in done.values() if trial_key(r, multi) in planned]
    t0 = time.monotonic()
    meta = {
        "worlds": [
            {
                "name": w.name,
                "file": str(w.path),
                "generator_seed": w.generator_seed,
                "routes": [r.name for r in routes[w.name]],
            }
            for w in worlds
        ],
        "skipped_world_seeds": skipped,
        "style": None if args.world or args.ood else args.style,
        "model": str(model),
        **({"models": [str(m) for m in models]} if multi else {}),
        "alpha": args.alpha,
        "betas": betas,
        "seeds": seeds,
        "timeout_s": args.timeout,
        "goal_tolerance_m": 3.0,
        "command": " ".join(["bushwhack", "experiment", "nav", *sys.argv[3:]])
        if sys.argv[1:3] == ["experiment", "nav"]
        else None,
        "settings": settings,
        "commit": git_commit(),
    }
    if args.ood:
        meta["ood"] = {"launch": OOD_LAUNCH, "sets": record_sets}
    if variants:
        meta["variants"] = {n: {**variant_of(n).__dict__, "beta": variant_beta(n, args.variant_beta)} for n in variants}
        meta["variant_beta"] = args.variant_beta
    if args.shift:
        meta["shift"] = args.shift
    meta["perception"] = args.perception
    if AUTO_BETA in betas:
        meta["online_beta"] = online_beta_settings(args.set)

    from stack.experiments.stackpool import ExecutorError

    try:
        executor = make_executor(args, out)
    except ExecutorError as e:
        _say(f"bushwhack experiment nav: {e}")
        return 2
    new: list[dict] = []

    def write(final: bool) -> dict:
        report = {
            **meta,
            "complete": final and len(results) == len(specs),
            "planned_trials": len(specs),
            "finished_trials": len(results),
            "summary": summarise(
                results, cast("list[float | str]", betas), args.timeout, betas[0] if variants else None
            ),
            **(
                {
                    "per_model": per_model_summaries(
                        results, models, cast("list[float | str]", betas), args.timeout, betas[0] if variants else None
                    )
                }
                if multi
                else {}
            ),
            "throughput": throughput_summary(
                new, time.monotonic() - t0, args.timeout, {"jobs": args.jobs, **executor.stats()}
            ),
            "trials": sorted(results, key=lambda r: (r["world"], r["route"], r["seed"], beta_order(r["beta"]))),
            "wall_s": time.monotonic() - t0,
        }
        tmp = out / "results.json.tmp"
        tmp.write_text(json.dumps(report, indent=2))
        tmp.replace(out / "results.json")
        return report

    write(False)
    from stack.progress import bar

    progress = bar(len(pending), "trials", "trial")
    try:
        for n, r in enumerate(executor.run(pending), 1):
            results.append(r)
            new.append(r)
            write(False)
            eta = (time.monotonic() - t0) / n * (len(pending) - n)
            outcome = "success" if r["success"] else ("failure" if r["ok"] else f"ERROR {r['error']}")
            outcome += " (left the world)" if r.get("left_world") else ""
            took = "" if r["time_s"] is None else f" {r['time_s']:.1f} s"
            retried = f" (retried: {r['retried_because']})" if r.get("retried_because") else ""
            label = f"variant={r['beta']:<17}" if variants else f"β={fmt_beta(r['beta'], '<5')}"
            on = f" model {Path(r['model']).name}" if multi else ""
            line = (
                f"[{n}/{len(pending)}] {label}{on} {r['world']} {r['route']:<14} seed {r['seed']}: "
                f"{outcome}{took}{retried}   (eta {eta / 60:.1f} min)"
            )
            if progress.disable:
                _say(line)
            else:  # above the bar
                progress.write(line, file=sys.stderr)
            progress.update(1)
    finally:
        progress.close()
        executor.close()
    report = write(True)
    summary = report["summary"]
    if multi and not args.json:
        for m, rows in report["per_model"].items():
            print(f"model {m}:\n{table(rows)}\n")
        print(f"pooled over {len(models)} models ((world, route, seed, model) paired):")
    if variants:
        print(table(summary))
        print(throughput_line(report["throughput"]))
        print(f"wrote {out / 'results.json'}")
        return 0 if all(r["ok"] for r in results) else 1
    figure = plot_summary(summary, out / "nav_benchmark.png")
    example_png = plot_examples(out, f"{example[0]} {example[1]}") if example else None
    if args.json:
        print(json.dumps(report, indent=2))
    else:
        print(table(summary))
        print(throughput_line(report["throughput"]))
        print(f"wrote {out / 'results.json'}, {figure}" + (f", {example_png}" if example_png else ""))
    return 0 if all(r["ok"] for r in results) else 1


class FreshStackExecutor:
    """The old path: a new `bushwhack launch` for every trial (run_trial_retrying), `jobs` at a time."""

    name = "fresh"

    def __init__(self, jobs: int):
        self.jobs = max(1, jobs)

    def run(self, specs: list[TrialSpec]):
        with ThreadPoolExecutor(max_workers=self.jobs) as pool:
            yield from pool.map(run_trial_retrying, specs)

    def stats(self) -> dict:
        return {"executor": self.name}

    def close(self) -> None:
        pass


def make_executor(args: argparse.Namespace, out: Path):
    """The trial executor the arguments ask for; Ray is imported only when chosen."""
    if args.fresh_stacks:
        return FreshStackExecutor(args.jobs)
    log_dir = str(out / "launch")
    if args.executor == "ray":
        from stack.experiments.ray_executor import RayExecutor

        return RayExecutor(args.jobs, address=args.address, wall_timeout_s=args.wall_timeout, log_dir=log_dir)
    from stack.experiments.stackpool import LocalExecutor

    return LocalExecutor(args.jobs, wall_timeout_s=args.wall_timeout, log_dir=log_dir)


def throughput_summary(records: list[dict], wall_s: float, timeout_s: float, executor: dict) -> dict:
    """How fast the trials of this run went: aggregate real-time factor (simulated seconds of every trial
    / wall seconds of the run, stack start-ups included) and trials per minute."""
    sim_s = sum(trial_sim_s(r, timeout_s) for r in records)
    overheads = [r["overhead_s"] for r in records if r.get("overhead_s") is not None]
    return {
        **executor,
        "trials": len(records),
        "wall_s": wall_s,
        "sim_s": sim_s,
        "aggregate_rtf": sim_s / wall_s if wall_s > 0 and records else None,
        "trials_per_minute": 60.0 * len(records) / wall_s if wall_s > 0 and records else None,
        "mean_overhead_s": float(np.mean(overheads)) if overheads else None,
        "max_overhead_s": float(np.max(overheads)) if overheads else None,
        "retried": sum(1 for r in records if r.get("retried_because")),
        "errors": sum(1 for r in records if not r.get("ok")),
        "left_world": sum(1 for r in records if r.get("left_world")),  # the vehicle left the world (sim/boundary.py)
    }


def trial_sim_s(record: dict, timeout_s: float) -> float:
    """Simulated seconds of one trial: its lockstep ticks when known, else the mission's time (the timeout
    for a failure), 0 for a trial that did not run."""
    if record.get("sim_s") is not None:
        return float(record["sim_s"])
    if not record.get("ok"):
        return 0.0
    return float(record["time_s"]) if record.get("success") and record.get("time_s") is not None else timeout_s


def throughput_line(t: dict) -> str:
    def f(value, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    return (
        f"throughput ({t.get('executor')}, {t.get('jobs')} jobs): {t['trials']} trials in {t['wall_s']:.0f} s, "
        f"aggregate {f(t['aggregate_rtf'], '.1f')}x real time, {f(t['trials_per_minute'], '.1f')} trials/min, "
        f"reset to first tick {f(t['mean_overhead_s'], '.2f')} s mean, {t['retried']} retried"
    )


def run_trial_retrying(spec: TrialSpec, attempts: int = 2) -> dict:
    """run_trial, once more when the run itself failed (a module that did not start in time on a busy
    machine): a lockstep trial is deterministic, so a rerun is the same trial. Navigation failures are
    results, never retried."""
    first_error = None
    for attempt in range(attempts):
        record = run_trial(spec)
        if record["ok"]:
            break
        first_error = first_error or record["error"]
        _say(
            f"trial {spec.world_name} {spec.route} seed {spec.seed} β={spec.beta}: {record['error']}"
            + ("; retrying" if attempt + 1 < attempts else "")
        )
    record["attempts"] = attempt + 1
    record["retried_because"] = first_error if attempt else None
    return record


def summarise_file(out: Path, as_json: bool) -> int:
    """Re-summarise an existing results.json (complete or not) and redraw its figure."""
    path = out / "results.json"
    try:
        report = json.loads(path.read_text())
        variants = bool(report.get("variants"))
        betas = [b if isinstance(b, str) else float(b) for b in report["betas"]]
        summary = summarise(report["trials"], betas, float(report["timeout_s"]), betas[0] if variants else None)
    except (OSError, ValueError, KeyError, TypeError) as e:
        _say(f"bushwhack experiment nav --summarise: cannot read {path}: {e}")
        return 2
    report["summary"] = summary
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(report, indent=2))
    tmp.replace(path)
    figure = None if variants else plot_summary(summary, out / "nav_benchmark.png")
    wrote = f"{path}, {figure}" if figure else str(path)
    print(
        json.dumps(report, indent=2)
        if as_json
        else f"{table(summary)}\n{report['finished_trials']} of {report['planned_trials']} trials; wrote {wrote}"
    )
    return 0


JOINT_KEYS = ("model", "alpha", "seeds", "timeout_s", "goal_tolerance_m", "shift", "ood", "perception")
JOINT_SETTINGS = ("sets", "perception")  # settings.<key>: the --set overrides and the perception model


def git_commit() -> str | None:
    """HEAD of the checkout the sweep runs from ('+dirty' when tracked files have local changes), or None."""
    from stack.record.metadata import git_revision

    rev = git_revision()
    if not rev["git_revision"]:
        return None
    return rev["git_revision"] + ("+dirty" if rev["git_dirty"] == "true" else "")


def joint_differences(report: dict, first: dict, allow_other_commits: bool = False) -> list[str]:
    """What keeps `report`'s trials from pairing with `first`'s: the keys that differ, with both values."""
    differ = [k for k in JOINT_KEYS if report.get(k) != first.get(k)]
    mine, theirs = report.get("settings") or {}, first.get("settings") or {}
    differ += [
        f"settings.{k} ({mine.get(k)!r} vs {theirs.get(k)!r})" for k in JOINT_SETTINGS if mine.get(k) != theirs.get(k)
    ]
    if not allow_other_commits and report.get("commit") != first.get("commit"):
        differ.append(f"commit ({report.get('commit')} vs {first.get('commit')}; --allow-other-commits to join)")
    differ += ["worlds"] if _world_keys(report) != _world_keys(first) else []
    return differ


def _world_keys(report: dict) -> list[tuple]:
    """What makes two sweeps' worlds the same (not the path they were generated into)."""
    return [(w.get("name"), w.get("generator_seed"), tuple(w.get("routes", []))) for w in report.get("worlds", [])]


def summarise_joint(outs: list[Path], as_json: bool, allow_other_commits: bool = False) -> int:
    """One paired table over the variants of several sweeps of the same triples (read only, writes nothing)."""
    reports = []
    for out in outs:
        path = out / "results.json"
        try:
            reports.append((path, json.loads(path.read_text())))
        except (OSError, ValueError) as e:
            _say(f"bushwhack experiment nav --summarise: cannot read {path}: {e}")
            return 2
    first_path, first = reports[0]
    labels: list[float | str] = []
    trials: list[dict] = []
    for path, report in reports:
        if not report.get("variants"):
            _say(f"bushwhack experiment nav --summarise --with: {path} is a β sweep, not a --variants sweep")
            return 2
        differ = joint_differences(report, first, allow_other_commits)
        if differ:
            _say(
                f"bushwhack experiment nav --summarise --with: {path} differs from {first_path} in "
                f"{', '.join(differ)}: its trials are not paired with those"
            )
            return 2
        clash = [b for b in report["betas"] if b in labels]
        if clash:
            _say(f"bushwhack experiment nav --summarise --with: variant(s) {clash} of {path} are in two sweeps")
            return 2
        labels += report["betas"]
        trials += report["trials"]
    summary = summarise(trials, labels, float(first["timeout_s"]), labels[0])
    if as_json:
        commits = [r.get("commit") for _, r in reports]
        print(json.dumps({"sweeps": [str(p) for p, _ in reports], "commits": commits, "summary": summary}, indent=2))
    else:
        print(f"{table(summary)}\n{len(complete_triples(trials, labels))} triples paired across {len(reports)} sweeps")
    return 0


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


def complete_triples(results: list[dict], betas: list[float | str]) -> dict[tuple, dict]:
    """(world, route, seed, model) → {β: record} for the triples that ran without error under every β (one
    model per sweep unless --models: then each model's run of a triple is paired on its own)."""
    by_triple: dict[tuple, dict] = {}
    for r in results:
        by_triple.setdefault((r["world"], r["route"], r["seed"], r.get("model")), {})[str(r["beta"])] = r
    return {k: v for k, v in by_triple.items() if all(str(b) in v and v[str(b)]["ok"] for b in betas)}


def summarise(
    results: list[dict], betas: list[float | str], timeout_s: float, reference: float | str | None = None
) -> list[dict]:
    """Per β (or variant) over the complete triples (paired): success with a Wilson 95 % interval, exact
    McNemar p against β = 0 (or the `reference` variant) and against the best, mean time with failures at
    the timeout, SCT, average speed."""
    triples = complete_triples(results, betas)
    keys = sorted(triples)
    outcome = {b: [triples[k][str(b)] for k in keys] for b in betas}
    success = {b: [bool(r["success"]) for r in rs] for b, rs in outcome.items()}
    best = max(betas, key=lambda b: (sum(success[b]), -beta_order(b)[0])) if keys else None
    errors = {b: sum(1 for r in results if str(r["beta"]) == str(b) and not r["ok"]) for b in betas}
    times = {
        b: [r["time_s"] if r["success"] and r["time_s"] is not None else timeout_s for r in rs]
        for b, rs in outcome.items()
    }
    rows = []
    for beta in betas:
        rs, ok = outcome[beta], success[beta]
        n, k = len(rs), sum(ok)
        wins = [r for r in rs if r["success"]]
        speeds = [r["average_speed"] for r in wins if r["average_speed"] is not None]
        accuracy = [r["map_accuracy"] for r in rs if r.get("map_accuracy") is not None]
        seen = [r["seen_fraction"] for r in rs if r.get("seen_fraction") is not None]
        scts = [sct(r["success"], r["time_s"], r["reference_time_s"]) for r in rs if r["reference_time_s"] is not None]
        base = reference if reference is not None else 0.0
        vs0 = mcnemar_exact(ok, success[base]) if base in success and n else None
        vs_best = mcnemar_exact(ok, success[best]) if best is not None and n else None
        time_vs = paired_time_ratio(times[beta], times[base]) if base in times and n else None
        cluster = (
            cluster_bootstrap(ok, success[base], times[beta], times[base], [k[0] for k in keys], [k[1] for k in keys])
            if base in times and n
            else None
        )
        rows.append(
            {
                "beta": beta,
                "trials": n,
                "successes": k,
                "errors": errors[beta],
                "left_world": sum(1 for r in rs if r.get("left_world")),
                "success_rate": k / n if n else None,
                "success_ci95": list(wilson_interval(k, n)) if n else None,
                "mcnemar_p_vs_beta0": vs0["p"] if vs0 else None,  # vs `reference` when given
                "reference": base,
                "discordant_vs_beta0": [vs0["a_only"], vs0["b_only"]] if vs0 else None,
                "best_beta": best,
                "best_is_post_hoc": True,  # the best is chosen on these same trials: its p is not a test
                "mcnemar_p_vs_best": vs_best["p"] if vs_best else None,
                "discordant_vs_best": [vs_best["a_only"], vs_best["b_only"]] if vs_best else None,
                "mean_time_with_failures_s": mean_time_with_failures(ok, [r["time_s"] for r in rs], timeout_s)
                if n
                else None,
                "time_ratio_vs_beta0": time_vs["ratio"] if time_vs else None,  # mean time / the reference's
                "time_ratio_ci95": time_vs["ci95"] if time_vs else None,
                "time_p_vs_beta0": time_vs["p"] if time_vs else None,
                "time_p_floor": time_vs["p_floor"] if time_vs else None,  # 1/(R+1): the smallest p it can say
                "time_p_resamples": time_vs["resamples"] if time_vs else None,
                "success_diff_vs_beta0": cluster["success_diff"] if cluster else None,
                "success_diff_cluster_ci95": cluster["success_diff_ci95"] if cluster else None,
                "time_ratio_cluster_ci95": cluster["time_ratio_ci95"] if cluster else None,
                "cluster": {k: cluster[k] for k in ("worlds", "routes", "resamples")} if cluster else None,
                "sct": float(np.mean(scts)) if scts else None,
                "average_speed": float(np.mean(speeds)) if speeds else None,
                "average_speed_std": float(np.std(speeds)) if speeds else None,
                "time_to_goal_s": float(np.mean([r["time_s"] for r in wins])) if wins else None,
                "map_accuracy": float(np.mean(accuracy)) if accuracy else None,  # trials' means of map_quality
                "seen_fraction": float(np.mean(seen)) if seen else None,
            }
        )
    return rows


def table(summary: list[dict]) -> str:
    """The summary as a markdown table (the tables in docs/results/ are this output)."""
    reference = summary[0].get("reference", 0.0) if summary else 0.0
    versus = "β=0" if reference == 0.0 else str(reference)
    lines = [
        f"| {'β' if versus == 'β=0' else 'variant'} | successes / trials | success rate (95 % CI) | "
        f"McNemar p vs {versus} | p vs best (post hoc) | "
        "mean time, failures at timeout (s) | SCT | avg speed of successes (m/s) | "
        f"mean time / {versus}'s (95 % CI), paired p | "
        f"cluster 95 % CI (worlds, routes): success − {versus}'s / time ratio | map accuracy / seen |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]

    def f(value, spec: str) -> str:
        return "-" if value is None else format(value, spec)

    for r in summary:
        ci = r["success_ci95"]
        rate = "-" if ci is None else f"{r['success_rate']:.0%} ({ci[0]:.0%}–{ci[1]:.0%})"
        best = " (best, post hoc)" if r["beta"] == r["best_beta"] else ""
        lines.append(
            f"| {fmt_beta(r['beta'], '')}{best} | {r['successes']} / {r['trials']} | {rate} | "
            f"{f(r['mcnemar_p_vs_beta0'], '.3g')} | {f(r['mcnemar_p_vs_best'], '.3g')} | "
            f"{f(r['mean_time_with_failures_s'], '.1f')} | {f(r['sct'], '.3f')} | "
            f"{f(r['average_speed'], '.2f')} | {time_ratio_text(r)} | {cluster_text(r)} | "
            f"{f(r.get('map_accuracy'), '.3f')} / {f(r.get('seen_fraction'), '.2f')} |"
        )
    return "\n".join(lines)


def time_ratio_text(row: dict) -> str:
    ratio, ci = row.get("time_ratio_vs_beta0"), row.get("time_ratio_ci95")
    if ratio is None or ci is None:
        return "-"
    if row["beta"] == row.get("reference"):
        return "1"
    return f"{ratio:.3f} ({ci[0]:.3f}–{ci[1]:.3f}), {p_text(row['time_p_vs_beta0'], row.get('time_p_resamples'))}"


def cluster_text(row: dict) -> str:
    """The cluster-bootstrap intervals of the success difference (points) and the time ratio."""
    d, r = row.get("success_diff_cluster_ci95"), row.get("time_ratio_cluster_ci95")
    if d is None or r is None:
        return "-"
    if row["beta"] == row.get("reference"):
        return "0 / 1"
    return f"{d[0]:+.0%} to {d[1]:+.0%} / {r[0]:.3f}–{r[1]:.3f}"


def plot_summary(summary: list[dict], path: Path) -> Path:
    """Success rate with its Wilson interval, mean time (failures at the timeout), SCT and average speed
    per β; online β ('auto') in its own column."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in summary if r["trials"]]
    fixed = [r for r in rows if r["beta"] != AUTO_BETA]
    x_of = {id(r): float(r["beta"]) for r in fixed}
    auto_x = (max(x_of.values()) if x_of else 0.0) + 0.2
    for r in rows:
        x_of.setdefault(id(r), auto_x)
    fig, axes = plt.subplots(2, 2, figsize=(9, 6.5), sharex=True)
    (a_rate, a_time), (a_sct, a_speed) = axes
    xs = [x_of[id(r)] for r in rows]
    rate = np.array([100 * r["success_rate"] for r in rows])
    low = np.array([100 * r["success_ci95"][0] for r in rows])
    high = np.array([100 * r["success_ci95"][1] for r in rows])
    a_rate.errorbar(xs, rate, yerr=[rate - low, high - rate], fmt="o-", capsize=4, color="tab:blue")
    a_rate.set_ylabel("success rate (%), Wilson 95 %")
    a_rate.set_ylim(0, 100)
    a_time.plot(xs, [r["mean_time_with_failures_s"] for r in rows], "s-", color="tab:purple")
    a_time.set_ylabel("mean time, failures at timeout (s)")
    a_sct.plot(xs, [np.nan if r["sct"] is None else r["sct"] for r in rows], "d-", color="tab:green")
    a_sct.set_ylabel("SCT")
    a_sct.set_ylim(0, 1)
    speed = np.array([np.nan if r["average_speed"] is None else r["average_speed"] for r in rows])
    spread = np.array([0.0 if r["average_speed_std"] is None else r["average_speed_std"] for r in rows])
    a_speed.errorbar(xs, speed, yerr=spread, fmt="^-", capsize=4, color="tab:red")
    a_speed.set_ylabel("avg speed of successes (m/s, ± sd)")
    ticks = [x_of[id(r)] for r in rows]
    labels = [fmt_beta(r["beta"], "") for r in rows]
    for ax in (a_sct, a_speed):
        ax.set_xticks(ticks, labels)
        ax.set_xlabel("risk weight β (α = 0.1)")
    for ax in axes.ravel():
        ax.grid(alpha=0.3)
    fig.suptitle(f"navigation benchmark: {rows[0]['trials'] if rows else 0} paired trials per β")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def plot_examples(out: Path, route: str) -> Path | None:
    """Trajectories for β = 0 and β = 0.6 from the same start and goal, over the true semantic map."""
    from stack.record.plots import collect

    logs = {beta: out / f"example_beta{beta:g}.mcap" for beta in EXAMPLE_BETAS}
    if not all(p.exists() for p in logs.values()):
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 5))
    drawn_map = False
    for beta, color in zip(EXAMPLE_BETAS, ("tab:red", "tab:blue")):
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
            ax.imshow(
                np.where(grid["label"] < 0, np.nan, grid["label"]),
                origin="lower",
                cmap="Greens",
                alpha=0.5,
                extent=(x0, x0 + w * res, y0, y0 + h * res),
                vmin=0,
                vmax=1.5,
            )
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
