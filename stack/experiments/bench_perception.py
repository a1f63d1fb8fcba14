"""`bushwhack bench perception`: the segmentation sensor measured against the truth, and what it costs.

At random poses in the world (seeded), with the latent error field moved on by `--gap-s` between scans
(so scans are nearly independent), it measures per range band the share of seen points read as their
true class beside what the configured error model says it should be; the confusion matrix (true class
→ read class); the fraction of the mapping's 40 m grid around the robot that one scan of each view
sees; and per scan the ray casting (camera, lidar) and the fusion into the mapping's probabilistic grid.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import asdict, dataclass, field

import numpy as np

RANGE_BANDS_M = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, 30.0)


@dataclass
class PerceptionMeasurement:
    scans: int
    classes: list[str]
    # nearest first: range_m, band_m, accuracy (its 95 % interval from a bootstrap over poses), configured, points
    accuracy_by_range: list[dict] = field(default_factory=list)
    confusion: list[list[float]] = field(default_factory=list)  # [true][read] shares (rows sum to 1)
    confusion_counts: list[list[int]] = field(default_factory=list)
    seen_fraction: dict[str, float] = field(default_factory=dict)  # view → share of the 100×100 grid one scan sees
    points_per_scan: dict[str, float] = field(default_factory=dict)
    scan_ms: dict[str, float] = field(default_factory=dict)  # view → median ms per scan
    fuse_ms: float = 0.0  # median ms to fuse one scan (both views) into the probabilistic grid
    fuse_2048_ms: float = 0.0  # median ms to fuse a 2048-point scan


def _quaternion(yaw: float) -> np.ndarray:
    return np.array([0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)])


def measure_perception(
    world: str = "worlds/default.yaml", scans: int = 100, seed: int = 0, gap_s: float = 10.0, area: str | None = "test"
) -> PerceptionMeasurement:
    """Measure the segmentation sensor of `world` over `scans` poses (see the module docstring)."""
    from sim.sensors import rotation_matrix
    from sim.simulator import Simulator
    from stack.mapping.config import GridConfig
    from stack.mapping.grid import ProbabilisticGrid

    rng = np.random.default_rng(seed)
    with Simulator(world, seed=seed, perception="realistic") as sim:
        sensor, w = sim.segmentation, sim.world
        classes = list(w.classes)
        c = len(classes)
        bounds = w.config.areas[area] if area else (0.0, 0.0, *w.size)
        grid_cfg = GridConfig()
        band_edges = np.asarray(RANGE_BANDS_M)
        bands = len(band_edges) - 1
        correct, expected, points = np.zeros((scans, bands)), np.zeros((scans, bands)), np.zeros((scans, bands))
        confusion = np.zeros((c, c), dtype=np.int64)
        seen: dict[str, list[float]] = {}
        counts: dict[str, list[int]] = {}
        cost: dict[str, list[float]] = {}
        fuse_cost: list[float] = []
        extent = grid_cfg.width * grid_cfg.resolution / 2
        for k in range(scans):
            x, y = rng.uniform(bounds[0], bounds[2]), rng.uniform(bounds[1], bounds[3])
            yaw = rng.uniform(-math.pi, math.pi)
            position = np.array([x, y, float(w.height_at(np.array([x, y]))) + 0.35])
            orientation = _quaternion(yaw)
            stamp = int(round((k + 1) * gap_s * 1e9))
            views = []
            t0 = time.process_time()
            views.append(sensor.camera_scan(stamp, position, orientation))
            t1 = time.process_time()
            views.append(sensor.lidar_scan(stamp, position, orientation))
            t2 = time.process_time()
            cost.setdefault("camera", []).append((t1 - t0) * 1e3)
            cost.setdefault("lidar", []).append((t2 - t1) * 1e3)
            grid = ProbabilisticGrid(grid_cfg, classes)
            t3 = time.process_time()
            for scan in views:
                assert scan.probabilities is not None
                grid.fuse_probabilities(scan.points_base, scan.probabilities, (x, y, yaw))
            fuse_cost.append((time.process_time() - t3) * 1e3)
            for scan in views:
                assert scan.true_labels is not None
                true = scan.true_labels.astype(np.int64)
                read = scan.labels.astype(np.int64)
                # ranges as the error model's: horizontal, from the sensor that saw the point
                world_origin = position + rotation_matrix(orientation) @ np.asarray(scan.sensor_origin)
                r = np.hypot(scan.points_world[:, 0] - world_origin[0], scan.points_world[:, 1] - world_origin[1])
                band = np.clip(np.searchsorted(band_edges, r, side="right") - 1, 0, len(band_edges) - 2)
                np.add.at(correct[k], band, (true == read).astype(float))
                np.add.at(expected[k], band, 1.0 - sensor.model.error_rate(true, r))
                np.add.at(points[k], band, 1.0)
                np.add.at(confusion, (true, read), 1)
                rel = scan.points_world[:, :2] - position[:2]
                inside = (np.abs(rel) < extent).all(axis=1)
                cells = np.unique(np.floor(rel[inside] / grid_cfg.resolution).astype(np.int64), axis=0)
                seen.setdefault(scan.view, []).append(cells.shape[0] / (grid_cfg.width * grid_cfg.height))
                counts.setdefault(scan.view, []).append(len(scan))
        # fusing a 2048-point scan (mapping's budget)
        grid = ProbabilisticGrid(grid_cfg, classes)
        big = rng.uniform(-18, 18, (2048, 3))
        big_probs = rng.dirichlet(np.ones(c), 2048).astype(np.float32)
        big_probs /= big_probs.sum(axis=1, keepdims=True)
        fuse_2048 = []
        for _ in range(20):
            t = time.process_time()
            grid.fuse_probabilities(big, big_probs, (0.0, 0.0, 0.0))
            fuse_2048.append((time.process_time() - t) * 1e3)
    rows = confusion.sum(axis=1, keepdims=True)
    # errors come in patches, so points are not independent draws: a 95 % interval from a bootstrap over poses
    resample = np.random.default_rng(seed + 1).integers(0, scans, (1000, scans))
    boot = correct[resample].sum(axis=1) / np.maximum(points[resample].sum(axis=1), 1)  # [1000, bands]
    low, high = np.percentile(boot, [2.5, 97.5], axis=0)
    correct, expected, points = correct.sum(axis=0), expected.sum(axis=0), points.sum(axis=0)
    return PerceptionMeasurement(
        scans=scans,
        classes=classes,
        accuracy_by_range=[
            {
                "range_m": float((band_edges[i] + band_edges[i + 1]) / 2),
                "band_m": [float(band_edges[i]), float(band_edges[i + 1])],
                "accuracy": float(correct[i] / points[i]),
                "accuracy_ci95": [float(low[i]), float(high[i])],
                "configured": float(expected[i] / points[i]),
                "points": int(points[i]),
            }
            for i in range(len(points))
            if points[i] > 0
        ],
        confusion=(confusion / np.maximum(rows, 1)).round(4).tolist(),
        confusion_counts=confusion.tolist(),
        seen_fraction={view: float(np.mean(v)) for view, v in seen.items()},
        points_per_scan={view: float(np.mean(v)) for view, v in counts.items()},
        scan_ms={view: float(np.median(v)) for view, v in cost.items()},
        fuse_ms=float(np.median(fuse_cost)),
        fuse_2048_ms=float(np.median(fuse_2048)),
    )


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", default="worlds/default.yaml")
    p.add_argument("--scans", type=int, default=200, help="poses measured (one camera + one lidar scan each)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--gap-s", type=float, default=10.0, help="sim seconds between scans (the error field moves on)")
    p.add_argument("--json", action="store_true")


def run(args: argparse.Namespace) -> int:
    m = measure_perception(args.world, args.scans, args.seed, args.gap_s)
    if args.json:
        print(json.dumps(asdict(m), indent=2))
        return 0
    print(f"segmentation sensor, {m.scans} poses in {args.world} (camera + lidar views)")
    print("range band (m)   measured accuracy (95 % CI over poses)   configured   points")
    for row in m.accuracy_by_range:
        lo, hi = row["band_m"]
        ci = row["accuracy_ci95"]
        print(
            f"  {lo:4.0f}-{hi:<4.0f}        {row['accuracy']:.3f} ({ci[0]:.3f}-{ci[1]:.3f})          "
            f"{row['configured']:.3f}      {row['points']}"
        )
    print("confusion (rows: true class, columns: read as)  " + "  ".join(m.classes))
    for name, shares in zip(m.classes, m.confusion):
        print(f"  {name:>12}: " + "  ".join(f"{v:.3f}" for v in shares))
    for view in m.scan_ms:
        print(
            f"{view}: {m.points_per_scan[view]:.0f} points/scan, sees {100 * m.seen_fraction[view]:.1f}% of the "
            f"40 m grid, {m.scan_ms[view]:.2f} ms/scan (median)"
        )
    print(
        f"fusion into the probabilistic grid: {m.fuse_ms:.2f} ms per pose (both views), "
        f"{m.fuse_2048_ms:.2f} ms per 2048-point scan (median)"
    )
    return 0
