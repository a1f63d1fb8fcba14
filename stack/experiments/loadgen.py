"""A load generator for the recorder benchmark and tests (`python -m stack.experiments.loadgen`).

Publishes, paced by the wall clock, small bushwhack.SpeedSample messages on sim/speed, large
foxglove.Grid messages on mapping/semantic_map and, optionally, raw payloads of an unknown type;
then prints {key: messages published} as JSON on stdout, so a test can compare with the log.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.grid import grid_to_msg
from stack.runtime.node import Node

RAW_ENCODING = "application/x-bushwhack-test"


class LoadGen(Node):
    module = "loadgen"
    # what it sends must leave it: a put dropped at its own full queue (Zenoh's default for a realtime
    # node) would count as the recorder's loss (one in about five test runs lost the first blob so)
    blocks_when_congested = True


def wait_for_nodes(node: Node, names: list[str], timeout_s: float) -> bool:
    alive: set[str] = set()
    node.watch_alive(lambda name, up: alive.add(name) if up else alive.discard(name))
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        node.spin_once(0.02)
        if all(n in alive for n in names):
            return True
    return False


def make_grid(kb: float, stamp_ns: int) -> bytes:
    side = max(1, int(np.sqrt(kb * 1000 / 4)))
    rng = np.random.default_rng(0)
    layer = rng.random((side, side), dtype=np.float32)  # incompressible on purpose: the worst case
    return grid_to_msg({"speed": layer}, (0.0, 0.0), 0.4, stamp_ns=stamp_ns).SerializeToString()


def generate(
    node: Node, duration_s: float, small_rate: float, grid_rate: float, grid_kb: float, raw_rate: float
) -> dict[str, int]:
    small = node.publisher("sim/speed")
    grid = node.publisher("mapping/semantic_map")
    raw = node.raw_publisher(node.key("loadgen/blob"), RAW_ENCODING) if raw_rate > 0 else None
    return _publish(node, small, grid, raw, duration_s, small_rate, grid_rate, grid_kb, raw_rate)


def _publish(
    node: Node,
    small,
    grid,
    raw,
    duration_s: float,
    small_rate: float,
    grid_rate: float,
    grid_kb: float,
    raw_rate: float,
) -> dict[str, int]:
    grid_payload = make_grid(grid_kb, 0) if grid_rate > 0 else b""
    sent = {"small": 0, "grid": 0, "raw": 0}
    t0 = time.monotonic()
    while True:
        elapsed = min(time.monotonic() - t0, duration_s)
        for kind, rate in (("small", small_rate), ("grid", grid_rate), ("raw", raw_rate)):
            due = int(elapsed * rate) + (1 if rate > 0 else 0)
            while sent[kind] < due:
                stamp = time.time_ns()
                if kind == "small":
                    small.publish(
                        bw.SpeedSample(
                            stamp_ns=stamp, commanded_speed=1.0 + sent[kind] % 7, realized_speed=0.5 * (sent[kind] % 5)
                        ),
                        stamp,
                    )
                elif kind == "grid":
                    grid.publish_bytes(grid_payload, stamp)
                else:
                    raw.publish_bytes(f"blob {sent[kind]}".encode(), stamp)
                sent[kind] += 1
        if elapsed >= duration_s:
            break
        node.spin_once(0.001)
    return {
        k: v
        for k, v in ((small.key, sent["small"]), (grid.key, sent["grid"]), (raw.key if raw else "", sent["raw"]))
        if k and v
    }


def main(argv: Sequence[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="loadgen")
    ap.add_argument("--robot", default=None)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--small-rate", type=float, default=5000.0)
    ap.add_argument("--grid-rate", type=float, default=20.0)
    ap.add_argument("--grid-kb", type=float, default=400.0)
    ap.add_argument("--raw-rate", type=float, default=0.0)
    ap.add_argument("--wait-for", default="recorder", help="comma-separated nodes to wait for ('' = none)")
    ap.add_argument("--delay", type=float, default=1.0, help="seconds after they are alive")
    args = ap.parse_args(argv)
    node = LoadGen(robot=args.robot)
    # declare the publishers before waiting: the peers mesh (hub → direct link) during the delay, and
    # a message sent while that happens can be lost
    for topic in ("sim/speed", "mapping/semantic_map"):
        node.publisher(topic)
    if args.raw_rate > 0:
        node.raw_publisher(node.key("loadgen/blob"), RAW_ENCODING)
    names = [n for n in args.wait_for.split(",") if n]
    if names and not wait_for_nodes(node, names, 20.0):
        print(f"loadgen: {names} not alive after 20 s", file=sys.stderr)
        return 1
    end = time.monotonic() + args.delay
    while time.monotonic() < end:
        node.spin_once(0.01)
    counts = generate(node, args.duration, args.small_rate, args.grid_rate, args.grid_kb, args.raw_rate)
    end = time.monotonic() + 0.5  # let Zenoh send its last batch: a put right before close() can be lost
    while time.monotonic() < end:
        node.spin_once(0.01)
    print(json.dumps(counts), flush=True)
    node.close()
    return 0


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    os._exit(code)
