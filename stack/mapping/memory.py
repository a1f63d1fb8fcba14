"""Stall memory: places where the robot stalled, as a decaying obstacle layer over the rolling grid.

When the state estimator reports a new stall, whatever stopped the robot sits just ahead of it: the
layer marks a disc of `radius` m centred `ahead` m in front of the stall pose with value 1, and every
mark fades with a half-life (`half_life_s`, sim time), so a wrong mark (a soft bush that held the robot
once) does not close the way for ever. Marks live in odom coordinates, so they stay put while the
grid scrolls; the layer is rasterised onto the current grid when the map is published (vectorised over
marks × cells). The speed-map module turns cells at or above its threshold into 0 m/s obstacles.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass
class StallMemoryConfig:
    """configs/mapping.yaml `memory`."""

    enabled: bool = False
    radius: float = 1.2  # m, disc marked around the blocked place
    ahead: float = 1.2  # m ahead of the stall pose (chassis half-length + a margin)
    half_life_s: float = 120.0  # s; marks fade by half every this long
    forget_below: float = 0.05  # marks fainter than this are dropped
    max_marks: int = 64

    def validate(self) -> None:
        for name in ("radius", "half_life_s", "forget_below"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name}: must be > 0")
        if self.ahead < 0 or self.max_marks < 1:
            raise ValueError("ahead: must be >= 0 (and max_marks >= 1)")


class StallMemory:
    """Decaying stall marks (see the module docstring)."""

    def __init__(self, config: StallMemoryConfig):
        self.config = config
        self.marks = np.zeros((0, 3))  # (x, y, time s) per mark
        self.last_count: int | None = None

    def reset(self) -> None:
        self.marks = np.zeros((0, 3))
        self.last_count = None

    def on_stall_count(self, stall_count: int, pose: tuple[float, float, float], now_s: float) -> bool:
        """A rise of the estimator's stall count marks the place ahead of `pose` (True when marked)."""
        previous, self.last_count = self.last_count, int(stall_count)
        if previous is None or stall_count <= previous:
            return False
        x, y, yaw = pose
        ahead = self.config.ahead
        mark = np.array([[x + ahead * math.cos(yaw), y + ahead * math.sin(yaw), now_s]])
        self.marks = np.concatenate([self.marks, mark])[-self.config.max_marks :]
        return True

    def strengths(self, now_s: float) -> np.ndarray:
        """(M,) 0.5^(age / half_life) per mark; faint marks are dropped first."""
        strength = np.exp2(-(now_s - self.marks[:, 2]).clip(min=0.0) / self.config.half_life_s)
        keep = strength >= self.config.forget_below
        self.marks = self.marks[keep]
        return strength[keep]

    def layer(self, origin: tuple[float, float], resolution: float, shape: tuple[int, int], now_s: float) -> np.ndarray:
        """H×W float32: the strongest mark covering each cell centre (0 where none)."""
        h, w = shape
        out = np.zeros((h, w), np.float32)
        strength = self.strengths(now_s)
        if strength.size == 0:
            return out
        xs = origin[0] + (np.arange(w) + 0.5) * resolution
        ys = origin[1] + (np.arange(h) + 0.5) * resolution
        dx = xs[None, None, :] - self.marks[:, 0, None, None]  # (M, 1, W)
        dy = ys[None, :, None] - self.marks[:, 1, None, None]  # (M, H, 1)
        inside = dx * dx + dy * dy <= self.config.radius**2  # (M, H, W)
        return (inside * strength[:, None, None]).max(axis=0).astype(np.float32)
