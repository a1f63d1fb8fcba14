"""Simulator benchmark: real-time factor headless, with the semantic patch and with the lidar.

    python -m sim.bench [--physics-hz 100] [--duration 30] [--density 0.12] [--json]

Prints one line per mode with the world size and obstacle count (the `bushwhack bench sim` command
can call `run_benchmark`). Timing figures belong here, not in tests.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Literal

from sim.config import SimOptions, load_world_config
from sim.driver import DataCollectionDriver
from sim.simulator import Simulator


def measure(
    world: str = "worlds/default.yaml",
    perception: Literal["lidar", "patch", "both", "none"] = "patch",
    physics_hz: float = 100.0,
    duration: float = 30.0,
    period: float = 0.05,
    seed: int = 0,
    overrides: dict | None = None,
) -> dict:
    """Drive the data-collection driver for `duration` s of sim time; return the real-time factor etc."""
    cfg = load_world_config(world, overrides)
    sim = Simulator(cfg, seed=seed, options=SimOptions(physics_rate_hz=physics_hz, perception=perception))
    c = sim.vehicle_config
    area = sim.world.areas["train"]
    driver = DataCollectionDriver(area, c.wheel_radius, c.track_width, c.max_wheel_speed, seed=seed)
    gt = sim.ground_truth()
    scans = points = 0
    start = time.perf_counter()
    for _ in range(int(round(duration / period))):
        out = sim.step(period, command=driver.command(sim.time, (gt.position[0], gt.position[1], gt.yaw)))
        gt = out.ground_truth[-1] if out.ground_truth else gt
        scans += len(out.scans)
        points += sum(len(s) for s in out.scans)
    wall = time.perf_counter() - start
    result = dict(
        world=cfg.name,
        size_m=list(cfg.size),
        bushes=len(sim.world.bushes),
        rigid_bushes=sim.world.bushes.rigid_count,
        perception=perception,
        physics_hz=physics_hz,
        sim_seconds=duration,
        wall_seconds=round(wall, 3),
        realtime_factor=round(duration / wall, 1),
        scans=scans,
        points_per_scan=round(points / scans) if scans else 0,
        lidar_rays=sim.lidar.ray_count if perception in ("lidar", "both") else 0,
    )
    sim.close()
    return result


def run_benchmark(
    physics_hz: float = 100.0, duration: float = 30.0, density: float | None = 0.12, world: str = "worlds/default.yaml"
) -> list[dict]:
    """Patch mode and lidar mode (each sensor at its configured rate, 10 Hz by default)."""
    overrides = {"bushes.density": density} if density is not None else None
    return [measure(world, mode, physics_hz, duration, overrides=overrides) for mode in ("patch", "lidar")]


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--world", default="worlds/default.yaml")
    parser.add_argument("--physics-hz", type=float, default=100.0)
    parser.add_argument("--duration", type=float, default=30.0, help="sim seconds per mode")
    parser.add_argument(
        "--density",
        type=float,
        default=0.12,
        help="bush density override (0.12 gives > 300 bushes in the default world); <0: keep",
    )
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    density = None if args.density is not None and args.density < 0 else args.density
    results = run_benchmark(args.physics_hz, args.duration, density, args.world)
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for r in results:
        print(
            f"{r['perception']:>6}: {r['realtime_factor']:6.1f}x real time  (physics {r['physics_hz']:.0f} Hz, "
            f"world {r['world']} {r['size_m'][0]:.0f}x{r['size_m'][1]:.0f} m, {r['bushes']} bushes "
            f"({r['rigid_bushes']} rigid), {r['scans']} scans, ~{r['points_per_scan']} points/scan)"
        )


if __name__ == "__main__":
    main()
