"""Wheel odometry + IMU fusion with slip and stall detection, and absolute fixes. Pure numpy, no middleware.

Why this filter. Without an absolute position sensor nothing can correct x, y or yaw; what the IMU *can*
fix is the forward speed, the one quantity wheel odometry gets badly wrong when the wheels spin against a
bush. So the dead reckoning is small:
  - tilt (roll, pitch): a complementary filter — the gyro integrated short-term, the accelerometer's
    gravity direction long-term (time constant `tilt_time_constant_s`) — to take gravity out of the
    forward specific force on slopes;
  - forward speed v and accelerometer bias b: a linear two-state Kalman filter, predicted at the IMU
    rate with a = f_x − g·sin(pitch_up) − b, corrected by the wheel speed r·mean(ω) only while the
    wheels grip. Linear, so no EKF is needed; the bias state absorbs what the tilt filter misses;
  - pose: x, y, yaw integrated from v and the gyro's yaw rate (dead reckoning on the fused speed).
Slip: the wheel speed's innovation beyond `slip_gate_sigma`·σ *and* `slip_margin` m/s — the wheels turn
faster than the accelerometer allows — is not used (the IMU carries the speed on alone). A body that
moves shakes: the spread of |f| over `still_window_s` is metres per second squared even at 1 m/s on
dirt, and sensor noise alone (≈ 0.05) when the body stands; below `still_accel_std` with the wheels
turning faster than `still_wheel_speed` (1 m/s; a slower body shakes less), the wheels are slipping
whatever the speed estimate says, and a zero-velocity update pulls the speed (and the bias) to the
standstill. (Integrating the forward specific force alone misses the ω·v_lateral term of a robot spun
round by a glancing impact, so the speed estimate can be metres per second off just then; the stillness
test does not depend on it.)
Stall: slip with the body stopped (|v| < stall_speed) while the wheels turn (> stall_wheel_speed) for
`stall_time_s`.
A slip that lasts `max_slip_s` without a stall re-trusts the wheels (a drifting speed must not lock the
filter out of its only correction). With `use_imu` off this is wheel odometry with the IMU's gyro.
Absolute fixes (GNSS, `fix`; docs/long-missions.md). The pose carries a 3×3 covariance P over (x, y, yaw),
propagated with the dead reckoning (`_propagate_covariance`: the Jacobian of the motion with respect to
yaw, noise along and across the heading and on the heading). A fix is an EKF position update at the
fix's own stamp: the innovation is taken against the pose remembered for that stamp (fixes come
`latency` late), the correction K·ν goes to the pose now. Heading is corrected through the position-yaw
correlation that driving builds up (a heading error shows as a growing sideways error). Outlier gate:
d² = νᵀ(P_xy + R)⁻¹ν > `gate_chi2` and |ν| > `gate_min_m` → ignored; `relocalize_after` such fixes in a
row that agree with each other → the position jumps to them. Without fixes (none sent, or the node's
`fixes.enabled` off) the pose is exactly the dead reckoning: P is propagated beside it, nothing else.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import IntEnum, StrEnum

import numpy as np

from stack.estimation.config import FilterConfig, FixesConfig
from stack.msgs.trialtime import TrialSeconds

GRAVITY = 9.81
MAX_TILT = 0.35  # rad: the accelerometer's tilt reading is clipped to slopes the robot drives


class Traction(IntEnum):
    GRIP = 0
    SLIP = 1
    STALL = 2


@dataclass(frozen=True)
class EstimatorOutput:
    """The estimate at `stamp_ns` (odom frame)."""

    stamp_ns: int
    x: float
    y: float
    yaw: float
    forward_speed: float  # m/s, fused
    yaw_rate: float  # rad/s
    wheel_speed: float  # m/s, from the encoders
    slip: float  # 1 − v / v_wheel (0 at rest or with wheels slower than the body)
    traction: Traction
    stall_count: int
    stalled_s: float
    stall_xy: tuple[float, float]
    covariance: tuple[float, ...] = (0.0,) * 9  # 3×3 row-major over (x, y, yaw)
    fixes_fused: int = 0
    fixes_gated: int = 0
    since_fix_s: float = -1.0  # s since the last fused fix (-1: none yet)
    relocalizations: int = 0


class FixVerdict(StrEnum):
    """What the estimator did with an absolute fix."""

    FUSED = "fused"
    GATED = "gated"  # outlier: ignored
    RELOCALIZED = "relocalized"  # a run of agreeing outliers: the position jumped to the fix
    STALE = "stale"  # older than the pose history: cannot be fused at its stamp


def check_fix(
    stamp_ns: int, x: float, y: float, cov: tuple[float, float, float], newest_ns: int | None, cfg: FixesConfig
) -> str | None:
    """Why an absolute fix must be refused (NaN, far outside the region, a future stamp, a covariance that
    is no covariance), or None for a sane one. One line, naming the field."""
    if not (math.isfinite(x) and math.isfinite(y)):
        return f"position ({x}, {y}) is not finite"
    r = cfg.region
    if not (r[0] <= x <= r[2] and r[1] <= y <= r[3]):
        return f"position ({x:.1f}, {y:.1f}) is outside the region {list(r)} (far outside the world)"
    if newest_ns is not None and stamp_ns > newest_ns + cfg.future_tolerance_s * 1e9:
        return f"timestamp {stamp_ns} is {(stamp_ns - newest_ns) * 1e-9:.3f} s in the future of the newest sample"
    cxx, cxy, cyy = cov
    if not all(math.isfinite(c) for c in cov) or cxx <= 0 or cyy <= 0 or cxy * cxy >= cxx * cyy:
        return f"position_covariance ({cxx}, {cxy}, {cyy}) is not a positive-definite covariance"
    if max(cxx, cyy) > cfg.max_std_m**2:
        return f"position_covariance σ {math.sqrt(max(cxx, cyy)):.1f} m is above max_std_m {cfg.max_std_m:g} m"
    return None


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


class StateEstimator:
    """Feed `imu(...)` and `wheels(...)` samples in stamp order; read `output()`.

    est = StateEstimator(FilterConfig(), wheel_radius=0.3)
    est.reset(x, y, yaw, stamp_ns)
    est.imu(stamp_ns, accel_xyz, gyro_xyz); est.wheels(stamp_ns, [w_fl, w_rl, w_fr, w_rr])
    """

    def __init__(self, config: FilterConfig, wheel_radius: float, fixes: FixesConfig | None = None):
        self.config, self.wheel_radius = config, float(wheel_radius)
        self.fixes = fixes or FixesConfig()
        self.reset()

    def reset(self, x: float = 0.0, y: float = 0.0, yaw: float = 0.0, stamp_ns: int | None = None) -> None:
        """At rest at (x, y, yaw); the odom frame starts here."""
        self.x, self.y, self.yaw = float(x), float(y), float(yaw)
        self.v = 0.0
        self.bias = 0.0
        self.cov = np.diag([0.01, self.config.initial_bias_std**2])
        self.roll = self.pitch_up = 0.0
        self.wheel_accel = 0.0  # m/s², low-passed derivative of the wheel speed
        self.wheel_stamp_s: float | None = None
        self.shake: deque[tuple[float, float]] = deque()  # (t, |f|) over the stillness window
        self.yaw_rate = 0.0
        self.wheel_v = 0.0
        self.stamp_ns = stamp_ns
        self.traction = Traction.GRIP
        self.slip_since: float | None = None
        self.stopped_spinning_since: float | None = None
        self.stall_count = 0
        self.stall_started: float | None = None
        self.stall_sign = 0.0  # direction the wheels drove when the stall began
        self.stall_xy = (math.nan, math.nan)
        # seconds count from the reset's stamp (else the first one fed): float seconds of the absolute stamp
        # round differently as a serving stack's epoch grows from trial to trial (stack/msgs/trialtime.py)
        self._seconds = TrialSeconds(stamp_ns)
        self.now_s = 0.0
        # the pose covariance over (x, y, yaw), six entries of the symmetric 3×3, and the fixes
        f = self.fixes
        self.p_xx = self.p_yy = f.initial_position_std**2
        self.p_tt = f.initial_yaw_std**2
        self.p_xy = self.p_xt = self.p_yt = 0.0
        # (stamp, x, y, yaw) for late fixes, less the corrections made so far: the pose then with every
        # correction since is the entry plus `_corrected` (no rewrite of the history at each fix)
        self.history: deque[tuple[int, float, float, float]] = deque()
        self._corrected = (0.0, 0.0, 0.0)
        if stamp_ns is not None:
            self.history.append((int(stamp_ns), self.x, self.y, self.yaw))
        self.fixes_fused = self.fixes_gated = self.relocalizations = 0
        self.last_fix_s: float | None = None
        self.gated_run: list[tuple[float, float]] = []  # innovations of the gated fixes in a row

    # ---- inputs ---------------------------------------------------------------------------------
    def imu(self, stamp_ns: int, accel: np.ndarray | list[float], gyro: np.ndarray | list[float]) -> None:
        """Propagate to `stamp_ns` with one IMU reading (base_link specific force m/s², rate rad/s)."""
        fx, fy, fz = (float(a) for a in accel)
        wx, wy, wz = (float(w) for w in gyro)
        dt = self._advance(stamp_ns)
        self.yaw_rate = wz
        now = self._seconds(stamp_ns)
        self.shake.append((now, math.sqrt(fx * fx + fy * fy + fz * fz)))
        while self.shake and self.shake[0][0] < now - self.config.still_window_s:
            self.shake.popleft()
        if dt > 0:
            # gravity direction, with the forward acceleration the gripping wheels report taken out of f_x
            # (slipping wheels accelerate much faster than the body); the terrain is gently sloped
            wheel_accel = self.wheel_accel if self.traction == Traction.GRIP else 0.0
            roll_acc = math.atan2(fy, fz)
            pitch_acc = max(-MAX_TILT, min(MAX_TILT, math.asin(max(-1.0, min(1.0, (fx - wheel_accel) / GRAVITY)))))
            gain = dt / (self.config.tilt_time_constant_s + dt)
            self.roll += wx * dt
            self.pitch_up -= wy * dt  # +ω_y (about the left axis) tips the nose down
            self.roll += gain * (roll_acc - self.roll)
            self.pitch_up += gain * (pitch_acc - self.pitch_up)
        if dt <= 0:
            return
        if self.config.use_imu:
            accel_forward = fx - GRAVITY * math.sin(self.pitch_up) - self.bias
            self.v += accel_forward * dt
            f = np.array([[1.0, -dt], [0.0, 1.0]])
            q = np.diag([(self.config.accel_noise_std * dt) ** 2, self.config.accel_bias_walk_std**2 * dt])
            self.cov = f @ self.cov @ f.T + q
        else:
            self.v = self.wheel_v
        self._propagate_covariance(dt, wz)
        self._integrate_pose(dt, wz)
        self._remember(stamp_ns)

    def wheels(self, stamp_ns: int, wheel_speeds: np.ndarray | list[float]) -> None:
        """Correct with the encoders' wheel speeds (rad/s; the mean over wheels is the forward speed)."""
        speeds = [float(w) for w in wheel_speeds]
        wheel_v = self.wheel_radius * sum(speeds) / max(1, len(speeds))
        now = self._seconds(stamp_ns)
        if self.wheel_stamp_s is not None and now > self.wheel_stamp_s:
            raw = (wheel_v - self.wheel_v) / (now - self.wheel_stamp_s)
            self.wheel_accel += 0.2 * (raw - self.wheel_accel)
        self.wheel_v, self.wheel_stamp_s = wheel_v, now
        self.now_s = max(self.now_s, now)
        cfg = self.config
        if not cfg.use_imu:
            self.v = self.wheel_v
            self._update_stall(now)
            return
        innovation = self.wheel_v - self.v
        s = self.cov[0, 0] + cfg.wheel_speed_std**2
        outlier = abs(innovation) > cfg.slip_gate_sigma * math.sqrt(s) and abs(innovation) > cfg.slip_margin
        # wheels faster than the body (in the direction they turn): slip; the IMU carries the speed on
        still = abs(self.wheel_v) > cfg.still_wheel_speed and self.still()
        spinning = (outlier and abs(self.wheel_v) > abs(self.v)) or still
        if spinning and self.slip_since is None:
            self.slip_since = now
        if not spinning:
            self.slip_since = None
        stale_slip = (
            self.slip_since is not None
            and now - self.slip_since > cfg.max_slip_s
            and abs(self.v) >= cfg.stall_speed
            and not still
        )
        if spinning and not stale_slip:
            # a slipping wheel pushes the body its way, never faster than itself and not backwards
            low, high = sorted((0.0, self.wheel_v))
            self.v = min(high, max(low, self.v))
            if still or (self.traction == Traction.STALL and self.stall_sign * self.wheel_v > 0):
                # stalled: the body stays where it is until the IMU shows it moving (zero-velocity update)
                s_zero = self.cov[0, 0] + cfg.stall_speed_std**2
                gain = self.cov[:, 0] / s_zero
                innovation_zero = -self.v
                self.v += gain[0] * innovation_zero
                self.bias += gain[1] * innovation_zero
                self.cov = self.cov - np.outer(gain, self.cov[0, :])
        if not spinning or stale_slip:
            if stale_slip:  # a long slip that is no stall: trust the wheels again
                self.cov[0, 0] += innovation**2
                s = self.cov[0, 0] + cfg.wheel_speed_std**2
                self.slip_since = None
            gain = self.cov[:, 0] / s
            self.v += gain[0] * innovation
            self.bias += gain[1] * innovation
            self.cov = self.cov - np.outer(gain, self.cov[0, :])
        self._update_stall(now, spinning and not stale_slip)

    # ---- internals ------------------------------------------------------------------------------
    def _advance(self, stamp_ns: int) -> float:
        if self.stamp_ns is None or stamp_ns <= self.stamp_ns:
            self.stamp_ns = stamp_ns if self.stamp_ns is None else self.stamp_ns
            return 0.0
        dt = (stamp_ns - self.stamp_ns) * 1e-9
        self.stamp_ns = stamp_ns
        self.now_s = max(self.now_s, self._seconds(stamp_ns))
        return dt

    def _integrate_pose(self, dt: float, yaw_rate: float) -> None:
        mid = self.yaw + 0.5 * yaw_rate * dt
        ground = self.v * math.cos(self.pitch_up)  # along the slope → its horizontal part
        self.x += ground * math.cos(mid) * dt
        self.y += ground * math.sin(mid) * dt
        self.yaw = wrap(self.yaw + yaw_rate * dt)

    def _propagate_covariance(self, dt: float, yaw_rate: float) -> None:
        """P ← F P Fᵀ + Q for one dead-reckoning step (scalar: it runs at the IMU rate). F is the Jacobian of
        x += g cos(mid) dt, y += g sin(mid) dt, yaw += ω dt (g the ground speed) with respect to yaw; Q has
        the speed's variance along the heading (the speed filter's own, plus `speed_noise_*`, plus the
        wheel-vs-body gap while the wheels slip, a tenth of it in a stall), `lateral_noise_fraction`·|v|
        across it — both lasting `speed_correlation_s` (a slip or a bush holds an error for seconds, so the
        position's variance grows by σ²·τ per second, as an integrated correlated error does) — and the
        heading random walk `yaw_noise_std`² dt."""
        f = self.fixes
        mid = self.yaw + 0.5 * yaw_rate * dt
        c, s = math.cos(mid), math.sin(mid)
        g = self.v * math.cos(self.pitch_up)
        a, b = -g * s * dt, g * c * dt
        pxx, pxy, pyy, pxt, pyt, ptt = self.p_xx, self.p_xy, self.p_yy, self.p_xt, self.p_yt, self.p_tt
        speed = abs(self.v)
        sigma_v = f.speed_noise_std + f.speed_noise_fraction * speed
        var_v = self.cov[0, 0] + sigma_v * sigma_v
        if self.traction != Traction.GRIP:  # slipping: the speed may be anywhere up to the wheels'; a detected
            gap = self.wheel_v - self.v  # stall holds the body (zero-velocity update), so a tenth of that
            var_v += gap * gap if self.traction == Traction.SLIP else 0.01 * gap * gap
        # speed errors last (a slip, a bush): the position's variance grows by σ_v²·τ per second, not σ_v²·dt
        q_along = var_v * dt * f.speed_correlation_s
        lateral = f.lateral_noise_fraction * speed
        q_across = lateral * lateral * dt * f.speed_correlation_s
        self.p_xx = pxx + 2 * a * pxt + a * a * ptt + q_along * c * c + q_across * s * s
        self.p_yy = pyy + 2 * b * pyt + b * b * ptt + q_along * s * s + q_across * c * c
        self.p_xy = pxy + a * pyt + b * pxt + a * b * ptt + (q_along - q_across) * s * c
        self.p_xt = pxt + a * ptt
        self.p_yt = pyt + b * ptt
        self.p_tt = ptt + f.yaw_noise_std * f.yaw_noise_std * dt

    def _remember(self, stamp_ns: int) -> None:
        hist = self.history
        cx, cy, cyaw = self._corrected
        hist.append((stamp_ns, self.x - cx, self.y - cy, self.yaw - cyaw))
        oldest = stamp_ns - int(self.fixes.history_s * 1e9)
        while len(hist) > 2 and hist[1][0] <= oldest:
            hist.popleft()

    def pose_at(self, stamp_ns: int) -> tuple[float, float, float] | None:
        """(x, y, yaw) at the last pose stamped at or before `stamp_ns`, with every correction made since
        (None: older than the history)."""
        cx, cy, cyaw = self._corrected
        for stamp, x, y, yaw in reversed(self.history):
            if stamp <= stamp_ns:
                return x + cx, y + cy, wrap(yaw + cyaw)
        return None

    def covariance(self) -> np.ndarray:
        """The pose covariance, 3×3 over (x, y, yaw)."""
        return np.array(
            [[self.p_xx, self.p_xy, self.p_xt], [self.p_xy, self.p_yy, self.p_yt], [self.p_xt, self.p_yt, self.p_tt]]
        )

    def fix(self, stamp_ns: int, x: float, y: float, cov: tuple[float, float, float]) -> FixVerdict:
        """Fuse an absolute position fix (world = odom frame) measured at `stamp_ns` with covariance
        (xx, xy, yy) m²; sanity is the caller's (`check_fix`). A late fix is compared with the pose at its
        stamp (the history), and the correction is applied to the pose now."""
        f = self.fixes
        past = self.pose_at(stamp_ns)
        if past is None:
            return FixVerdict.STALE
        floor = f.min_std_m**2
        rxx, rxy, ryy = max(cov[0], floor), cov[1], max(cov[2], floor)
        nx, ny = x - past[0], y - past[1]
        # scalar 2×2 algebra (a fix per 4 ticks; numpy's call overhead is most of the cost at this size)
        sa, sb, sc = self.p_xx + rxx, self.p_xy + rxy, self.p_yy + ryy  # S = P_xy + R
        det = sa * sc - sb * sb
        d2 = (sc * nx * nx - 2.0 * sb * nx * ny + sa * ny * ny) / det
        if d2 > f.gate_chi2 and math.hypot(nx, ny) > f.gate_min_m:
            self.gated_run.append((nx, ny))
            del self.gated_run[: -f.relocalize_after]
            run = np.asarray(self.gated_run)
            if len(run) >= f.relocalize_after and np.hypot(*(run - run.mean(axis=0)).T).max() <= f.relocalize_spread_m:
                self._shift(nx, ny, 0.0)
                self.p_xx, self.p_xy, self.p_yy = rxx, rxy, ryy
                self.p_xt = self.p_yt = 0.0
                self.p_tt = max(self.p_tt, 0.3**2)  # the heading is suspect too: let the next fixes fix it
                self.relocalizations += 1
                self.gated_run.clear()
                self.last_fix_s = self._seconds(stamp_ns)
                return FixVerdict.RELOCALIZED
            self.fixes_gated += 1
            self._inflate(f.gate_inflation)  # maybe the estimate, not the fix, is off: widen the gate a little
            return FixVerdict.GATED
        self.gated_run.clear()
        # K = P[:, :2] S⁻¹ (rows x, y, yaw); P ← P − K S Kᵀ, i.e. P_ij − P_i,:2 · K_j (symmetric)
        rows = ((self.p_xx, self.p_xy), (self.p_xy, self.p_yy), (self.p_xt, self.p_yt))
        gain = [((px * sc - py * sb) / det, (py * sa - px * sb) / det) for px, py in rows]
        self._shift(*(k0 * nx + k1 * ny for k0, k1 in gain))

        def reduced(i: int, j: int, p_ij: float) -> float:
            return p_ij - (rows[i][0] * gain[j][0] + rows[i][1] * gain[j][1])

        self.p_xx, self.p_xy, self.p_xt, self.p_yy, self.p_yt, self.p_tt = (
            reduced(0, 0, self.p_xx),
            reduced(0, 1, self.p_xy),
            reduced(0, 2, self.p_xt),
            reduced(1, 1, self.p_yy),
            reduced(1, 2, self.p_yt),
            reduced(2, 2, self.p_tt),
        )
        self.fixes_fused += 1
        self.last_fix_s = self._seconds(stamp_ns)
        return FixVerdict.FUSED

    def _inflate(self, factor: float) -> None:
        """P ← factor · P (stays positive definite), the heading variance capped at 1 rad²."""
        self.p_xx *= factor
        self.p_xy *= factor
        self.p_yy *= factor
        self.p_xt *= factor
        self.p_yt *= factor
        self.p_tt *= factor
        if self.p_tt > 1.0:  # keep the correlations consistent while capping the heading's variance
            scale = math.sqrt(1.0 / self.p_tt)
            self.p_xt *= scale
            self.p_yt *= scale
            self.p_tt = 1.0

    def _shift(self, dx: float, dy: float, dyaw: float) -> None:
        """Move the pose now, and the remembered ones, by a correction."""
        self.x += dx
        self.y += dy
        self.yaw = wrap(self.yaw + dyaw)
        cx, cy, cyaw = self._corrected
        self._corrected = (cx + dx, cy + dy, cyaw + dyaw)

    def _update_stall(self, now: float, spinning: bool | None = None) -> None:
        cfg = self.config
        if spinning is None:  # wheel odometry alone cannot tell slip from motion
            spinning = False
        stopped_spinning = spinning and abs(self.v) < cfg.stall_speed and abs(self.wheel_v) > cfg.stall_wheel_speed
        if self.traction == Traction.STALL and self.stall_sign * self.wheel_v <= 0:
            stopped_spinning = False  # the wheels turned the other way: backing out ends the stall
        if stopped_spinning:
            if self.stopped_spinning_since is None:
                self.stopped_spinning_since = now
        else:
            self.stopped_spinning_since = None
        stalled = self.stopped_spinning_since is not None and now - self.stopped_spinning_since >= cfg.stall_time_s
        if stalled and self.traction != Traction.STALL:
            self.stall_sign = 1.0 if self.wheel_v > 0 else -1.0
            self.stall_count += 1
            self.stall_started = now
            self.stall_xy = (self.x, self.y)
        if not stalled:
            self.stall_started = None
        self.traction = Traction.STALL if stalled else (Traction.SLIP if spinning else Traction.GRIP)

    def still(self) -> bool:
        """The body stands: the spread of |f| over the window is no more than sensor noise."""
        cfg = self.config
        if len(self.shake) < 3 or self.shake[-1][0] - self.shake[0][0] < 0.8 * cfg.still_window_s:
            return False
        norms = [n for _, n in self.shake]
        mean = sum(norms) / len(norms)
        return math.sqrt(sum((n - mean) ** 2 for n in norms) / len(norms)) < cfg.still_accel_std

    # ---- output ---------------------------------------------------------------------------------
    def slip(self) -> float:
        """1 − v / v_wheel, in [0, 1]; 0 at rest or when the wheels are not faster than the body."""
        if abs(self.wheel_v) < 0.05 or self.v * self.wheel_v < 0:
            return 0.0 if abs(self.wheel_v) < 0.05 else 1.0
        return float(min(1.0, max(0.0, 1.0 - self.v / self.wheel_v)))

    def output(self) -> EstimatorOutput:
        stalled_s = 0.0 if self.stall_started is None else self.now_s - self.stall_started
        return EstimatorOutput(
            int(self.stamp_ns or 0),
            self.x,
            self.y,
            self.yaw,
            self.v,
            self.yaw_rate,
            self.wheel_v,
            self.slip(),
            self.traction,
            self.stall_count,
            stalled_s,
            self.stall_xy,
            tuple(float(v) for v in self.covariance().ravel()),
            self.fixes_fused,
            self.fixes_gated,
            -1.0 if self.last_fix_s is None else max(0.0, self.now_s - self.last_fix_s),
            self.relocalizations,
        )
