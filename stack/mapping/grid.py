"""Rolling semantic grid: labelled hits → per-cell class evidence → C×H×W class probabilities.

Pure numpy core of the mapping module (no middleware). The grid lives in the `odom` frame and is
centred on the robot; it scrolls by whole cells so that its origin stays a multiple of the
resolution and the evidence of the cells that stay in view is kept exactly. Hits arrive in the
robot's `base_link` frame with the robot's ESTIMATED pose, so odometry drift shows in the map as it
would on a real robot. Grid conventions (docs/concepts/design.md): rows = H along y, cols = W along x, origin =
position of the corner of cell (0, 0).

`SemanticGrid` counts labelled hits (the ideal sensors' labels). `ProbabilisticGrid` fuses class
probabilities (a segmentation network's output) into a per-cell posterior:
Each cell keeps log-probabilities L[c] up to a constant (log-odds between classes). One scan is one view of
a cell: the points of the scan that fall in it are averaged in log space, and the view adds

    L[c] += w · mean_points log max(p_c, p_floor)

with w = `observation_weight` ≤ 1, because views of one cell are not independent (the sensor misreads a
region consistently for a while, so ten views carry less than ten views' evidence). L is then shifted
so its largest entry is 0 and clamped at −`max_log_odds`, so no cell becomes so sure that later
contradicting views cannot turn it (as occupancy grids clamp their log-odds). The posterior is
softmax(L). With a decay half-life, L shrinks towards uniform and the view count fades; a cell whose
view count falls below `forget_below` is unknown again. Cells never seen stay unknown: no class, all
probabilities zero (never defaulted to a class).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stack.mapping.config import GridConfig
from stack.mapping.quality import truth_at_cells


@dataclass(frozen=True)
class FuseStats:
    """What one fuse() call did with its hits; every hit lands in exactly one count."""

    fused: int = 0
    nan_hits: int = 0  # a non-finite coordinate
    out_of_range: int = 0  # horizontal distance outside [min_range, max_range]
    bad_label: int = 0  # label not an index into the class list
    outside_grid: int = 0  # in range but outside the grid's current extent
    nan_pose: bool = False  # the whole scan was ignored: its pose was not finite

    @property
    def ignored(self) -> int:
        return self.nan_hits + self.out_of_range + self.bad_label + self.outside_grid


@dataclass
class MappingCounters:
    """Running totals since construction (or reset_counters()), for status/diagnostics."""

    scans: int = 0
    scans_empty: int = 0
    scans_nan_pose: int = 0
    hits_fused: int = 0
    hits_nan: int = 0
    hits_out_of_range: int = 0
    hits_bad_label: int = 0
    hits_outside_grid: int = 0
    hits_nan_pose: int = 0  # hits dropped with their scan because the pose was not finite
    recenters: int = 0

    def as_dict(self) -> dict[str, int]:
        return dataclasses.asdict(self)


class SemanticGrid:
    """Rolling H×W grid of per-class hit evidence around the robot, in the odom frame."""

    def __init__(self, config: GridConfig, class_names: Sequence[str]):
        if not class_names:
            raise ValueError("SemanticGrid needs at least one class name")
        if len(class_names) > 127:
            raise ValueError(f"at most 127 classes fit an int8 label, got {len(class_names)}")
        self.config = config
        self.class_names: tuple[str, ...] = tuple(class_names)
        self._evidence = np.zeros((len(self.class_names), config.height, config.width), dtype=np.float32)
        self._origin_index = np.array([-(config.width // 2), -(config.height // 2)], dtype=np.int64)
        self._last_stamp_s: float | None = None
        self.counters = MappingCounters()

    # ----------------------------------------------------------------- geometry
    @property
    def resolution(self) -> float:
        return self.config.resolution

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) = (rows along y, cols along x)."""
        return self.config.height, self.config.width

    @property
    def num_classes(self) -> int:
        return len(self.class_names)

    @property
    def origin(self) -> tuple[float, float]:
        """Odom-frame position of the corner of cell (0, 0); always a multiple of the resolution."""
        index_x, index_y = self._origin_index
        return float(index_x * self.resolution), float(index_y * self.resolution)

    def cell_of(self, x: np.ndarray | float, y: np.ndarray | float) -> tuple[np.ndarray, np.ndarray]:
        """(row, col) of odom-frame points under the current origin; not bounds-checked."""
        global_col = np.floor(np.asarray(x, dtype=np.float64) / self.resolution).astype(np.int64)
        global_row = np.floor(np.asarray(y, dtype=np.float64) / self.resolution).astype(np.int64)
        return global_row - self._origin_index[1], global_col - self._origin_index[0]

    def cell_centers(self) -> tuple[np.ndarray, np.ndarray]:
        """Odom-frame x (W,) and y (H,) of the cell centres."""
        height, width = self.shape
        xs = (self._origin_index[0] + np.arange(width) + 0.5) * self.resolution
        ys = (self._origin_index[1] + np.arange(height) + 0.5) * self.resolution
        return xs, ys

    def recenter(self, x: float, y: float) -> bool:
        """Scroll the grid by whole cells so that (x, y) sits in its centre cell; True if it moved.

        Evidence of cells that stay inside the grid is kept; cells scrolled out are dropped and the
        newly exposed cells start unknown.
        """
        if not (math.isfinite(x) and math.isfinite(y)):
            return False
        height, width = self.shape
        new_index = np.array(
            [math.floor(x / self.resolution) - width // 2, math.floor(y / self.resolution) - height // 2],
            dtype=np.int64,
        )
        shift_x, shift_y = (int(v) for v in new_index - self._origin_index)
        if shift_x == 0 and shift_y == 0:
            return False
        self._evidence = _shifted(self._evidence, shift_y, shift_x)
        self._origin_index = new_index
        self.counters.recenters += 1
        return True

    # ----------------------------------------------------------------- fusion
    def fuse(
        self, hits_xyz: np.ndarray, labels: np.ndarray, pose_xyyaw: Sequence[float], stamp_s: float | None = None
    ) -> FuseStats:
        """Add one scan: hits (N×3, base_link) with class labels (N,) seen from `pose` (x, y, yaw in odom).

        Non-finite hits, hits out of range, hits with a label outside the class list and hits
        outside the grid are ignored and counted; a non-finite pose drops the whole scan (counted).
        With `stamp_s` and a decay half-life configured, old evidence decays first.
        """
        hits = np.asarray(hits_xyz)
        labels = np.asarray(labels)
        if hits.ndim != 2 or hits.shape[1] < 2:
            raise ValueError(f"hits must be N×3 (or N×2), got shape {hits.shape}")
        if labels.shape != (hits.shape[0],):
            raise ValueError(f"labels must have shape ({hits.shape[0]},), got {labels.shape}")
        pose = np.asarray(pose_xyyaw, dtype=np.float64)
        early = self._start_scan(hits, pose, stamp_s)
        if early is not None:
            return early
        label_ok = (labels >= 0) & (labels < self.num_classes)
        finite, in_range, keep, row, col, inside = self._place(hits, pose, label_ok)
        cfg = self.config
        height, width = self.shape
        kept_labels = labels[keep][inside].astype(np.int64)
        flat = (kept_labels * height + row[inside]) * width + col[inside]
        counts = np.bincount(flat, minlength=self._evidence.size)
        self._evidence += (counts.reshape(self._evidence.shape) * cfg.hit_weight).astype(np.float32)

        return self._counted(
            FuseStats(
                fused=int(flat.size),
                nan_hits=int(np.count_nonzero(~finite)),
                out_of_range=int(np.count_nonzero(finite & ~in_range)),
                bad_label=int(np.count_nonzero(finite & in_range & ~label_ok)),
                outside_grid=int(inside.size - flat.size),
            )
        )

    def _start_scan(self, hits: np.ndarray, pose: np.ndarray, stamp_s: float | None) -> FuseStats | None:
        """The steps every scan takes before its hits: count it; drop it whole on a bad pose; decay;
        recentre. Returns the scan's stats when nothing more is to be done (bad pose, no hits)."""
        if pose.shape != (3,):
            raise ValueError(f"pose must be (x, y, yaw), got shape {pose.shape}")
        self.counters.scans += 1
        count = hits.shape[0]
        if not np.isfinite(pose).all():
            self.counters.scans_nan_pose += 1
            self.counters.hits_nan_pose += count
            return FuseStats(nan_pose=True)
        if stamp_s is not None:
            self.advance_time(stamp_s)
        if self.config.follow_robot:
            self.recenter(pose[0], pose[1])
        if count == 0:
            self.counters.scans_empty += 1
            return FuseStats()
        return None

    def _place(
        self, hits: np.ndarray, pose: np.ndarray, valid: np.ndarray | bool = True
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hits (base_link) → cells: (finite, in_range, keep = finite & in_range & valid, row, col of the
        kept hits, inside the grid of those)."""
        cfg = self.config
        finite = np.isfinite(hits).all(axis=1)
        range_sq = hits[:, 0].astype(np.float64) ** 2 + hits[:, 1].astype(np.float64) ** 2
        with np.errstate(invalid="ignore"):
            in_range = (range_sq >= cfg.min_range**2) & (range_sq <= cfg.max_range**2)
        keep = finite & in_range & valid
        cos_yaw, sin_yaw = math.cos(pose[2]), math.sin(pose[2])
        bx, by = hits[keep, 0].astype(np.float64), hits[keep, 1].astype(np.float64)
        row, col = self.cell_of(pose[0] + cos_yaw * bx - sin_yaw * by, pose[1] + sin_yaw * bx + cos_yaw * by)
        height, width = self.shape
        inside = (row >= 0) & (row < height) & (col >= 0) & (col < width)
        return finite, in_range, keep, row, col, inside

    def _counted(self, stats: FuseStats) -> FuseStats:
        """Add one scan's hit counts to the running totals."""
        c = self.counters
        c.hits_fused += stats.fused
        c.hits_nan += stats.nan_hits
        c.hits_out_of_range += stats.out_of_range
        c.hits_bad_label += stats.bad_label
        c.hits_outside_grid += stats.outside_grid
        return stats

    def advance_time(self, stamp_s: float) -> None:
        """Decay evidence by the time elapsed since the last stamp (no-op without a half-life)."""
        if not math.isfinite(stamp_s):
            return
        if self._last_stamp_s is not None and stamp_s > self._last_stamp_s:
            self.decay(stamp_s - self._last_stamp_s)
        if self._last_stamp_s is None or stamp_s > self._last_stamp_s:
            self._last_stamp_s = stamp_s

    def decay(self, dt_s: float) -> None:
        """Scale all evidence by 0.5^(dt / half-life); cells that fall below `forget_below` become unknown."""
        if not self.config.decays or not dt_s > 0:
            return
        self._evidence *= np.float32(0.5 ** (dt_s / self.config.decay_half_life_s))
        faded = self._evidence.sum(axis=0) < self.config.forget_below
        self._evidence[:, faded] = 0.0

    def fill_from_truth(
        self,
        truth_labels: np.ndarray,
        truth_origin: Sequence[float],
        truth_resolution: float,
        center_xy: Sequence[float] | None = None,
        grid_to_truth: Sequence[float] | None = None,
    ) -> int:
        """Replace the grid's content by a ground-truth label grid sampled at the cell centres.

        `truth_labels` is an int H'×W' grid (negative = unknown) with its own origin/resolution; cells
        whose centre falls outside it, or on an unknown truth label, become unknown. `grid_to_truth` is
        the pose (x, y, yaw) of this grid's frame in the truth's frame (default: the same frame), e.g.
        the world → odom transform when the truth map is in `world`. Returns the number of known cells.
        """
        if center_xy is not None:
            self.recenter(float(center_xy[0]), float(center_xy[1]))
        xs, ys = self.cell_centers()
        sampled = truth_at_cells(xs, ys, truth_labels, truth_origin, truth_resolution, grid_to_truth)
        known = (sampled >= 0) & (sampled < self.num_classes)
        rows, cols = np.nonzero(known)
        self._evidence[:] = 0.0
        self._evidence[sampled[rows, cols], rows, cols] = self.config.hit_weight
        return int(rows.size)

    def reset(self) -> None:
        """Forget all evidence (the origin and counters stay)."""
        self._evidence[:] = 0.0
        self._last_stamp_s = None

    # ----------------------------------------------------------------- outputs
    @property
    def evidence(self) -> np.ndarray:
        """C×H×W accumulated (possibly decayed) hit evidence; a read-only view."""
        view = self._evidence.view()
        view.flags.writeable = False
        return view

    def observed(self) -> np.ndarray:
        """H×W bool: the cell has evidence (otherwise it is unknown)."""
        return self._evidence.sum(axis=0) > 0

    def probabilities(self) -> np.ndarray:
        """C×H×W float32 class probabilities (sum to 1 on observed cells, all zero on unknown cells)."""
        total = self._evidence.sum(axis=0)
        prior = np.float32(self.config.dirichlet_prior)
        numerator = self._evidence + prior
        denominator = total + prior * self.num_classes
        probs = np.zeros_like(self._evidence)
        np.divide(numerator, denominator, out=probs, where=(total > 0)[None, :, :])
        return probs

    def labels(self) -> np.ndarray:
        """H×W int8 most likely class index; `unknown_label` (−1) where never observed."""
        out = np.argmax(self._evidence, axis=0).astype(np.int8)
        out[self._evidence.sum(axis=0) <= 0] = self.config.unknown_label
        return out


PROBABILITY_TOLERANCE = 1e-3  # |Σ_c p_c − 1| a point's probabilities may be off by (float32 rounding)


def probability_problem(probs: np.ndarray, num_classes: int) -> str | None:
    """Why an N×C array is not a set of class-probability rows for `num_classes` classes, or None."""
    if probs.ndim != 2 or probs.shape[1] != num_classes:
        return f"expected N×{num_classes} class probabilities, got shape {probs.shape}"
    if probs.size == 0:
        return None
    if not np.isfinite(probs).all():
        return f"{int(np.count_nonzero(~np.isfinite(probs).all(axis=1)))} points have non-finite probabilities"
    if (probs < 0).any():
        return f"{int(np.count_nonzero((probs < 0).any(axis=1)))} points have negative probabilities"
    off = np.abs(probs.sum(axis=1, dtype=np.float64) - 1.0) > PROBABILITY_TOLERANCE
    if off.any():
        return f"{int(np.count_nonzero(off))} points have probabilities that do not sum to 1"
    return None


class ProbabilisticGrid(SemanticGrid):
    """The rolling grid with a class posterior per cell (log-probabilities), fed class-probability points."""

    def __init__(self, config: GridConfig, class_names: Sequence[str]):
        super().__init__(config, class_names)
        self._views = np.zeros(self.shape, dtype=np.float32)  # views per cell (decays with the evidence)

    def recenter(self, x: float, y: float) -> bool:
        before = self._origin_index.copy()
        moved = super().recenter(x, y)
        if moved:
            shift_x, shift_y = (int(v) for v in self._origin_index - before)
            self._views = _shifted(self._views, shift_y, shift_x)
        return moved

    def fuse_probabilities(
        self, hits_xyz: np.ndarray, probs: np.ndarray, pose_xyyaw: Sequence[float], stamp_s: float | None = None
    ) -> FuseStats:
        """Add one view: hits (N×3, base_link) with class probabilities (N×C) seen from `pose` (odom).

        The probabilities must be rows of C non-negative numbers summing to 1 (ValueError otherwise, so a
        node refuses the whole scan); hits that are not finite, out of range or off the grid are counted."""
        hits = np.asarray(hits_xyz)
        probs = np.asarray(probs)
        if hits.ndim != 2 or hits.shape[1] < 2:
            raise ValueError(f"hits must be N×3 (or N×2), got shape {hits.shape}")
        problem = probability_problem(probs, self.num_classes)
        if problem is None and probs.shape[0] != hits.shape[0]:
            problem = f"{probs.shape[0]} probability rows for {hits.shape[0]} hits"
        if problem:
            raise ValueError(problem)
        pose = np.asarray(pose_xyyaw, dtype=np.float64)
        early = self._start_scan(hits, pose, stamp_s)
        if early is not None:
            return early
        finite, in_range, keep, row, col, inside = self._place(hits, pose)
        cfg = self.config
        height, width = self.shape
        cell = row[inside] * width + col[inside]
        if cell.size:
            log_p = np.log(np.maximum(probs[keep][inside].astype(np.float64), cfg.probability_floor))  # [M, C]
            points = np.bincount(cell, minlength=height * width)
            seen = points > 0
            sums = np.stack(
                [np.bincount(cell, weights=log_p[:, c], minlength=height * width) for c in range(log_p.shape[1])]
            )
            view = (sums[:, seen] / points[seen]) * cfg.observation_weight  # [C, cells seen]
            flat = self._evidence.reshape(self.num_classes, -1)
            updated = flat[:, seen] + view
            updated -= updated.max(axis=0, keepdims=True)
            flat[:, seen] = np.maximum(updated, -cfg.max_log_odds).astype(np.float32)
            self._views.reshape(-1)[seen] += np.float32(1.0)
        return self._counted(
            FuseStats(
                fused=int(cell.size),
                nan_hits=int(np.count_nonzero(~finite)),
                out_of_range=int(np.count_nonzero(finite & ~in_range)),
                outside_grid=int(inside.size - cell.size),
            )
        )

    def fuse(self, hits_xyz, labels, pose_xyyaw, stamp_s=None) -> FuseStats:
        """Labels as certain probabilities (one-hot, clipped to the floor by the log)."""
        labels = np.asarray(labels)
        ok = (labels >= 0) & (labels < self.num_classes)
        probs = np.zeros((labels.shape[0], self.num_classes), dtype=np.float32)
        probs[np.flatnonzero(ok), labels[ok].astype(np.int64)] = 1.0
        probs[~ok] = 1.0 / self.num_classes
        return self.fuse_probabilities(hits_xyz, probs, pose_xyyaw, stamp_s)

    def decay(self, dt_s: float) -> None:
        """L shrinks towards uniform and the view count fades by 0.5^(dt / half-life); faded cells are unknown."""
        if not self.config.decays or not dt_s > 0:
            return
        factor = np.float32(0.5 ** (dt_s / self.config.decay_half_life_s))
        self._evidence *= factor
        self._views *= factor
        faded = self._views < self.config.forget_below
        self._evidence[:, faded] = 0.0
        self._views[faded] = 0.0

    def reset(self) -> None:
        super().reset()
        self._views[:] = 0.0

    def fill_from_truth(self, *args, **kwargs) -> int:
        raise NotImplementedError("a probabilistic grid is fed by views; fill a SemanticGrid from the truth")

    @property
    def views(self) -> np.ndarray:
        """H×W (decayed) number of views per cell; a read-only view."""
        out = self._views.view()
        out.flags.writeable = False
        return out

    def observed(self) -> np.ndarray:
        return self._views > 0

    def probabilities(self) -> np.ndarray:
        """C×H×W float32 posterior (softmax of L) on seen cells, all zero on cells never seen."""
        seen = self.observed()
        weights = np.exp(self._evidence)  # L ≤ 0, the largest 0: no overflow
        probs = weights / weights.sum(axis=0, keepdims=True)
        probs[:, ~seen] = 0.0
        return probs.astype(np.float32)

    def labels(self) -> np.ndarray:
        out = np.argmax(self._evidence, axis=0).astype(np.int8)
        out[~self.observed()] = self.config.unknown_label
        return out


def _shifted(array: np.ndarray, shift_rows: int, shift_cols: int) -> np.ndarray:
    """out[..., r, c] = array[..., r + shift_rows, c + shift_cols], zero where that falls outside."""
    out = np.zeros_like(array)
    height, width = array.shape[-2:]
    if abs(shift_rows) >= height or abs(shift_cols) >= width:
        return out
    dst_rows = slice(max(0, -shift_rows), height - max(0, shift_rows))
    src_rows = slice(max(0, shift_rows), height - max(0, -shift_rows))
    dst_cols = slice(max(0, -shift_cols), width - max(0, shift_cols))
    src_cols = slice(max(0, shift_cols), width - max(0, -shift_cols))
    out[..., dst_rows, dst_cols] = array[..., src_rows, src_cols]
    return out
