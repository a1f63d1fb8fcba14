"""`bushwhack bench record`: the recorder under load, counted from the file it wrote.

A load generator in its own process publishes small messages (bushwhack.SpeedSample, default
5000 msg/s) and large grids (foxglove.Grid, default 20 Hz × 400 KB) for `--duration` seconds; the
recorder runs as its own process (`python -m stack.record.recorder`). Afterwards the MCAP file is
read back: messages per key are compared with what the generator says it sent, and sequence
numbers give the lost count. The recorder's CPU share comes from /proc/<pid>/stat.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

from stack.record.loginfo import summarise


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--duration", type=float, default=30.0, help="seconds of load (default 30)")
    p.add_argument("--small-rate", type=float, default=5000.0, help="small messages per second (default 5000)")
    p.add_argument("--grid-rate", type=float, default=20.0, help="grids per second (default 20)")
    p.add_argument("--grid-kb", type=float, default=400.0, help="grid payload size in KB (default 400)")
    p.add_argument("--output", help="MCAP file to write (default: a temporary file, deleted)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="recorder parameter")
    p.add_argument("--json", action="store_true", help="print JSON")


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")  # utime + stime


def run(args: argparse.Namespace) -> int:
    robot = "bench" + uuid.uuid4().hex[:6]
    tmp = None if args.output else tempfile.TemporaryDirectory(prefix="bw-bench-record-")
    out = Path(args.output) if tmp is None else Path(tmp.name) / "bench.mcap"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    rec_cmd = [sys.executable, "-m", "stack.record.recorder", "--robot", robot, "--set", f"output={out}"]
    for s in args.set:
        rec_cmd += ["--set", s]
    recorder = subprocess.Popen(rec_cmd, env=env, stderr=subprocess.PIPE, text=True)
    try:
        gen = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "stack.experiments.loadgen",
                "--robot",
                robot,
                "--duration",
                str(args.duration),
                "--small-rate",
                str(args.small_rate),
                "--grid-rate",
                str(args.grid_rate),
                "--grid-kb",
                str(args.grid_kb),
                "--wait-for",
                "recorder",
                "--delay",
                "1.0",
            ],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
        )
        cpu0, t0 = _cpu_seconds(recorder.pid), time.monotonic()
        stdout, _ = gen.communicate(timeout=args.duration + 60)
        cpu1, t1 = _cpu_seconds(recorder.pid), time.monotonic()
        if gen.returncode != 0:
            print("bench record: the load generator failed", file=sys.stderr)
            return 1
        sent: dict[str, int] = json.loads(stdout.strip().splitlines()[-1])
        time.sleep(0.5)
        recorder.send_signal(signal.SIGINT)
        _, err = recorder.communicate(timeout=60)
        if recorder.returncode != 0:
            print(f"bench record: recorder failed (exit {recorder.returncode}):\n{err}", file=sys.stderr)
            return 1
        info = summarise(out)
    finally:
        if recorder.poll() is None:
            recorder.kill()
    by_key = {t["topic"]: t for t in info["topics"]}
    rows = []
    for key, n in sent.items():
        t = by_key.get(key, {"count": 0, "lost": 0, "bytes": 0})
        rows.append(
            {
                "key": key,
                "sent": n,
                "recorded": t["count"],
                "lost_by_seq": t["lost"],
                "missing": n - t["count"],
                "mb": t["bytes"] / 1e6,
            }
        )
    window = t1 - t0
    msgs = sum(r["recorded"] for r in rows)
    result = {
        "duration_s": args.duration,
        "load_window_s": window,
        "messages": msgs,
        "msgs_per_s": msgs / args.duration,
        "mb_per_s": sum(r["mb"] for r in rows) / args.duration,
        "file_mb": info["size_bytes"] / 1e6,
        "recorder_cpu_s": cpu1 - cpu0,
        "recorder_cpu_share": (cpu1 - cpu0) / window,
        "cpus": os.cpu_count(),
        "lost": sum(r["lost_by_seq"] for r in rows),
        "missing": sum(r["missing"] for r in rows),
        "topics": rows,
    }
    if tmp is not None:
        tmp.cleanup()
    if args.json:
        print(json.dumps(result, indent=2))
    else:
        print(
            f"recorder under load: {args.duration:.0f} s, {args.small_rate:.0f} msg/s small + "
            f"{args.grid_rate:.0f} Hz × {args.grid_kb:.0f} KB grids"
        )
        print(f"{'key':<36} {'sent':>8} {'recorded':>9} {'lost(seq)':>9} {'MB':>8}")
        for r in rows:
            print(f"{r['key']:<36} {r['sent']:>8} {r['recorded']:>9} {r['lost_by_seq']:>9} {r['mb']:>8.1f}")
        print(
            f"throughput: {result['msgs_per_s']:.0f} msg/s, {result['mb_per_s']:.1f} MB/s "
            f"(file {result['file_mb']:.1f} MB zstd)"
        )
        print(
            f"recorder CPU: {result['recorder_cpu_s']:.1f} s over {window:.1f} s = "
            f"{100 * result['recorder_cpu_share']:.0f}% of one core ({result['cpus']} cores)"
        )
        print(f"lost: {result['lost']} by sequence numbers, {result['missing']} missing vs sent")
    return 0 if result["lost"] == 0 and result["missing"] == 0 else 1
