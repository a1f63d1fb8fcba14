"""How good the semantic map is: its cells against the simulator's truth (a diagnostic, pure numpy).

The map lives in `odom`, the truth in `world`; the map's cells are placed in the world through the
true pose and the estimated pose of the same moment (world ← odom = true ∘ estimate⁻¹), so a drifting
estimate shows as map error, as it would on a robot. Only the mapping's diagnostics and analysis tools
use this; no module that plans or drives reads the truth or the result.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np


def truth_at_cells(
    xs: np.ndarray,
    ys: np.ndarray,
    truth_labels: np.ndarray,
    truth_origin: Sequence[float],
    truth_resolution: float,
    grid_to_truth: Sequence[float] | None = None,
) -> np.ndarray:
    """H×W int64 truth label at the cell centres (x (W,), y (H,) in the grid's frame); −1 off the truth.
    `grid_to_truth` is the pose (x, y, yaw) of the grid's frame in the truth's frame (default: the same)."""
    truth = np.asarray(truth_labels)
    if truth.ndim != 2:
        raise ValueError(f"truth labels must be H×W, got shape {truth.shape}")
    if not truth_resolution > 0:
        raise ValueError(f"truth resolution must be > 0, got {truth_resolution}")
    grid_x, grid_y = np.meshgrid(xs, ys)  # H×W each
    if grid_to_truth is not None:
        tx, ty, tyaw = (float(v) for v in grid_to_truth)
        cos_yaw, sin_yaw = math.cos(tyaw), math.sin(tyaw)
        grid_x, grid_y = (tx + cos_yaw * grid_x - sin_yaw * grid_y, ty + sin_yaw * grid_x + cos_yaw * grid_y)
    truth_col = np.floor((grid_x - truth_origin[0]) / truth_resolution).astype(np.int64)
    truth_row = np.floor((grid_y - truth_origin[1]) / truth_resolution).astype(np.int64)
    inside = (truth_row >= 0) & (truth_row < truth.shape[0]) & (truth_col >= 0) & (truth_col < truth.shape[1])
    sampled = np.full(grid_x.shape, -1, dtype=np.int64)
    sampled[inside] = truth[truth_row[inside], truth_col[inside]]
    return sampled


@dataclass(frozen=True)
class MapQualityResult:
    cells_in_world: int  # cells whose centre has a true class
    cells_known: int  # of those, cells the map has a class for
    cells_correct: int  # of the known, cells whose class is the true one
    known_per_class: tuple[int, ...]  # known cells by true class
    correct_per_class: tuple[int, ...]

    @property
    def seen_fraction(self) -> float:
        return self.cells_known / self.cells_in_world if self.cells_in_world else 0.0

    @property
    def accuracy(self) -> float:
        return self.cells_correct / self.cells_known if self.cells_known else 0.0


def map_quality(labels: np.ndarray, truth: np.ndarray, num_classes: int) -> MapQualityResult:
    """Compare an H×W map (class per cell, negative = unknown) with the H×W truth at its cells (−1 = none)."""
    labels = np.asarray(labels)
    truth = np.asarray(truth)
    if labels.shape != truth.shape:
        raise ValueError(f"map {labels.shape} and truth {truth.shape} differ in shape")
    in_world = (truth >= 0) & (truth < num_classes)
    known = in_world & (labels >= 0)
    correct = known & (labels == truth)
    return MapQualityResult(
        int(np.count_nonzero(in_world)),
        int(np.count_nonzero(known)),
        int(np.count_nonzero(correct)),
        tuple(int(v) for v in np.bincount(truth[known], minlength=num_classes)[:num_classes]),
        tuple(int(v) for v in np.bincount(truth[correct], minlength=num_classes)[:num_classes]),
    )
