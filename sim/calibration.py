"""Physics calibration measured on the simulator: traction, soft-bush drag, odometry drift.

`bushwhack world physics [--json]` prints these figures; docs/tutorials/benchmark.md quotes them. Nothing here is
fitted: each figure is a scripted drive on real pybullet (DIRECT) and a measurement of its outcome.

- Traction: at full command on dirt with an extra linear drag c (N·s/m), the robot settles where
  c·v equals what the wheels can push; the largest such force over a sweep of c is the traction limit,
  and the wheel slip (1 − v / wheel rim speed) says how close to it a load is.
- Soft bushes: the drag of a fully engaged soft bush, F = (c1 + c2·v)·v plus the vegetation's own
  drag, evaluated at full speed for the world's bush draws, against that traction; and the measured
  speed of the robot driving through isolated soft bushes at 3 and 5 m/s.
- Odometry drift per metre (|odometry − true| / true distance): on dirt, through vegetation with soft
  bushes (straight lines clear of rigid bushes), and stalled against a rigid bush (per second, as the
  true distance stops growing).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sim.config import GroundPhysics, WorldConfig, load_world_config
from sim.simulator import Simulator
from sim.trials import bush_trial, isolated_bushes

CALIBRATION_WORLD = "worlds/bush_field.yaml"  # dirt strip, then vegetation with sparse isolated bushes
VEGETATION_WORLD = "worlds/default.yaml"  # its test-area blocks: vegetation at the benchmark's density
TRACTION_DRAGS = (0.0, 200.0, 400.0, 600.0, 800.0, 1000.0, 1400.0)


def _full_speed_wheel(sim: Simulator) -> float:
    return sim.vehicle_config.max_wheel_speed


def traction_sweep(sim: Simulator, drags: tuple[float, ...] = TRACTION_DRAGS, duration: float = 4.0) -> list[dict]:
    """Steady speed, rim speed, resisting force and slip at full command on dirt with extra drag c."""
    base = sim.world.config
    dirt = base.classes.index("dirt")
    rows = []
    w = _full_speed_wheel(sim)
    for c in drags:
        physics = dict(base.ground_physics)
        physics[base.classes[dirt]] = GroundPhysics(float(c), 0.0)
        sim.reset(dataclasses.replace(base, ground_physics=physics), sim.seed, pose=(3.0, 3.0, math.pi / 2))
        out = sim.step(duration, command=(w, w))
        tail = max(1, len(out.ground_truth) // 4)
        v = float(np.mean([g.forward_speed for g in out.ground_truth[-tail:]]))
        rim = float(np.mean([o.forward_speed for o in out.odometry[-tail:]]))
        rows.append(
            {
                "drag_n_s_per_m": float(c),
                "speed_m_s": v,
                "rim_speed_m_s": rim,
                "force_n": float(c) * v,
                "slip": (rim - v) / rim if rim > 0 else 0.0,
            }
        )
    sim.reset(base, sim.seed)
    return rows


def soft_bush_force_at(config: WorldConfig, speed: float) -> dict:
    """Drag (N) of a fully engaged soft bush plus the vegetation's own drag at `speed`, over the
    config's ranges of c1, c2 (min, mid, max)."""
    b = config.bushes
    veg = config.ground_physics.get(b.label, GroundPhysics())
    ground = (veg.drag_linear + veg.drag_quadratic * speed) * speed

    def force(c1: float, c2: float) -> float:
        return (c1 + c2 * speed) * speed + ground

    lo = force(b.soft_drag_linear[0], b.soft_drag_quadratic[0])
    hi = force(b.soft_drag_linear[1], b.soft_drag_quadratic[1])
    mid = force(sum(b.soft_drag_linear) / 2, sum(b.soft_drag_quadratic) / 2)
    return {"speed_m_s": speed, "min_n": lo, "mid_n": mid, "max_n": hi, "vegetation_ground_n": ground}


def bush_passes(sim: Simulator, speeds: tuple[float, ...] = (3.0, 5.0), count: int = 24) -> list[dict]:
    """Drive at isolated bushes: soft-bush contact speed / command and slip; rigid-bush stalls."""
    idx = isolated_bushes(sim.world, clearance=5.0)[:count]
    rows = []
    for speed in speeds:
        trials = [bush_trial(sim, int(i), speed) for i in idx]
        soft = [t for t in trials if not t.rigid]
        rigid = [t for t in trials if t.rigid]
        ratio = np.array([t.contact_speed / speed for t in soft])
        rows.append(
            {
                "commanded_m_s": speed,
                "soft_bushes": len(soft),
                "rigid_bushes": len(rigid),
                "soft_contact_speed_ratio": [float(ratio.min()), float(np.median(ratio)), float(ratio.max())]
                if soft
                else None,
                "soft_drove_through": all(t.true_distance > 6.0 for t in soft),
                "rigid_contact_speed_max_m_s": max((abs(t.contact_speed) for t in rigid), default=None),
                "stalled_odometry_runaway_m_per_s": float(
                    np.median([(t.odometry_distance - t.true_distance) / max(t.contact_time, 1e-9) for t in rigid])
                )
                if rigid
                else None,
            }
        )
    return rows


def _drift_per_metre(sim: Simulator, x: float, y: float, yaw: float, speed: float, duration: float) -> float:
    sim.place(x, y, yaw)
    w = speed / sim.vehicle_config.wheel_radius
    out = sim.step(duration, command=(w, w))
    gt, od = out.ground_truth[-1], out.odometry[-1]
    travelled = math.hypot(gt.position[0] - x, gt.position[1] - y)
    return math.hypot(od.x - gt.position[0], od.y - gt.position[1]) / max(travelled, 1e-9)


def vegetation_lines(world, count: int = 8, length: float = 17.0) -> list[tuple[float, float]]:
    """Start points (x, y) of west→east lines of `length` m inside the default world's south-west
    vegetation block, at least 1.6 m (robot half-width + margin) from every rigid bush's edge."""
    b = world.bushes
    rigid = b.position[b.rigid]
    r = b.radius[b.rigid]
    x0 = 70.0
    lines: list[tuple[float, float]] = []
    for y in np.arange(6.0, 25.0, 0.5):  # a few dozen candidate lines
        near = (rigid[:, 0] > x0 - 2) & (rigid[:, 0] < x0 + length + 4)
        if near.any() and (np.abs(rigid[near, 1] - y) - r[near]).min() < 1.6:
            continue
        if lines and y - lines[-1][1] < 1.5:
            continue
        lines.append((x0, float(y)))
        if len(lines) == count:
            break
    return lines


def drift(seed: int = 0) -> dict:
    """Odometry drift per metre on dirt and through vegetation (soft bushes only), at 3 and 5 m/s."""
    out: dict = {}
    with Simulator(CALIBRATION_WORLD, seed=seed, perception="none") as sim:
        out["dirt"] = {f"{s:g}_m_s": _drift_per_metre(sim, 10.0, 3.0, math.pi / 2, s, 30.0 / s) for s in (3.0, 5.0)}
    with Simulator(VEGETATION_WORLD, seed=seed, perception="none") as sim:
        lines = vegetation_lines(sim.world)
        out["vegetation_lines"] = len(lines)
        out["vegetation"] = {
            f"{s:g}_m_s": float(np.median([_drift_per_metre(sim, x, y, 0.0, s, 15.0 / s) for x, y in lines]))
            for s in (3.0, 5.0)
        }
    return out


def goal_tolerances() -> dict:
    """The controller's stopping radius (odometry frame) against the mission's success radius (true pose)."""
    from stack.control.config import load_controller_config, load_mission_config

    controller, mission = load_controller_config(), load_mission_config()
    return {
        "controller_stop_m": controller.mppi.goal_tolerance,
        "astar_stop_m": controller.astar.goal_tolerance,
        "mission_success_m": mission.goal_tolerance,
        "odometry_error_allowed_m": mission.goal_tolerance - controller.mppi.goal_tolerance,
    }


def measure(seed: int = 0) -> dict:
    """Every figure of the module docstring (about a minute of simulation)."""
    config = load_world_config(VEGETATION_WORLD)
    with Simulator(CALIBRATION_WORLD, seed=seed, perception="none") as sim:
        sweep = traction_sweep(sim)
        passes = bush_passes(sim)
    traction = max(r["force_n"] for r in sweep)
    vehicle = sim.vehicle_config
    return {
        "traction": {
            "sweep": sweep,
            "max_force_n": traction,
            "motor_limit_n": 4 * vehicle.motor_max_torque / vehicle.wheel_radius,
        },
        "soft_bush_force_full_speed": soft_bush_force_at(config, vehicle.max_speed),
        "soft_bush_drag_ranges": {
            "linear": list(config.bushes.soft_drag_linear),
            "quadratic": list(config.bushes.soft_drag_quadratic),
        },
        "bush_passes": passes,
        "odometry_drift_per_m": drift(seed),
        "goal_tolerance": goal_tolerances(),
    }


def report(m: dict) -> str:
    t, f = m["traction"], m["soft_bush_force_full_speed"]
    lines = [
        f"traction at full command on dirt: {t['max_force_n']:.0f} N (motor torque limit "
        f"{t['motor_limit_n']:.0f} N); slip by resisting force:"
    ]
    lines += [f"  {r['force_n']:6.0f} N  speed {r['speed_m_s']:.2f} m/s  slip {r['slip']:.0%}" for r in t["sweep"]]
    lines.append(
        f"soft bush + vegetation drag at {f['speed_m_s']:g} m/s, fully engaged: {f['min_n']:.0f} / "
        f"{f['mid_n']:.0f} / {f['max_n']:.0f} N (min / mid / max draw; vegetation alone "
        f"{f['vegetation_ground_n']:.0f} N) = {f['min_n'] / t['max_force_n']:.2f} / "
        f"{f['mid_n'] / t['max_force_n']:.2f} / {f['max_n'] / t['max_force_n']:.2f} of traction"
    )
    for p in m["bush_passes"]:
        ratio = p["soft_contact_speed_ratio"]
        lines.append(
            f"at {p['commanded_m_s']:g} m/s: {p['soft_bushes']} soft bushes, contact speed "
            f"{ratio[0]:.2f}-{ratio[2]:.2f} (median {ratio[1]:.2f}) of command, all through: "
            f"{p['soft_drove_through']}; {p['rigid_bushes']} rigid: stalled (≤ "
            f"{p['rigid_contact_speed_max_m_s']:.2f} m/s), odometry runs on "
            f"{p['stalled_odometry_runaway_m_per_s']:.2f} m per s stalled"
        )
    d = m["odometry_drift_per_m"]
    lines.append(
        "odometry drift per metre: dirt "
        + ", ".join(f"{v:.3f} at {k.replace('_m_s', '')} m/s" for k, v in d["dirt"].items())
        + f"; vegetation ({d['vegetation_lines']} lines clear of rigid bushes) "
        + ", ".join(f"{v:.3f} at {k.replace('_m_s', '')} m/s" for k, v in d["vegetation"].items())
    )
    g = m["goal_tolerance"]
    lines.append(
        f"goal tolerance: controller stops {g['controller_stop_m']:g} m from the goal in odometry; the "
        f"mission needs {g['mission_success_m']:g} m on the true pose, so up to "
        f"{g['odometry_error_allowed_m']:g} m of odometry error at the goal still counts as success"
    )
    return "\n".join(lines)
