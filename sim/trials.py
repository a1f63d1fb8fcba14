"""Small scripted experiments on a Simulator: drive at a bush, turn in place, drive straight.

Used by the tests and by `sim.bench` to measure (and report) how the vehicle behaves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sim.simulator import Simulator
from sim.world import World


@dataclass(frozen=True)
class BushTrial:
    """Outcome of driving straight at one bush."""

    bush: int
    rigid: bool
    commanded_speed: float  # m/s
    contact_speed: float  # m/s, mean true forward speed while the footprint touches the bush
    contact_time: float  # s spent touching the bush
    odometry_drift: float  # m, |odometry xy - true xy| at the end
    true_distance: float  # m travelled (true) over the trial
    odometry_distance: float  # m travelled according to the wheel odometry


def isolated_bushes(world: World, clearance: float = 6.0, approach: float = 5.0) -> np.ndarray:
    """Indices of bushes with no other bush within `clearance` m (edge to edge) and room on their -x
    side for an approach run of `approach` m inside the world."""
    b = world.bushes
    if len(b) == 0:
        return np.zeros(0, dtype=np.intp)
    d = np.linalg.norm(b.position[:, None, :] - b.position[None, :, :], axis=-1)
    gap = d - b.radius[:, None] - b.radius[None, :]
    np.fill_diagonal(gap, np.inf)
    ok = gap.min(axis=1) > clearance
    ok &= b.position[:, 0] - b.radius - approach - 1.0 > 0.0
    ok &= (b.position[:, 1] > 3.0) & (b.position[:, 1] < world.size[1] - 3.0)
    return np.flatnonzero(ok)


def _footprint_gap(sim: Simulator, position: np.ndarray, yaw: float, centre: np.ndarray, radius: float) -> float:
    hx, hy = sim.half_footprint
    dx, dy = centre[0] - position[0], centre[1] - position[1]
    c, s = math.cos(yaw), math.sin(yaw)
    lx = abs(c * dx + s * dy) - hx
    ly = abs(-s * dx + c * dy) - hy
    return math.hypot(max(lx, 0.0), max(ly, 0.0)) - radius


def bush_trial(
    sim: Simulator, bush: int, speed: float = 3.0, approach: float = 4.0, duration: float = 4.0, settle: float = 0.3
) -> BushTrial:
    """Start `approach` m (footprint edge to bush edge) west of bush `bush`, drive east at `speed` m/s.

    contact_speed averages the true forward speed over contact samples taken at least `settle` s
    after first contact (skipping the impact), up to 1.5 s of contact.
    """
    b = sim.world.bushes
    centre = b.position[bush]
    start_x = float(centre[0] - b.radius[bush] - sim.half_footprint[0] - approach)
    sim.place(start_x, float(centre[1]), 0.0)
    w = speed / sim.vehicle_config.wheel_radius
    out = sim.step(duration, command=(w, w))
    first = None
    speeds = []
    for gt in out.ground_truth:
        touching = _footprint_gap(sim, gt.position, gt.yaw, centre, float(b.radius[bush])) < 0.05
        if touching:
            t = gt.stamp_ns * 1e-9
            if first is None:
                first = t
            if settle <= t - first <= settle + 1.5:
                speeds.append(gt.forward_speed)
    contact_time: float = sum(
        1 for gt in out.ground_truth if _footprint_gap(sim, gt.position, gt.yaw, centre, float(b.radius[bush])) < 0.05
    )
    contact_time /= sim.vehicle_config.sensors.ground_truth_rate_hz
    gt, od = out.ground_truth[-1], out.odometry[-1]
    true_distance = float(gt.position[0] - start_x)
    return BushTrial(
        bush,
        bool(b.rigid[bush]),
        speed,
        float(np.mean(speeds)) if speeds else float("nan"),
        contact_time,
        float(math.hypot(od.x - gt.position[0], od.y - gt.position[1])),
        true_distance,
        float(od.x - start_x),
    )


def straight_run(sim: Simulator, x: float, y: float, yaw: float, wheel_speed: float, duration: float) -> np.ndarray:
    """Drive straight from (x, y, yaw); returns the true forward speeds (ground-truth rate)."""
    sim.place(x, y, yaw)
    out = sim.step(duration, command=(wheel_speed, wheel_speed))
    return np.array([g.forward_speed for g in out.ground_truth])


def turn_in_place(
    sim: Simulator, x: float, y: float, wheel_speed: float, duration: float = 4.0, skip: float = 1.5
) -> float:
    """Spin in place (left -w, right +w); returns achieved / commanded yaw rate after `skip` s."""
    sim.place(x, y, 0.0)
    out = sim.step(duration, command=(-wheel_speed, wheel_speed))
    rates = np.array([g.yaw_rate for g in out.ground_truth if g.stamp_ns * 1e-9 > skip])
    c = sim.vehicle_config
    commanded = c.wheel_radius * 2.0 * wheel_speed / c.track_width
    return float(rates.mean() / commanded)


def run_driver(sim: Simulator, driver, duration: float, period: float = 0.05):
    """Drive `sim` with a DataCollectionDriver for `duration` s of sim time, one command per `period`.

    Returns (speed samples, ground-truth samples) collected on the way.
    """
    from sim.readings import StepOutput

    collected = StepOutput(sim.time_ns)
    gt = sim.ground_truth()
    for _ in range(int(round(duration / period))):
        command = driver.command(sim.time, (gt.position[0], gt.position[1], gt.yaw))
        out = sim.step(period, command=command)
        collected.extend(out)
        if out.ground_truth:
            gt = out.ground_truth[-1]
    return collected.speed_samples, collected.ground_truth
