"""IMU model: body-frame specific force and angular rate, with per-run bias and white noise.

The accelerometer reports the specific force f = R⊤(a − g) in base_link (x forward, y left, z up; at rest
on flat ground it reads +9.81 m/s² on z). `a` is the mean acceleration over the sample interval, the
change of the body's velocity between two samples divided by their spacing: what an IMU's anti-aliasing
filter delivers, and free of the contact jitter of single physics steps. The gyro reports the body's
angular velocity at the sample. Biases are drawn once per reset (per axis, `*_bias_std`); noise is white
per sample (`*_noise_std`); both come from the vehicle file's `sensors.imu` and the simulator's seeded
generator.
"""

from __future__ import annotations

import numpy as np

from sim.config import ImuConfig
from sim.readings import ImuSample

GRAVITY = np.array([0.0, 0.0, -9.81])  # m/s², world frame


class Imu:
    """Samples an ImuSample from the true base state; `reset` restarts the finite difference and biases."""

    def __init__(self, cfg: ImuConfig, rng: np.random.Generator):
        self.cfg, self.rng = cfg, rng
        self.accel_bias = rng.normal(0.0, cfg.accel_bias_std, 3) if cfg.accel_bias_std > 0 else np.zeros(3)
        self.gyro_bias = rng.normal(0.0, cfg.gyro_bias_std, 3) if cfg.gyro_bias_std > 0 else np.zeros(3)
        self._last: tuple[int, np.ndarray] | None = None

    def restart(self, stamp_ns: int, linear_velocity: np.ndarray) -> None:
        """The body was placed (teleported, at rest): the next difference starts here."""
        self._last = (int(stamp_ns), np.asarray(linear_velocity, dtype=float).copy())

    def sample(
        self, stamp_ns: int, rotation: np.ndarray, linear_velocity: np.ndarray, angular_velocity: np.ndarray
    ) -> ImuSample:
        """One reading at `stamp_ns` from the world-frame velocities and the body rotation (3×3, body→world)."""
        velocity = np.asarray(linear_velocity, dtype=float)
        acceleration = np.zeros(3)
        if self._last is not None and stamp_ns > self._last[0]:
            acceleration = (velocity - self._last[1]) / ((stamp_ns - self._last[0]) * 1e-9)
        self._last = (int(stamp_ns), velocity.copy())
        specific_force = rotation.T @ (acceleration - GRAVITY)
        rate = rotation.T @ np.asarray(angular_velocity, dtype=float)
        noise = self.rng.normal(0.0, 1.0, 6)
        accel = specific_force + self.accel_bias + noise[:3] * self.cfg.accel_noise_std
        gyro = rate + self.gyro_bias + noise[3:] * self.cfg.gyro_noise_std
        return ImuSample(int(stamp_ns), accel, gyro)
