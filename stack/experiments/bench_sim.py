"""`bushwhack bench sim`: the simulator's realtime factor with the semantic patch and with the lidar
(the pure library, DIRECT mode; see sim/bench.py)."""

from __future__ import annotations

import argparse
import json

from sim.bench import run_benchmark


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="worlds/default.yaml")
    p.add_argument("--physics-hz", type=float, default=200.0)
    p.add_argument("--duration", type=float, default=30.0, help="sim seconds per mode")
    p.add_argument("--density", type=float, default=-1.0, help="bush density override; < 0 keeps the world's")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    results = run_benchmark(args.physics_hz, args.duration, None if args.density < 0 else args.density, args.world)
    if args.json:
        print(json.dumps(results, indent=2))
        return 0
    for r in results:
        print(
            f"{r['perception']:>6}: {r['realtime_factor']:6.1f}x real time  (physics {r['physics_hz']:.0f} Hz, "
            f"{r['bushes']} bushes, {r['rigid_bushes']} rigid, {r['scans']} scans, "
            f"~{r['points_per_scan']} points/scan)"
        )
    return 0
