"""`bushwhack world generate | show | physics`: generated test worlds and the simulator's calibration."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_world(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("world", help="generate test worlds, show a world, measure the physics")
    names = p.add_subparsers(dest="world_command", required=True)
    g = names.add_parser("generate", help="write a generated test world (deterministic in --seed)")
    g.add_argument("--seed", type=int, required=True, help="generator seed (development range 0-9999)")
    g.add_argument("--style", default="mixed", help="mixed | blobs | belts (default mixed)")
    g.add_argument("--routes", type=int, default=8, help="number of routes (default 8)")
    g.add_argument(
        "--goals-in-vegetation",
        type=float,
        default=1.0,
        help="share of goals inside vegetation (default 1.0, as in the paper)",
    )
    g.add_argument("-o", "--output", required=True, help="world file to write (YAML)")
    g.add_argument("--json", action="store_true", help="print the route measurements as JSON")
    g.set_defaults(func=_generate)
    s = names.add_parser("show", help="what a world really contains: class shares, bush density, routes")
    s.add_argument("world", help="world file (e.g. worlds/default.yaml or a generated one)")
    s.add_argument("--seed", type=int, default=0, help="simulator seed (bushes are drawn per seed)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=_show)
    ph = names.add_parser("physics", help="traction, soft-bush drag and odometry drift, measured (about a minute)")
    ph.add_argument("--json", action="store_true")
    ph.set_defaults(func=_physics)


def _fail(text: str) -> int:
    print(f"bushwhack world: {text}", file=sys.stderr)
    return 2


def _generate(args: argparse.Namespace) -> int:
    from dataclasses import asdict

    from sim.worldgen import STYLES, RouteCriteria, generate_world, write_world
    from stack.config import ConfigError, check_config

    if args.style not in STYLES:
        return _fail(f"--style: unknown style '{args.style}' (styles: {', '.join(sorted(STYLES))})")
    try:
        criteria = RouteCriteria(count=args.routes, goal_in_vegetation=args.goals_in_vegetation)
        check_config(criteria)
        world = generate_world(args.seed, args.style, criteria)
        stats = write_world(world, args.output)
    except (ValueError, ConfigError, OSError) as e:
        return _fail(str(e))
    if args.json:
        print(json.dumps([asdict(s) for s in stats], indent=2))
    else:
        print(f"wrote {args.output}: {len(stats)} routes, {sum(s.has_detour for s in stats)} with a detour")
        for s in stats:
            print(
                f"  {s.name:<16} {s.length_m:5.1f} m  exposure {s.exposure:.2f}  goal {s.goal_class} "
                f"{s.goal_depth_m:.1f} m deep  detour {'yes' if s.has_detour else 'no'}"
            )
    return 0


def world_contents(path: str | Path, seed: int = 0) -> dict:
    """Class shares and real bush density (after spacing and edge rejection) of the test area."""
    from sim.world import World

    world = World.load(path, seed)
    fractions = world.class_fractions("test")
    b = world.areas["test"]
    area = (b[2] - b[0]) * (b[3] - b[1])
    inside = world.bushes_in("test")
    veg_area = fractions.get(world.config.bushes.label, 0.0) * area
    rigid = int((world.bushes.rigid & inside).sum())
    return {
        "world": str(path),
        "seed": seed,
        "test_area_m2": area,
        "class_fractions": fractions,
        "configured_density_per_m2": world.config.bushes.density,
        "bushes": int(inside.sum()),
        "rigid_bushes": rigid,
        "bushes_per_m2_vegetation": float(inside.sum()) / veg_area if veg_area else 0.0,
        "rigid_per_m2_vegetation": rigid / veg_area if veg_area else 0.0,
        "routes": len(world.config.routes),
    }


def _show(args: argparse.Namespace) -> int:
    from stack.config import ConfigError

    try:
        info = world_contents(args.world, args.seed)
    except (ConfigError, OSError, ValueError) as e:
        return _fail(str(e))
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    shares = ", ".join(f"{k} {v:.0%}" for k, v in info["class_fractions"].items())
    print(
        f"{info['world']} (seed {info['seed']}): test area {info['test_area_m2']:.0f} m², {shares}; "
        f"{info['bushes']} bushes ({info['rigid_bushes']} rigid) = {info['bushes_per_m2_vegetation']:.3f}/m² of "
        f"vegetation ({info['rigid_per_m2_vegetation']:.3f}/m² rigid; configured "
        f"{info['configured_density_per_m2']:g}/m² before rejection); {info['routes']} routes"
    )
    return 0


def _physics(args: argparse.Namespace) -> int:
    from sim.calibration import measure, report

    m = measure()
    print(json.dumps(m, indent=2) if args.json else report(m))
    return 0
