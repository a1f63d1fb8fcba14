"""`bushwhack bench speedmap`: time the risk-adjusted speed map, fast paths beside the naive pipeline.

For a K-layer H×W map with B bins (default 10 × 100 × 100, 10 bins; issue 6 targets: labels ≤ 1 ms,
class probabilities ≤ 15 ms, medians):
- labels, cached      : the steady state, one gather from the cached K×C risk table
- labels, after change: α/β just changed (risk of the K×C table recomputed, then the gather)
- labels, naive       : network on every cell and layer (K·H·W inputs), then mean and CVaR
- probs, mixture      : exact Σ_c P(c)·p(s | s_cmd, c) via the cached tables, then exact CVaR per cell
- probs, naive mixture: network on every cell, layer and class, mix, then mean and CVaR
- probs, naive input  : network on every cell and layer with the probabilities as input, mean, CVaR
The figures also show each fast path's largest difference from its naive reference.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch

from stack.speedmap.mapbuilder import SpeedMapBuilder
from stack.speedmap.model import SpeedModel

DEFAULT_CLASSES = ("dirt", "grass", "bush", "tree")
TARGET_MS = {"labels_cached": 1.0, "labels_after_change": 1.0, "probs_mixture": 15.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of `bushwhack bench speedmap`."""
    parser.add_argument("--layers", type=int, default=10, help="K commanded-speed layers (default 10)")
    parser.add_argument("--size", type=int, default=100, help="map is size × size cells (default 100)")
    parser.add_argument("--bins", type=int, default=10, help="B speed bins (default 10)")
    parser.add_argument("--classes", type=int, default=len(DEFAULT_CLASSES), help="number of classes")
    parser.add_argument("--model", default=None, help="model file (default: an untrained paper-sized net)")
    parser.add_argument("--repeats", type=int, default=50, help="timed runs of the fast paths (default 50)")
    parser.add_argument("--naive-repeats", type=int, default=10, help="timed runs of the naive paths")
    parser.add_argument("--alpha", type=float, default=0.1)
    parser.add_argument("--beta", type=float, default=0.5)
    parser.add_argument("--seed", type=int, default=0)
    if "--json" not in parser._option_string_actions:  # the CLI may already offer --json globally
        parser.add_argument("--json", action="store_true", help="print the figures as JSON")


def _time(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return out


def _stats(samples: list[float]) -> dict[str, float]:
    return {
        "median_ms": float(np.median(samples)),
        "p90_ms": float(np.percentile(samples, 90)),
        "min_ms": float(np.min(samples)),
        "runs": len(samples),
    }


def run(args: argparse.Namespace) -> int:
    """Run the benchmark; print a table (or JSON). Returns 0 (figures, not a test)."""
    rng = np.random.default_rng(args.seed)
    if args.model:
        model = SpeedModel.load(args.model)
    else:
        names = [DEFAULT_CLASSES[k] if k < len(DEFAULT_CLASSES) else f"class{k}" for k in range(args.classes)]
        model = SpeedModel(names, num_bins=args.bins, seed=args.seed)
    c, n = model.num_classes, args.size
    builder = SpeedMapBuilder(model, args.alpha, args.beta, num_layers=args.layers)
    labels = rng.integers(-1, c, (n, n))  # a few unknown cells too
    probs = rng.dirichlet(np.full(c, 0.5), (n, n)).astype(np.float32).transpose(2, 0, 1).copy()
    unknown = rng.random((n, n)) < 0.05

    fast_labels = builder.build_from_labels(labels).risk_map
    fast_probs = builder.build_from_probs(probs, unknown).risk_map
    naive_labels = builder.naive_from_labels(labels).risk_map
    naive_mixture = builder.naive_mixture_from_probs(probs, unknown).risk_map

    flip = [args.beta, min(1.0, args.beta + 0.01)]

    def labels_after_change() -> None:
        flip.reverse()
        builder.set_risk(args.alpha, flip[0])
        builder.build_from_labels(labels)

    rows: dict[str, dict[str, Any]] = {
        "labels_cached": _stats(_time(lambda: builder.build_from_labels(labels), args.repeats)),
        "labels_after_change": _stats(_time(labels_after_change, args.repeats)),
        "labels_naive": _stats(_time(lambda: builder.naive_from_labels(labels), args.naive_repeats)),
    }
    builder.set_risk(args.alpha, args.beta)
    rows.update(
        {
            "probs_mixture": _stats(_time(lambda: builder.build_from_probs(probs, unknown), args.repeats)),
            "probs_naive_mixture": _stats(
                _time(lambda: builder.naive_mixture_from_probs(probs, unknown), args.naive_repeats)
            ),
            "probs_naive_input": _stats(_time(lambda: builder.naive_from_probs(probs, unknown), args.naive_repeats)),
        }
    )
    for name, target in TARGET_MS.items():
        rows[name]["target_ms"] = target
        rows[name]["within_target"] = rows[name]["median_ms"] <= target
    rows["labels_cached"]["max_abs_diff_vs_naive"] = float(np.abs(fast_labels - naive_labels).max())
    rows["probs_mixture"]["max_abs_diff_vs_naive"] = float(np.abs(fast_probs - naive_mixture).max())
    rows["labels_cached"]["speedup_vs_naive"] = rows["labels_naive"]["median_ms"] / rows["labels_cached"]["median_ms"]
    rows["probs_mixture"]["speedup_vs_naive"] = (
        rows["probs_naive_mixture"]["median_ms"] / rows["probs_mixture"]["median_ms"]
    )
    report = {
        "map": {
            "layers": args.layers,
            "height": n,
            "width": n,
            "bins": model.num_bins,
            "classes": c,
            "alpha": args.alpha,
            "beta": args.beta,
            "model": args.model or "untrained (seeded)",
        },
        "torch_threads": torch.get_num_threads(),
        "results": rows,
    }
    if getattr(args, "json", False):
        print(json.dumps(report, indent=2))
        return 0
    print(
        f"speed map {args.layers}×{n}×{n}, {model.num_bins} bins, {c} classes, α={args.alpha} β={args.beta}"
        f" (torch threads {report['torch_threads']})"
    )
    print(f"{'path':<22}{'median ms':>11}{'p90 ms':>9}{'target':>9}{'vs naive':>10}{'max |Δ|':>10}")
    for name, row in rows.items():
        target_text = f"≤{row['target_ms']:g}" if "target_ms" in row else ""
        speedup = f"{row['speedup_vs_naive']:.0f}×" if "speedup_vs_naive" in row else ""
        diff = f"{row['max_abs_diff_vs_naive']:.1e}" if "max_abs_diff_vs_naive" in row else ""
        print(f"{name:<22}{row['median_ms']:>11.3f}{row['p90_ms']:>9.3f}{target_text:>9}{speedup:>10}{diff:>10}")
    return 0


def main() -> int:  # for `python -m stack.experiments.bench_speedmap`
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(parser)
    return run(parser.parse_args())


if __name__ == "__main__":
    raise SystemExit(main())
