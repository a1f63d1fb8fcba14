"""Processes for `bushwhack bench runtime`: a sender and a receiver, through the Node API or raw
zenoh-python, so the two are measured the same way in one run.

The send time (CLOCK_MONOTONIC, shared by all processes on the machine) rides in the message: in the
stamp field of the payload, which both modes carry identically (a serialized SpeedDistributionMap
whose `pmf` bytes pad it to the requested size).
"""

from __future__ import annotations

import argparse
import json
import sys
import threading
import time

import zenoh

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.runtime.node import Node
from stack.runtime.session import load_settings, open_session

TOPIC = "speedmap/speed_distribution"


class _BenchNode(Node):
    module = "speedmap"


def _payload(size: int, stamp: int) -> bytes:
    return bw.SpeedDistributionMap(stamp_ns=stamp, pmf=b"\0" * max(0, size - 16)).SerializeToString()


def receive(mode: str, robot: str, count: int, timeout_s: float) -> dict:
    latencies: list[int] = []
    done = threading.Event()
    first_last = [0, 0]

    def record(stamp: int) -> None:
        now = time.monotonic_ns()
        if not latencies:
            first_last[0] = now
        latencies.append(now - stamp)
        first_last[1] = now
        if len(latencies) >= count:
            done.set()

    if mode == "raw":
        session = open_session(load_settings())
        key = f"bw/{robot}/{TOPIC}"

        def on_sample(sample: zenoh.Sample) -> None:
            msg = bw.SpeedDistributionMap()
            msg.ParseFromString(sample.payload.to_bytes())
            record(msg.stamp_ns)

        sub = session.declare_subscriber(key, on_sample)
        print("ready", flush=True)
        done.wait(timeout_s)
        sub.undeclare()
        session.close()
    else:
        node = _BenchNode("bench_recv", robot=robot)
        node.subscribe(TOPIC, lambda m, _info: record(m.stamp_ns), queue="fifo", depth=1_000_000)
        print("ready", flush=True)
        end = time.monotonic() + timeout_s
        while not done.is_set() and time.monotonic() < end:
            node.spin_once(0.05)
        node.close()
    span = (first_last[1] - first_last[0]) * 1e-9
    return {
        "received": len(latencies),
        "latencies_ns": latencies,
        "rate_hz": (len(latencies) - 1) / span if span > 0 and len(latencies) > 1 else 0.0,
    }


def send(mode: str, robot: str, count: int, size: int, interval_s: float) -> None:
    if mode == "raw":
        session = open_session(load_settings())
        pub = session.declare_publisher(
            f"bw/{robot}/{TOPIC}", encoding=zenoh.Encoding(encoding_for("bushwhack.SpeedDistributionMap"))
        )
        put = pub.put
        time.sleep(0.5)
        for _ in range(count):
            put(_payload(size, time.monotonic_ns()))
            if interval_s:
                time.sleep(interval_s)
        time.sleep(0.5)
        session.close()
    else:
        node = _BenchNode("bench_send", robot=robot)
        typed_pub = node.publisher(TOPIC)
        time.sleep(0.5)
        padding = b"\0" * max(0, size - 16)
        for _ in range(count):
            typed_pub.publish(bw.SpeedDistributionMap(stamp_ns=time.monotonic_ns(), pmf=padding))
            if interval_s:
                time.sleep(interval_s)
        time.sleep(0.5)
        node.close()


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("role", choices=["send", "recv"])
    ap.add_argument("--mode", choices=["raw", "node"], required=True)
    ap.add_argument("--robot", required=True)
    ap.add_argument("--count", type=int, required=True)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--interval", type=float, default=0.0)
    ap.add_argument("--timeout", type=float, default=60.0)
    a = ap.parse_args()
    if a.role == "recv":
        print(json.dumps(receive(a.mode, a.robot, a.count, a.timeout)), flush=True)
    else:
        send(a.mode, a.robot, a.count, a.size, a.interval)
    return 0


if __name__ == "__main__":
    sys.exit(main())
