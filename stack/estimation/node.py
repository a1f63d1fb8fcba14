"""Estimation module: wheel speeds (sim/wheels) + IMU (sim/imu) → fused pose (estimation/pose, odom frame)
and velocity / slip / stall (estimation/state), every tick (lockstep) or at rate_hz (realtime).

Thin adapter over stack.estimation.filter.StateEstimator. The odom frame is the wheel odometry's: the
estimate starts at the first sim/odom pose after start or `reset` (that is where odom begins) and from
then on integrates its own speed and the gyro. Samples are fed in stamp order, IMU before wheels at
equal stamps. Only sensors are read: no ground truth.

Absolute fixes (sim/gnss, foxglove.LocationFix; `fixes.enabled`): a sane fix (finite, inside
`fixes.region`, not stamped in the future, with a covariance) is fused at its stamp, late as it comes
(StateEstimator.fix: outlier gate, relocalization); an insane one is refused with a rate-limited one-line
warning and counted, and the estimate goes on from dead reckoning. estimation/pose_covariance carries the
pose's covariance and the fix counters with every pose. Without fixes the odom frame drifts from the
world; with them it is held to the world (the fixes' frame, stack/msgs/geodesy.py).
"""

from __future__ import annotations

import math
import sys

import numpy as np

from stack.config import load_vehicle_geometry
from stack.estimation.config import EstimationConfig
from stack.estimation.filter import FixVerdict, StateEstimator, check_fix
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import InsaneMessage, check_int_stamp, stamp_ns
from stack.msgs.geodesy import fix_from_msg
from stack.msgs.geometry import pose_from_msg, pose_msg
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received

MAX_WHEEL_SPEED_FACTOR = 3.0  # a wheel reading beyond this × the vehicle's max wheel speed is insane
MAX_ACCEL = 500.0  # m/s²; beyond: insane
MAX_RATE = 100.0  # rad/s


class EstimationNode(Node):
    module = "estimation"
    Params = EstimationConfig

    def setup(self) -> None:
        self.geometry = load_vehicle_geometry()
        self.reset_state()
        self.pose_pub = self.publisher("pose")
        self.state_pub = self.publisher("state")
        self.covariance_pub = self.publisher("pose_covariance")
        self.subscribe("sim/imu", self.on_imu)
        self.subscribe("sim/wheels", self.on_wheels)
        self.subscribe("sim/odom", self.on_odom)
        if self.p.fixes.enabled:  # (off: not even subscribed, the paper's dead reckoning)
            self.subscribe("sim/gnss", self.on_fix)
        self.service("reset", self.on_reset)
        if not self.lockstep:
            self.every(1.0 / self.p.node.rate_hz, self.publish_estimate)

    def reset_state(self) -> None:
        self.estimator = StateEstimator(self.p.filter, self.geometry.wheel_radius, self.p.fixes)
        self.fixes_refused = 0
        self.started = False
        self.start_stamp = -1  # the sim/odom stamp the estimate started from: older samples are not fed
        self.pending: list[tuple[int, int, tuple]] = []  # (stamp, 0 imu | 1 wheels | 2 fix, data)

    def on_reset(self, request: dict) -> dict:
        self.reset_state()
        return {"ok": True}

    # ----- inputs --------------------------------------------------------------------------------
    def on_odom(self, msg, info: Received) -> None:
        if self.started:
            return
        stamp = stamp_ns(msg.timestamp, "sim/odom timestamp")
        x, y, yaw = pose_from_msg(msg)
        if not all(math.isfinite(v) for v in (x, y, yaw)):
            raise InsaneMessage(f"sim/odom pose {(x, y, yaw)} is not finite")
        self.estimator.reset(x, y, yaw, stamp)
        self.start_stamp = stamp
        self.started = True

    def on_imu(self, msg: bw.Imu, info: Received) -> None:
        a, w = msg.linear_acceleration, msg.angular_velocity
        accel, gyro = (a.x, a.y, a.z), (w.x, w.y, w.z)
        if not all(math.isfinite(v) and abs(v) < MAX_ACCEL for v in accel):
            raise InsaneMessage(f"sim/imu linear_acceleration {accel} is not finite or beyond {MAX_ACCEL} m/s²")
        if not all(math.isfinite(v) and abs(v) < MAX_RATE for v in gyro):
            raise InsaneMessage(f"sim/imu angular_velocity {gyro} is not finite or beyond {MAX_RATE} rad/s")
        self.pending.append((check_int_stamp(msg.stamp_ns, "sim/imu stamp_ns"), 0, (accel, gyro)))

    def on_wheels(self, msg: bw.WheelSpeeds, info: Received) -> None:
        speeds = list(msg.wheel_speeds)
        limit = MAX_WHEEL_SPEED_FACTOR * self.geometry.max_wheel_speed
        if not speeds or not all(math.isfinite(v) and abs(v) <= limit for v in speeds):
            raise InsaneMessage(f"sim/wheels wheel_speeds {speeds} must be 1+ finite values within ±{limit:.1f} rad/s")
        self.pending.append((check_int_stamp(msg.stamp_ns, "sim/wheels stamp_ns"), 1, (speeds,)))

    def on_fix(self, msg, info: Received) -> None:
        """An absolute fix: refused (one rate-limited line, counted) when insane, else fused at its stamp."""
        fix = fix_from_msg(msg)
        newest = max([p[0] for p in self.pending] + [self.estimator.stamp_ns or 0]) if self.started else None
        reason = check_fix(fix.stamp_ns, fix.x, fix.y, (fix.cov_xx, fix.cov_xy, fix.cov_yy), newest, self.p.fixes)
        if reason is not None:
            self.fixes_refused += 1
            raise InsaneMessage(f"sim/gnss fix refused, dead reckoning goes on: {reason}")
        self.pending.append((fix.stamp_ns, 2, (fix.x, fix.y, (fix.cov_xx, fix.cov_xy, fix.cov_yy))))

    def feed_pending(self) -> None:
        if not self.started:
            return
        # samples up to the start pose are dropped here, not when the pose arrives: IMU, wheels and odometry
        # come on separate subscriptions, so which of them is queued first varies from run to run
        for stamp, kind, data in sorted(self.pending, key=lambda p: (p[0], p[1])):
            if stamp <= self.start_stamp:
                continue
            if kind == 0:
                self.estimator.imu(stamp, *data)
            elif kind == 1:
                self.estimator.wheels(stamp, *data)
            elif self.estimator.fix(stamp, *data) == FixVerdict.STALE:
                self.warn(
                    "fix:stale", f"sim/gnss fix at {stamp} is older than the {self.p.fixes.history_s:g} s history"
                )
        self.pending.clear()

    # ----- outputs -------------------------------------------------------------------------------
    def publish_estimate(self, stamp_ns: int | None = None) -> None:
        self.feed_pending()
        if not self.started:
            return
        stamp = self.now_ns() if stamp_ns is None else stamp_ns
        out = self.estimator.output()
        frame = self.p.node.frame_id
        self.pose_pub.publish(pose_msg(out.x, out.y, out.yaw, frame, stamp), stamp)
        stall_x, stall_y = (float(v) if np.isfinite(v) else 0.0 for v in out.stall_xy)
        self.state_pub.publish(
            bw.EstimatorState(
                stamp_ns=stamp,
                frame_id=frame,
                x=out.x,
                y=out.y,
                yaw=out.yaw,
                forward_speed=out.forward_speed,
                yaw_rate=out.yaw_rate,
                wheel_speed=out.wheel_speed,
                slip=out.slip,
                traction=int(out.traction),
                stall_count=out.stall_count,
                stalled_s=out.stalled_s,
                stall_x=stall_x,
                stall_y=stall_y,
            ),
            stamp,
        )

        self.covariance_pub.publish(
            bw.PoseCovariance(
                stamp_ns=stamp,
                frame_id=frame,
                x=out.x,
                y=out.y,
                yaw=out.yaw,
                covariance=list(out.covariance),
                fixes_fused=out.fixes_fused,
                fixes_gated=out.fixes_gated,
                fixes_refused=self.fixes_refused,
                since_fix_s=out.since_fix_s,
                relocalizations=out.relocalizations,
            ),
            stamp,
        )

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.publish_estimate(stamp_ns)

    def on_param_change(self, name: str, old, new) -> None:
        self.estimator.config = self.p.filter  # filter parameters apply from the next sample on
        self.estimator.fixes = self.p.fixes


if __name__ == "__main__":
    sys.exit(node_main(EstimationNode))
