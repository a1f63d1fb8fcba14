"""`bushwhack experiment drift`: the state estimator against wheel odometry on scripted pybullet drives.

Straight drives in worlds/bush_field.yaml at each commanded speed: on dirt, through vegetation (soft
bushes on the way), at isolated soft bushes and at isolated rigid bushes (a stall). For each drive: the
true distance, the end-point error of the wheel odometry and of the fused estimate, and the stalls the
estimator detected. Drift per metre = end-point error / true distance (for a stalled drive the true
distance stops growing, so its error is reported in metres too).
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import asdict, dataclass

import numpy as np

from stack.estimation.config import FilterConfig
from stack.estimation.filter import StateEstimator


@dataclass(frozen=True)
class Drive:
    terrain: str
    commanded_speed: float  # m/s
    true_distance: float  # m (true path length)
    odometry_error: float  # m, |wheel odometry − true| at the end
    estimate_error: float  # m, |fused estimate − true| at the end
    tractions: tuple[int, ...]  # the estimator's traction after each wheel sample
    stall_count: int


def scripted_drive(
    sim, terrain: str, x: float, y: float, duration: float, speed: float, config: FilterConfig | None = None
) -> Drive:
    """Drive east at `speed` from (x, y), feeding the sim's IMU and wheel samples to a fresh estimator."""
    sim.place(x, y, 0.0)
    odom = sim.odometry()
    estimator = StateEstimator(config or FilterConfig(), sim.vehicle_config.wheel_radius)
    estimator.reset(odom.x, odom.y, odom.yaw, sim.time_ns)
    wheel = speed / sim.vehicle_config.wheel_radius
    out = sim.step(duration, command=(wheel, wheel))
    samples = sorted(
        [(s.stamp_ns, 0, s) for s in out.imu] + [(o.stamp_ns, 1, o) for o in out.odometry], key=lambda e: (e[0], e[1])
    )
    tractions = []
    for stamp, kind, sample in samples:
        if kind == 0:
            estimator.imu(stamp, sample.linear_acceleration, sample.angular_velocity)
        else:
            estimator.wheels(stamp, sample.wheel_speeds)
            tractions.append(int(estimator.traction))
    truth = [g.position[:2] for g in out.ground_truth]
    end, od, est = truth[-1], out.odometry[-1], estimator.output()
    return Drive(
        terrain,
        speed,
        float(sum(np.hypot(*(b - a)) for a, b in zip(truth, truth[1:]))),
        math.hypot(od.x - end[0], od.y - end[1]),
        math.hypot(est.x - end[0], est.y - end[1]),
        tuple(tractions),
        est.stall_count,
    )


def drives(speed: float, per_kind: int = 3, seed: int = 0) -> list[Drive]:
    """Dirt, vegetation and `per_kind` soft and rigid isolated bushes at `speed` m/s."""
    from sim.simulator import Simulator
    from sim.trials import isolated_bushes

    out: list[Drive] = []
    with Simulator("worlds/bush_field.yaml", seed=seed, perception="none") as sim:
        out.append(scripted_drive(sim, "dirt", 3.0, 20.0, 5.0 if speed <= 3 else 3.0, speed))
        out.append(scripted_drive(sim, "vegetation", 25.0, 5.0, 8.0, speed))
        bushes = sim.world.bushes
        counts = {"soft": 0, "stalled": 0}
        for i in isolated_bushes(sim.world, clearance=5.0):
            kind = "stalled" if bushes.rigid[i] else "soft"
            if counts[kind] >= per_kind:
                continue
            counts[kind] += 1
            centre = bushes.position[i]
            start_x = float(centre[0] - bushes.radius[i] - sim.half_footprint[0] - 4.0)
            out.append(scripted_drive(sim, kind, start_x, float(centre[1]), 5.0, speed))
            if min(counts.values()) >= per_kind:
                break
    return out


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--speeds", type=float, nargs="+", default=[3.0, 5.0], help="commanded speeds (m/s)")
    p.add_argument("--bushes", type=int, default=3, help="isolated soft and rigid bushes per speed")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    rows = []
    for speed in args.speeds:
        all_drives = drives(speed, args.bushes)
        for terrain in ("dirt", "vegetation", "soft", "stalled"):
            ds = [d for d in all_drives if d.terrain == terrain]
            if not ds:
                continue
            metres = sum(d.true_distance for d in ds)
            rows.append(
                {
                    "speed": speed,
                    "terrain": terrain,
                    "drives": len(ds),
                    "true_m": metres,
                    "odometry_per_m": sum(d.odometry_error for d in ds) / metres,
                    "estimate_per_m": sum(d.estimate_error for d in ds) / metres,
                    "odometry_error_m": float(np.mean([d.odometry_error for d in ds])),
                    "estimate_error_m": float(np.mean([d.estimate_error for d in ds])),
                    "stalls_detected": sum(d.stall_count for d in ds),
                    "drives_detail": [{k: v for k, v in asdict(d).items() if k != "tractions"} for d in ds],
                }
            )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    print(
        "| speed (m/s) | terrain | drives | true m | odometry error per m | estimate error per m | "
        "mean end error odometry / estimate (m) | stalls detected |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['speed']:g} | {r['terrain']} | {r['drives']} | {r['true_m']:.1f} | {r['odometry_per_m']:.3f} | "
            f"{r['estimate_per_m']:.3f} | {r['odometry_error_m']:.2f} / {r['estimate_error_m']:.2f} | "
            f"{r['stalls_detected']} |"
        )
    return 0
