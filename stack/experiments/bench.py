"""`bushwhack bench NAME`: each benchmark is a module stack/experiments/bench_<NAME>.py exposing
`add_arguments(parser)` and `run(args) -> int`. Benchmarks print figures; tests never time things."""

from __future__ import annotations

import argparse

from stack.experiments.dispatch import add_module_commands

BENCHMARKS = {
    "runtime": "Node API vs raw zenoh-python: latency p50/p99 (64 B, 400 KB) and max rate",
    "mapping": "fuse a 2048-hit scan and publish the semantic grid",
    "speedmap": "risk-adjusted speed map from labels / class probabilities vs the naive pipeline",
    "mppi": "one MPPI iteration vs pytorch_mppi on the same problem",
    "record": "recorder throughput under load, lost sequence numbers",
    "perception": "the segmentation sensor against the truth: accuracy by range, confusion, seen share, cost",
    "sim": "simulator realtime factor with the semantic patch and with the lidar",
    "stack": "one full stack in lockstep: real-time factor, reset overhead, per-module tick breakdown",
}


def add_bench(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="performance benchmarks")
    add_module_commands(
        p, "bench", {name: (f"stack.experiments.bench_{name}", help_) for name, help_ in BENCHMARKS.items()}, "bench"
    )
