"""`bushwhack bench mapping`: time fusing one scan and producing the semantic grid outputs.

One iteration = fuse one N-hit scan (robot moving, so the grid scrolls now and then) → class
probabilities → labels → foxglove.Grid message → serialised bytes: what the mapping node does per
published grid. Budget (issue 7): 5 ms median for 2048 hits on the default 100×100 grid.
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from stack.mapping.config import load_mapping_config
from stack.mapping.grid import SemanticGrid
from stack.msgs.layers import semantic_grid_to_msg

BUDGET_MS = 5.0
DEFAULT_CLASSES = ("dirt", "grass", "bush", "tree")
STAGES = ("fuse", "probabilities", "labels", "encode", "serialize")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `bushwhack bench mapping`."""
    parser.add_argument("--hits", type=int, default=2048, help="hits per scan (default 2048)")
    parser.add_argument("--iterations", type=int, default=300, help="timed iterations (default 300)")
    parser.add_argument("--warmup", type=int, default=20, help="untimed iterations first (default 20)")
    parser.add_argument("--classes", type=int, default=len(DEFAULT_CLASSES), help="number of classes")
    parser.add_argument("--config", default="mapping.yaml", help="mapping config (configs/mapping.yaml)")
    parser.add_argument("--seed", type=int, default=0)
    if "--json" not in parser._option_string_actions:  # the CLI may already offer --json globally
        parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _scans(rng: np.random.Generator, count: int, hits: int, classes: int, max_range: float):
    """Synthetic lidar-like scans (base_link hits within range, a few out of range) along a drive."""
    for i in range(count):
        bearing = rng.uniform(-math.pi, math.pi, hits)
        distance = rng.uniform(0.5, max_range * 1.05, hits)
        xyz = np.stack(
            [distance * np.cos(bearing), distance * np.sin(bearing), rng.uniform(0.0, 1.5, hits)], axis=1
        ).astype(np.float32)
        labels = rng.integers(0, classes, hits).astype(np.uint8)
        pose = (0.05 * i, 0.02 * i, 0.01 * i)  # 0.5 m/s at 10 Hz: scrolls every ~8 scans
        yield xyz, labels, pose


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print a table (or JSON). Returns 0 (figures, not a test)."""
    config = load_mapping_config(args.config)
    class_names = [DEFAULT_CLASSES[k] if k < len(DEFAULT_CLASSES) else f"class{k}" for k in range(args.classes)]
    grid = SemanticGrid(config.grid, class_names)
    rng = np.random.default_rng(args.seed)
    timings: dict[str, list[float]] = {stage: [] for stage in (*STAGES, "total")}
    payload_bytes = 0
    for i, (xyz, labels, pose) in enumerate(
        _scans(rng, args.warmup + args.iterations, args.hits, args.classes, config.grid.max_range)
    ):
        t0 = time.perf_counter()
        grid.fuse(xyz, labels, pose, stamp_s=0.1 * i)
        t1 = time.perf_counter()
        probs = grid.probabilities()
        t2 = time.perf_counter()
        cell_labels = grid.labels()
        t3 = time.perf_counter()
        msg = semantic_grid_to_msg(
            cell_labels, probs, grid.class_names, grid.origin, grid.resolution, stamp_ns=int(i * 1e8)
        )
        t4 = time.perf_counter()
        payload = msg.SerializeToString()
        t5 = time.perf_counter()
        if i < args.warmup:
            continue
        payload_bytes = len(payload)
        durations = (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t5 - t0)
        for stage, dt in zip((*STAGES, "total"), durations, strict=True):
            timings[stage].append(dt * 1e3)

    rows = {
        stage: {"median_ms": float(np.median(v)), "p90_ms": float(np.percentile(v, 90)), "max_ms": float(np.max(v))}
        for stage, v in timings.items()
    }
    height, width = grid.shape
    result = {
        "benchmark": "mapping",
        "hits_per_scan": args.hits,
        "grid": f"{width}x{height} @ {grid.resolution} m",
        "classes": args.classes,
        "iterations": args.iterations,
        "payload_bytes": payload_bytes,
        "stages": rows,
        "median_ms": rows["total"]["median_ms"],
        "budget_ms": BUDGET_MS,
        "within_budget": rows["total"]["median_ms"] <= BUDGET_MS,
        "counters": grid.counters.as_dict(),
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        f"bench mapping: {args.hits} hits/scan, grid {result['grid']}, {args.classes} classes, "
        f"{args.iterations} iterations, Grid payload {payload_bytes} bytes"
    )
    print(f"{'stage':<14}{'median ms':>11}{'p90 ms':>9}{'max ms':>9}")
    for stage, row in rows.items():
        print(f"{stage:<14}{row['median_ms']:>11.3f}{row['p90_ms']:>9.3f}{row['max_ms']:>9.3f}")
    verdict = "within" if result["within_budget"] else "OVER"
    print(f"median total {result['median_ms']:.3f} ms: {verdict} the {BUDGET_MS:.0f} ms budget")
    return 0


if __name__ == "__main__":
    _parser = argparse.ArgumentParser(description=__doc__)
    add_arguments(_parser)
    raise SystemExit(run(_parser.parse_args()))
