"""`bushwhack bench runtime`: one-way publish→handler latency and maximum rate, Node API beside raw
zenoh-python, in one run, sender and receiver in separate processes on loopback."""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--count", type=int, default=2000, help="messages per latency run (64 B)")
    p.add_argument("--large-count", type=int, default=300, help="messages per latency run (400 KB)")
    p.add_argument("--rate-count", type=int, default=20000, help="messages in the max-rate run")
    p.add_argument("--interval", type=float, default=0.001, help="seconds between latency messages")
    p.add_argument("--rounds", type=int, default=3, help="alternating raw/node rounds (medians over all)")
    p.add_argument("--json", action="store_true")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _run_pair(mode: str, count: int, size: int, interval: float, robot: str) -> dict:
    env = {**os.environ, "BW_ZENOH_HUB": f"tcp/127.0.0.1:{_free_port()}"}
    peer = [sys.executable, "-m", "stack.runtime.bench_peer"]
    recv = subprocess.Popen(
        [*peer, "recv", "--mode", mode, "--robot", robot, "--count", str(count), "--timeout", "60"],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert recv.stdout is not None
    if recv.stdout.readline().strip() != "ready":
        raise RuntimeError("bench receiver did not start")
    sender = subprocess.run(
        [
            *peer,
            "send",
            "--mode",
            mode,
            "--robot",
            robot,
            "--count",
            str(count),
            "--size",
            str(size),
            "--interval",
            str(interval),
        ],
        env=env,
        capture_output=True,
        text=True,
    )
    if sender.returncode != 0:
        raise RuntimeError(f"bench sender failed: {sender.stderr[-500:]}")
    out, _ = recv.communicate(timeout=90)
    return json.loads(out.strip().splitlines()[-1])


def _lat(results: list[dict]) -> dict:
    lat = np.concatenate([np.asarray(r["latencies_ns"][10:], dtype=np.float64) for r in results]) / 1e3
    received = sum(r["received"] for r in results)
    return {"p50_us": float(np.percentile(lat, 50)), "p99_us": float(np.percentile(lat, 99)), "received": received}


def run(args: argparse.Namespace) -> int:
    cases = [("64 B", 64, args.count, args.interval), ("400 KB", 400_000, args.large_count, max(args.interval, 0.01))]
    table: dict[str, dict] = {}
    for label, size, count, interval in cases:
        per_mode: dict[str, list[dict]] = {"raw": [], "node": []}
        for r in range(args.rounds):
            for mode in ("raw", "node") if r % 2 == 0 else ("node", "raw"):
                print(
                    f"\rbench runtime: {label} latency, {mode}, round {r + 1}/{args.rounds}   ",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
                per_mode[mode].append(_run_pair(mode, count, size, interval, f"bench{os.getpid()}"))
        table[label] = {mode: _lat(res) for mode, res in per_mode.items()}
        table[label]["ratio_p50"] = table[label]["node"]["p50_us"] / table[label]["raw"]["p50_us"]
    rate: dict[str, float] = {}
    for mode in ("raw", "node"):
        print(f"\rbench runtime: max rate, {mode}                 ", end="", file=sys.stderr, flush=True)
        res = _run_pair(mode, args.rate_count, 64, 0.0, f"bench{os.getpid()}")
        rate[mode] = res["rate_hz"]
        rate[f"{mode}_received"] = res["received"]
    print("\r" + " " * 60 + "\r", end="", file=sys.stderr)
    result = {
        "latency": table,
        "max_rate_64B": rate,
        "rounds": args.rounds,
        "messages": {"64 B": args.count, "400 KB": args.large_count, "rate": args.rate_count},
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(
        "one-way publish -> handler latency (separate processes, loopback), medians over "
        f"{args.rounds} alternating rounds"
    )
    print(
        f"{'size':<8} {'raw p50 us':>11} {'raw p99 us':>11} {'node p50 us':>12} {'node p99 us':>12} "
        f"{'node/raw p50':>13}"
    )
    for label, row in table.items():
        print(
            f"{label:<8} {row['raw']['p50_us']:>11.1f} {row['raw']['p99_us']:>11.1f} {row['node']['p50_us']:>12.1f} "
            f"{row['node']['p99_us']:>12.1f} {row['ratio_p50']:>13.2f}"
        )
    print(
        f"max rate, 64 B, {args.rate_count} msgs: raw {rate['raw']:.0f} msg/s "
        f"(received {rate['raw_received']}), node {rate['node']:.0f} msg/s (received {rate['node_received']})"
    )
    return 0
