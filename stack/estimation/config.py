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
class EstimationNodeConfig:
    rate_hz: float = 50.0  # pose/state publishing rate (realtime; lockstep: every tick)
    frame_id: str = "odom"

    def validate(self) -> None:
        if not self.rate_hz > 0:
            raise ValueError("rate_hz: must be > 0")


@dataclass
class EstimationConfig:
    filter: FilterConfig = field(default_factory=FilterConfig)
    node: EstimationNodeConfig = field(default_factory=EstimationNodeConfig)


def load_estimation_config(
    path: str | Path | None = "estimation.yaml", overrides: dict[str, Any] | None = None
) -> EstimationConfig:
    """configs/estimation.yaml (or `path`) plus dotted overrides such as {'filter.stall_time_s': 1.0}."""
    return load_dataclass(EstimationConfig, path, overrides)
