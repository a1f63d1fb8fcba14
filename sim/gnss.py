"""GNSS-like absolute position sensor: noisy, biased, late, and now and then silent.

    gnss = GnssReceiver(cfg, rng)                # cfg: sim.config.GnssConfig, rng: its own seeded stream
    gnss.measure(t_ns, true_xyz, ground_class)   # at the receiver's rate: queues a fix (or not: outage)
    gnss.deliver(now_ns)                          # the fixes whose latency has passed, oldest first

A fix is the true base position (world frame) plus
  - white noise, `noise_std` per horizontal axis (`vertical_factor` × on z);
  - a wandering bias b, a first-order Gauss-Markov process sampled at each fix:
        b_k = φ·b_{k−1} + sqrt(1 − φ²)·bias_std·n_k,   φ = exp(−Δt / bias_time_constant_s),
    started from its stationary distribution N(0, bias_std²), so its std is `bias_std` at every time;
  - in mode `rtk` the rtk_noise_std / rtk_bias_std instead.
It is stamped with its measurement time and delivered `latency_s` later. Outages come in whole seconds
of sim time: at the start of each second the receiver draws whether an outage begins (probability
`outage_probability`, length uniform in `outage_s`, rounded up to whole seconds) and whether the second
is lost to canopy (probability `canopy_loss` when the ground class under the robot is a canopy class).
Every second draws the same three numbers whatever happens, and every fix the same six, so the stream
(and so every fix) depends only on the seed and the trajectory.

The receiver reports its error model as the fix's covariance: (noise² + bias²) per axis, diagonal.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from sim.config import GnssConfig
from sim.readings import GnssFix

NS = 1_000_000_000


class GnssReceiver:
    """The receiver model (see the module docstring); `canopy` holds the class labels that block the sky."""

    def __init__(self, cfg: GnssConfig, rng: np.random.Generator, canopy_labels: tuple[int, ...] = ()):
        if cfg.mode == "none":
            raise ValueError("mode: a receiver needs mode standard or rtk")
        self.cfg, self.rng = cfg, rng
        self.rtk = cfg.mode == "rtk"
        self.noise_std = cfg.rtk_noise_std if self.rtk else cfg.noise_std
        self.bias_std = cfg.rtk_bias_std if self.rtk else cfg.bias_std
        self.axis_factor = np.array([1.0, 1.0, cfg.vertical_factor])
        self.bias = rng.normal(0.0, 1.0, 3) * self.bias_std * self.axis_factor  # stationary start
        self.canopy_labels = frozenset(canopy_labels)
        self.latency_ns = int(round(cfg.latency_s * NS))
        self.queue: deque[GnssFix] = deque()
        self._second: int | None = None
        self._outage_until = -1  # first whole second after the current outage
        self._second_lost = False
        self._last_ns: int | None = None
        self.fixes = 0  # measured and queued
        self.lost = 0  # fix times that fell in an outage or under canopy

    @property
    def next_delivery_ns(self) -> int | None:
        """When the oldest queued fix is due (None: nothing queued)."""
        return self.queue[0].delivered_ns if self.queue else None

    def _new_second(self, second: int, ground_class: int) -> None:
        u_start, u_length, u_canopy = self.rng.random(3)
        cfg = self.cfg
        if second >= self._outage_until and u_start < cfg.outage_probability:
            low, high = cfg.outage_s
            self._outage_until = second + math.ceil(low + u_length * (high - low))
        self._second_lost = ground_class in self.canopy_labels and u_canopy < cfg.canopy_loss
        self._second = second

    def in_outage(self) -> bool:
        """The current second has no fixes (an outage, or canopy)."""
        return self._second is not None and (self._second < self._outage_until or self._second_lost)

    def measure(self, stamp_ns: int, true_position: np.ndarray, ground_class: int) -> GnssFix | None:
        """A fix of the true position at `stamp_ns` (queued for delivery), or None in an outage."""
        second = stamp_ns // NS
        if second != self._second:
            self._new_second(second, ground_class)
        dt = 0.0 if self._last_ns is None else (stamp_ns - self._last_ns) * 1e-9
        self._last_ns = stamp_ns
        draws = self.rng.normal(0.0, 1.0, 6)  # always drawn: the stream does not depend on outages
        phi = math.exp(-dt / self.cfg.bias_time_constant_s)
        self.bias = (
            phi * self.bias + math.sqrt(max(0.0, 1.0 - phi * phi)) * self.bias_std * self.axis_factor * draws[:3]
        )
        if self.in_outage():
            self.lost += 1
            return None
        noise = self.noise_std * self.axis_factor * draws[3:]
        position = np.asarray(true_position, dtype=float)[:3] + self.bias + noise
        std = math.hypot(self.noise_std, self.bias_std)
        fix = GnssFix(
            int(stamp_ns), int(stamp_ns) + self.latency_ns, position, std, std * self.cfg.vertical_factor, self.rtk
        )
        self.queue.append(fix)
        self.fixes += 1
        return fix

    def deliver(self, now_ns: int) -> list[GnssFix]:
        """The queued fixes due by `now_ns`, oldest first."""
        out = []
        while self.queue and self.queue[0].delivered_ns <= now_ns:
            out.append(self.queue.popleft())
        return out


GNSS_STREAM = 0x6E55  # the receiver's own SeedSequence key: adding it leaves every other sensor's stream as it was


def make_receiver(cfg: GnssConfig, classes: tuple[str, ...], seed: int) -> GnssReceiver | None:
    """The receiver of a run (None with mode none), on its own random stream of the simulator seed."""
    if cfg.mode == "none":
        return None
    canopy = tuple(classes.index(name) for name in cfg.canopy_classes if name in classes)
    return GnssReceiver(cfg, np.random.default_rng(np.random.SeedSequence([int(seed), GNSS_STREAM])), canopy)
