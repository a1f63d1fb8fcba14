"""Absolute fixes in the estimator (stack/estimation/filter.py `fix`, node `on_fix`): fusion at the fix's
stamp, heading corrected, the outlier gate (a 50 m jump is ignored), relocalization, dead reckoning
through a dropout and a long stall, insane fixes refused with a one-line reason."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sim.config import load_vehicle_config, replace
from sim.simulator import Simulator
from stack.estimation.config import FilterConfig, FixesConfig
from stack.estimation.filter import FixVerdict, StateEstimator, check_fix
from stack.estimation.node import EstimationNode
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import InsaneMessage
from stack.msgs.geodesy import fix_msg
from stack.msgs.geometry import pose_msg
from stack.runtime.node import Node
from tests.conftest import Spinning, wait_until

MS = 1_000_000
LEVEL = ([0.0, 0.0, 9.81], [0.0, 0.0, 0.0])  # IMU at rest on flat ground


def drive_straight(est: StateEstimator, t0_ms: int, seconds: float, speed: float, wheel_radius: float = 0.3) -> int:
    """Feed a level straight drive at constant `speed` (IMU 100 Hz, wheels 50 Hz); returns the last stamp (ms)."""
    t = t0_ms
    for _ in range(int(seconds * 100)):
        t += 10
        est.imu(t * MS, *LEVEL)
        if t % 20 == 0:
            est.wheels(t * MS, [speed / wheel_radius] * 4)
    return t


def test_a_fix_at_the_dead_reckoned_pose_changes_nothing_and_shrinks_the_covariance():
    est = StateEstimator(FilterConfig(use_imu=False), 0.3)
    est.reset(0.0, 0.0, 0.0, 0)
    t = drive_straight(est, 0, 2.0, 1.0)
    before = est.covariance()
    x, y, yaw = est.x, est.y, est.yaw
    assert est.fix(t * MS, x, y, (1.0, 0.0, 1.0)) == FixVerdict.FUSED
    assert (est.x, est.y, est.yaw) == pytest.approx((x, y, yaw), abs=1e-12)
    after = est.covariance()
    assert after[0, 0] < before[0, 0] and after[1, 1] < before[1, 1]
    assert np.allclose(after, after.T) and (np.linalg.eigvalsh(after) > 0).all()


def test_a_late_fix_is_compared_with_the_pose_at_its_stamp():
    est = StateEstimator(FilterConfig(use_imu=False), 0.3)
    est.reset(0.0, 0.0, 0.0, 0)
    t = drive_straight(est, 0, 3.0, 2.0)  # 2 m/s east
    x_then = est.pose_at((t - 200) * MS)[0]
    x_now = est.x
    assert x_now - x_then == pytest.approx(0.4, abs=0.03)
    # a fix of where the robot was 0.2 s ago: no correction at all (compared with the present it would be 0.4 m)
    est.fix((t - 200) * MS, x_then, 0.0, (0.25, 0.0, 0.25))
    assert est.x == pytest.approx(x_now, abs=1e-9)
    assert est.fix((t - 5000) * MS, 0.0, 0.0, (0.25, 0.0, 0.25)) == FixVerdict.STALE  # older than the history


def test_fixes_correct_a_wrong_heading_while_driving():
    est = StateEstimator(FilterConfig(use_imu=False), 0.3, FixesConfig(initial_yaw_std=0.3))
    est.reset(0.0, 0.0, 0.25, 0)  # the robot heads east (yaw 0); the estimate thinks 0.25 rad north of it
    t, true_x = 0, 0.0
    rng = np.random.default_rng(0)
    for _ in range(150):  # 30 s at 2 m/s, a 0.5 m-σ fix every 0.2 s
        t = drive_straight(est, t, 0.2, 2.0)
        true_x += 0.4
        est.fix(t * MS, true_x + rng.normal(0, 0.5), rng.normal(0, 0.5), (0.25, 0.0, 0.25))
    assert abs(est.yaw) < 0.05, est.yaw
    assert math.hypot(est.x - true_x, est.y) < 1.0
    assert est.fixes_fused == 150 and est.fixes_gated == 0


def test_a_50_m_jump_is_ignored_and_a_lasting_offset_relocalizes():
    est = StateEstimator(FilterConfig(use_imu=False), 0.3)
    est.reset(10.0, 10.0, 0.0, 0)
    t = 0
    for _ in range(20):  # standing, fixes agree
        t = drive_straight(est, t, 0.2, 0.0)
        assert est.fix(t * MS, 10.0, 10.0, (1.0, 0.0, 1.0)) == FixVerdict.FUSED
    t = drive_straight(est, t, 0.2, 0.0)
    assert est.fix(t * MS, 60.0, 10.0, (1.0, 0.0, 1.0)) == FixVerdict.GATED  # one fix 50 m off
    assert (est.x, est.y) == pytest.approx((10.0, 10.0), abs=0.05) and est.fixes_gated == 1
    t = drive_straight(est, t, 0.2, 0.0)
    assert est.fix(t * MS, 10.2, 9.9, (1.0, 0.0, 1.0)) == FixVerdict.FUSED  # the next good one is fused
    # the fixes say 50 m east from now on (the estimate was wrong, e.g. after a teleport): each gated fix
    # widens the gate (P × gate_inflation) and a run of agreeing ones relocalizes, whichever comes first
    verdicts = []
    for _ in range(FixesConfig().relocalize_after):
        t = drive_straight(est, t, 0.2, 0.0)
        verdicts.append(est.fix(t * MS, 60.0, 10.0, (1.0, 0.0, 1.0)))
    assert verdicts[:5] == [FixVerdict.GATED] * 5 and verdicts[-1] != FixVerdict.GATED
    assert (est.x, est.y) == pytest.approx((60.0, 10.0), abs=1.0)


def test_insane_fixes_are_refused_with_a_one_line_reason():
    cfg = FixesConfig(region=(-100.0, -100.0, 200.0, 200.0))
    ok = (1.0, 0.0, 1.0)
    assert check_fix(10 * MS, 5.0, 5.0, ok, 10 * MS, cfg) is None
    cases = {
        "not finite": (10 * MS, math.nan, 5.0, ok),
        "outside the region": (10 * MS, 5e5, 5.0, ok),
        "in the future": (10 * MS + 10**9, 5.0, 5.0, ok),
        "positive-definite": (10 * MS, 5.0, 5.0, (-1.0, 0.0, 1.0)),
        "max_std_m": (10 * MS, 5.0, 5.0, (1e6, 0.0, 1e6)),
    }
    for expected, (stamp, x, y, cov) in cases.items():
        reason = check_fix(stamp, x, y, cov, 10 * MS, cfg)
        assert reason is not None and expected in reason and "\n" not in reason, (expected, reason)


def _fuse_drive(sim, estimators, seconds: float, command, dropout: tuple[float, float] | None = None, log=None):
    for _ in range(int(round(seconds / 0.05))):
        out = sim.step(0.05, command=command)
        samples = (
            [(s.stamp_ns, 0, s) for s in out.imu]
            + [(s.stamp_ns, 1, s) for s in out.odometry]
            + [(f.stamp_ns, 2, f) for f in out.gnss]
        )
        for stamp, kind, s in sorted(samples, key=lambda e: e[:2]):
            for est in estimators:
                if kind == 0:
                    est.imu(stamp, s.linear_acceleration, s.angular_velocity)
                elif kind == 1:
                    est.wheels(stamp, s.wheel_speeds)
                elif est.fixes.enabled and not (dropout and dropout[0] * 1e9 <= stamp < dropout[1] * 1e9):
                    est.fix(stamp, s.position[0], s.position[1], (s.std_xy**2, 0.0, s.std_xy**2))
        if log is not None:
            truth = out.ground_truth[-1]
            log.append(
                (
                    out.time_ns * 1e-9,
                    *(
                        (
                            math.hypot(o.x - truth.position[0], o.y - truth.position[1]),
                            o.since_fix_s,
                            o.covariance[0] + o.covariance[4],
                        )
                        for o in (e.output() for e in estimators)
                    ),
                )
            )


def test_fixes_bound_the_error_through_a_long_stall_and_a_dropout():
    """A curve, then straight into the world's berm and stalled there for 15 s; no fix for 10 s of it. Both
    estimators start 0.2 rad off in heading: dead reckoning alone carries that error on, the fixes take it out."""
    vehicle = load_vehicle_config("vehicle/warthog.yaml")
    gnss = replace(vehicle.sensors.gnss, mode="standard", outage_probability=0.0, canopy_loss=0.0)
    vehicle = replace(vehicle, sensors=replace(vehicle.sensors, gnss=gnss))
    with Simulator("worlds/default.yaml", vehicle, seed=2, pose=(20.0, 45.0, 0.0), perception="none") as sim:
        odom = sim.odometry()
        fused = StateEstimator(FilterConfig(), vehicle.wheel_radius, FixesConfig(initial_yaw_std=0.2))
        alone = StateEstimator(FilterConfig(), vehicle.wheel_radius, FixesConfig(enabled=False))
        for est in (fused, alone):
            est.reset(odom.x, odom.y, odom.yaw + 0.2, sim.time_ns)
        log: list[tuple] = []
        _fuse_drive(sim, (fused, alone), 10.0, (8.0, 10.0), log=log)  # a left curve towards the north berm
        _fuse_drive(sim, (fused, alone), 22.0, (12.0, 12.0), dropout=(17.0, 27.0), log=log)  # into it, stalled
        truth = sim.ground_truth()
    t = np.array([r[0] for r in log])
    fused_err, since_fix, p_pos = (np.array([r[1][i] for r in log]) for i in range(3))
    alone_err = np.array([r[2][0] for r in log])
    assert truth.position[1] > 58.5 and fused.stall_count >= 1 and alone.stall_count >= 1  # stalled at the berm
    assert np.percentile(fused_err, 95) < 2.0 and fused_err.max() < 2.5
    assert alone_err[-1] > 2.5 and alone_err[-1] > 2 * fused_err[-1]
    assert abs(math.remainder(fused.yaw - truth.yaw, 2 * math.pi)) < 0.08
    assert abs(math.remainder(alone.yaw - truth.yaw, 2 * math.pi)) > 0.15
    gap = (t > 17.5) & (t < 27.0)
    assert since_fix[gap].max() > 9.0  # dead reckoning all through the dropout, its covariance growing
    assert (np.diff(p_pos[gap]) > -1e-6).all() and p_pos[gap][-1] > p_pos[gap][0]
    assert since_fix[-1] < 0.5 and p_pos[-1] < p_pos[gap][-1]  # fixes again after it


class FixFeed(Node):
    """A start pose, a level IMU and still wheels, and a fix every 0.2 s; fixes 3 and 4 are insane."""

    module = "sim"

    def setup(self) -> None:
        self.odom, self.imu, self.wheels = self.publisher("odom"), self.publisher("imu"), self.publisher("wheels")
        self.gnss = self.publisher("gnss")
        self.t = 0
        self.every(0.005, self.step)

    def step(self) -> None:
        self.t += 10 * MS
        stamp = self.t
        if stamp <= 50 * MS:
            self.odom.publish(pose_msg(5.0, 5.0, 0.0, "odom", stamp), stamp)
        self.imu.publish(
            bw.Imu(stamp_ns=stamp, linear_acceleration=bw.Vector3(z=9.81), angular_velocity=bw.Vector3()), stamp
        )
        self.wheels.publish(bw.WheelSpeeds(stamp_ns=stamp, wheel_speeds=[0.0] * 4), stamp)
        k = stamp // (200 * MS)
        if stamp % (200 * MS) == 0 and k < 20:
            x = {3: math.nan, 4: 1e6}.get(int(k), 5.5)
            self.gnss.publish(fix_msg(x, 5.0, 0.0, 1.0, 1.5, stamp - 100 * MS), stamp)


def test_estimation_node_fuses_fixes_refuses_insane_ones_and_publishes_the_covariance(robot):
    covs: list[bw.PoseCovariance] = []
    logs: list[str] = []
    feed = FixFeed(robot=robot)
    feed.subscribe("estimation/pose_covariance", lambda m, _: covs.append(m))
    feed.subscribe("estimation/log", lambda m, _: logs.append(m.message))
    with Spinning(feed, EstimationNode(robot=robot)):
        assert wait_until(lambda: bool(covs) and covs[-1].fixes_fused >= 10, 30), covs[-1] if covs else "none"
    last = covs[-1]
    assert last.fixes_refused == 2 and last.fixes_gated == 0
    assert len(last.covariance) == 9 and 0 < last.covariance[0] < 1.0
    assert 5.0 < last.x < 5.6  # pulled towards the fixes at x = 5.5
    refused = [m for m in logs if "sim/gnss fix refused" in m]
    assert refused and all("\n" not in m for m in refused)
    assert any("not finite" in m for m in refused)  # rate-limited: one line per period, the first reason


def test_estimation_node_refuses_a_future_fix(robot):
    node = EstimationNode(robot=robot)
    try:
        node.on_odom(pose_msg(0.0, 0.0, 0.0, "odom", 1_000 * MS), None)
        node.on_imu(bw.Imu(stamp_ns=1_010 * MS, linear_acceleration=bw.Vector3(z=9.81)), None)
        with pytest.raises(InsaneMessage, match="sim/gnss fix refused.*in the future"):
            node.on_fix(fix_msg(0.0, 0.0, 0.0, 1.0, 1.0, 5_000 * MS), None)
        assert not [p for p in node.pending if p[1] == 2] and node.fixes_refused == 1
    finally:
        node.close()
