"""Estimator parameters (configs/estimation.yaml) as a typed dataclass; defaults documented in the file."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from stack.config import load_dataclass


@dataclass
class FilterConfig:
    """The forward-speed Kalman filter, the tilt filter and the slip / stall rules (stack/estimation/filter.py)."""

    accel_noise_std: float = 0.5  # m/s², process noise of the forward acceleration (tilt errors, bumps)
    accel_bias_walk_std: float = 0.02  # m/s² per √s, random walk of the accelerometer bias state
    initial_bias_std: float = 0.1  # m/s², prior std of the accelerometer bias
    wheel_speed_std: float = 0.15  # m/s, wheel-speed measurement noise while the wheels grip
    slip_gate_sigma: float = 4.0  # wheel speed further than this many σ from the filter's → slip
    slip_margin: float = 0.4  # m/s, ... and further than this (small slips are ordinary driving)
    max_slip_s: float = 4.0  # s of slip without a stall after which the wheels are trusted again
    stall_speed: float = 0.25  # m/s, the body counts as stopped below this estimated speed
    stall_wheel_speed: float = 0.6  # m/s, ... while the wheels turn faster than this
    stall_time_s: float = 0.3  # s the stopped-but-spinning condition must hold to declare a stall
    stall_speed_std: float = 0.05  # m/s, zero-velocity update while stalled (the body is held still)
    still_window_s: float = 0.5  # s of IMU readings the stillness test looks at
    still_accel_std: float = 0.5  # m/s²: a spread of |f| below this is a body standing still (moving: > 1)
    still_wheel_speed: float = 1.0  # m/s: the stillness test applies with the wheels faster than this
    tilt_time_constant_s: float = 3.0  # s, complementary filter: gyro short-term, accelerometer tilt long-term
    use_imu: bool = True  # False: plain wheel odometry with the IMU gyro (the ablation)

    def validate(self) -> None:
        for name in (
            "accel_noise_std",
            "accel_bias_walk_std",
            "initial_bias_std",
            "wheel_speed_std",
            "slip_gate_sigma",
            "max_slip_s",
            "stall_time_s",
            "stall_speed_std",
            "still_window_s",
            "still_accel_std",
            "tilt_time_constant_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        for name in ("slip_margin", "stall_speed", "stall_wheel_speed", "still_wheel_speed"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0")


@dataclass
class FixesConfig:
    """Absolute position fixes (sim/gnss, foxglove.LocationFix) fused into the pose: docs/long-missions.md.

    The pose (x, y, yaw) carries a covariance P, propagated with the dead reckoning. A fix z with
    covariance R is fused at its own stamp (the pose then, from a short history) if it passes the gate:
    its innovation ν = z − (x, y) has d² = νᵀ(P_xy + R)⁻¹ν ≤ `gate_chi2`, or |ν| ≤ `gate_min_m`. A fix
    that fails is an outlier and is ignored, and P grows by `gate_inflation` (the estimate may be the
    one that is off: a bump spun the robot round; a run of such fixes widens the gate until they pass);
    `relocalize_after` failing fixes in a row with innovations within `relocalize_spread_m` of each
    other make the position jump to the fix (a relocalization). Heading is corrected through its
    correlation with the position, which the motion builds up."""

    enabled: bool = True  # fuse sim/gnss when fixes come; false: dead reckoning only (the paper's setting)
    gate_chi2: float = 16.0  # d² (2 dof) above this: outlier (P(χ²₂ > 16) = 3e-4)
    gate_min_m: float = 2.0  # m, an innovation this small always passes (centimetre-σ RTK after a bump)
    gate_inflation: float = 2.0  # P × this at each gated fix: a run of them widens the gate until they pass
    relocalize_after: int = 15  # gated fixes in a row (3 s at 5 Hz) that agree → jump to the fix
    relocalize_spread_m: float = 3.0  # m, ... agree: innovations within this of their mean
    region: tuple[float, float, float, float] = (-1000.0, -1000.0, 10000.0, 10000.0)  # m; fixes outside: refused
    future_tolerance_s: float = 0.05  # s, a fix stamped later than the newest sample by more: refused
    history_s: float = 2.0  # s of poses kept to fuse a late fix at its stamp; older fixes are refused
    min_std_m: float = 0.005  # m, a reported fix σ below this is taken as this
    max_std_m: float = 100.0  # m, a fix reporting a σ above this (or none) is refused
    speed_noise_std: float = 0.05  # m/s, dead-reckoning speed error beyond the speed filter's own
    speed_noise_fraction: float = 0.05  # × |v|, ... growing with speed
    lateral_noise_fraction: float = 0.05  # × |v|, sideways slip the model does not have
    speed_correlation_s: float = 1.0  # s a dead-reckoning speed error lasts: variance grows σ_v²·τ per s
    yaw_noise_std: float = 0.01  # rad/√s, heading random walk (gyro bias, impacts)
    initial_position_std: float = 0.1  # m, at reset
    initial_yaw_std: float = 0.02  # rad, at reset

    def validate(self) -> None:
        for name in (
            "gate_chi2",
            "relocalize_spread_m",
            "history_s",
            "min_std_m",
            "max_std_m",
            "future_tolerance_s",
            "speed_correlation_s",
        ):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        for name in (
            "gate_min_m",
            "speed_noise_std",
            "speed_noise_fraction",
            "lateral_noise_fraction",
            "yaw_noise_std",
            "initial_position_std",
            "initial_yaw_std",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"{name}: must be >= 0")
        if not self.gate_inflation >= 1.0:
            raise ValueError("gate_inflation: must be >= 1")
        if self.relocalize_after < 1:
            raise ValueError("relocalize_after: must be >= 1")
        r = self.region
        if not (len(r) == 4 and r[0] < r[2] and r[1] < r[3]):
            raise ValueError(f"region: expected [xmin, ymin, xmax, ymax] with min < max, got {list(r)}")


@dataclass
class EstimationNodeConfig:
    rate_hz: float = 50.0  # pose/state publishing rate (realtime; lockstep: every tick)
    frame_id: str = "odom"

    def validate(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError("rate_hz: must be > 0")


@dataclass
class EstimationConfig:
    filter: FilterConfig = field(default_factory=FilterConfig)
    fixes: FixesConfig = field(default_factory=FixesConfig)
    node: EstimationNodeConfig = field(default_factory=EstimationNodeConfig)


def load_estimation_config(
    path: str | Path | None = "estimation.yaml", overrides: dict[str, Any] | None = None
) -> EstimationConfig:
    """configs/estimation.yaml (or `path`) plus dotted overrides such as {'filter.stall_time_s': 1.0}."""
    return load_dataclass(EstimationConfig, path, overrides)
