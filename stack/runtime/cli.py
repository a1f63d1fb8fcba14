"""`bushwhack nodes|topics|echo|hz|param`: look at and poke a running stack."""

from __future__ import annotations

import argparse
import difflib
import json
import sys
import time
from typing import Any

import numpy as np
import yaml

from stack.msgs.catalog import CATALOG
from stack.runtime.client import GraphClient, ServiceError, message_to_dict


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="warthog", help="robot namespace (default warthog)")
    p.add_argument("--zenoh", help="zenoh config file")
    p.add_argument("--json", action="store_true", help="print JSON")


def add_nodes(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("nodes", help="alive nodes")
    _common(p)
    p.set_defaults(func=cmd_nodes)


def _state_word(state: str) -> str:
    """A node reports its lifecycle `running`; `bushwhack status` (the launcher) calls that `alive`: one word."""
    return "alive" if state == "running" else state


def cmd_nodes(args: argparse.Namespace) -> int:
    with GraphClient(args.robot, args.zenoh) as c:
        alive, statuses = c.alive_with_status()  # waits for every alive token's status
        lockstep = set(c.lockstep_participants())
    rows: list[dict[str, Any]] = []
    for name in alive:
        st = statuses.get(name)
        rows.append(
            {
                "node": name,
                "module": st.module if st else "",
                "state": _state_word(st.state) if st else "?",
                "pid": st.pid if st else 0,
                "lockstep": name in lockstep,
                "uptime_s": round(st.uptime_s, 1) if st else None,
                "topics": {
                    t.topic: {
                        "rate_hz": round(t.rate_hz, 2),
                        "dropped": t.dropped,
                        "decode_errors": t.decode_errors,
                        "publisher": t.publisher,
                    }
                    for t in (st.topics if st else [])
                },
            }
        )
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    if not rows:
        print(f"no nodes alive in namespace '{args.robot}'")
        return 0
    print(f"{'node':<16} {'module':<10} {'state':<9} {'pid':>7} {'lockstep':>8}  rates (Hz)")
    for r in rows:
        rates = ", ".join(
            f"{k}:{v['rate_hz']:.1f}"
            for k, v in r["topics"].items()
            if v["publisher"] and not k.endswith(("/status", "/log"))
        )
        print(f"{r['node']:<16} {r['module']:<10} {r['state']:<9} {r['pid']:>7} {str(r['lockstep']):>8}  {rates}")
    return 0


def add_topics(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("topics", help="live topics")
    _common(p)
    p.add_argument("--duration", type=float, default=2.0, help="seconds to listen (default 2)")
    p.set_defaults(func=cmd_topics)


def cmd_topics(args: argparse.Namespace) -> int:
    with GraphClient(args.robot, args.zenoh) as c:
        rows = c.topics(args.duration)
    if args.json:
        print(json.dumps(rows, indent=2))
        return 0
    if not rows:
        print(f"no messages heard in namespace '{args.robot}' within {args.duration:.1f} s")
        return 0
    print(f"{'topic':<28} {'type':<34} {'rate Hz':>8} {'kB/s':>9} {'lost':>6}")
    for r in rows:
        print(f"{r['topic']:<28} {r['type']:<34} {r['rate_hz']:>8.1f} {r['bytes_per_s'] / 1e3:>9.1f} {r['lost']:>6}")
    return 0


def add_echo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("echo", help="print decoded messages")
    _common(p)
    p.add_argument(
        "topic", help="topic path (control/wheel_cmd), a ROS-style name (/warthog/control/wheel_cmd) or a full key"
    )
    p.add_argument("-n", "--count", type=int, help="stop after N messages")
    p.add_argument("--timeout", type=float, help="stop after this many seconds (exit 1 if nothing arrived)")
    p.set_defaults(func=cmd_echo)


def _heard_topics(heard: set[str], robot: str) -> list[str]:
    prefix = f"bw/{robot}/"
    return sorted({k[len(prefix) :] for k in heard if k.startswith(prefix)})


def _waiting_note(topic: str, key: str, heard: set[str], robot: str) -> str:
    """What echo waited for, what it heard instead, and the nearest name."""
    topics = _heard_topics(set(heard), robot)
    candidates = topics or sorted(CATALOG)
    close = difflib.get_close_matches(
        key[len(f"bw/{robot}/") :] if key.startswith(f"bw/{robot}/") else topic, candidates, n=1, cutoff=0.6
    )
    seen = ", ".join(topics[:12]) + (f", ... ({len(topics)} in all)" if len(topics) > 12 else "")
    note = f"waiting for {key}: no message yet; "
    note += f"heard in namespace '{robot}': {seen}" if topics else f"nothing heard in namespace '{robot}' at all"
    if close and close[0] != topic:
        note += f" (did you mean {close[0]}?)"
    return note


def cmd_echo(args: argparse.Namespace) -> int:
    heard: set[str] = set()
    received = 0
    with GraphClient(args.robot, args.zenoh) as c:
        key = c.topic_key(args.topic)

        def on_idle() -> None:
            if args.timeout is None:  # a wait without end: say once what it waits for
                print(f"echo: {_waiting_note(args.topic, key, heard, args.robot)}", file=sys.stderr, flush=True)

        try:
            for key_, header, msg in c.echo(args.topic, args.count, args.timeout, heard=heard, on_idle=on_idle):
                received += 1
                body = message_to_dict(msg)
                if args.json:
                    print(
                        json.dumps(
                            {
                                "key": key_,
                                "stamp_ns": header.stamp_ns if header else None,
                                "seq": header.seq if header else None,
                                "msg": body,
                            }
                        ),
                        flush=True,
                    )
                else:
                    stamp = f" stamp={header.stamp_ns} seq={header.seq}" if header else ""
                    print(f"--- {key_}{stamp}\n{yaml.safe_dump(body, sort_keys=False).rstrip()}", flush=True)
        except ValueError as e:
            print(f"bushwhack echo: {e}", file=sys.stderr)
            return 2
    if received == 0:
        note = _waiting_note(args.topic, key, heard, args.robot).replace("no message yet", "nothing received")
        print(f"bushwhack echo: {note} within {args.timeout:.1f} s", file=sys.stderr)
        return 1
    return 0


def add_param(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("param", help="list/get/set/dump parameters of a running node")
    _common(p)
    p.add_argument("op", choices=["list", "get", "set", "dump"], help="dump: all parameters as a YAML parameter file")
    p.add_argument("node")
    p.add_argument("name", nargs="?")
    p.add_argument("value", nargs="?", help="YAML value, e.g. 0.5, true, '[1, 2]'")
    p.set_defaults(func=cmd_param)


def _no_such_node(c: GraphClient, node: str, robot: str) -> str:
    """For a node that did not answer: the nodes that are alive, and the nearest name."""
    alive = c.alive(1.0)
    if not alive:
        return f"no nodes alive in namespace '{robot}'"
    close = difflib.get_close_matches(node, alive, n=1, cutoff=0.5)
    hint = f"; did you mean '{close[0]}'?" if close and close[0] != node else ""
    return f"alive in namespace '{robot}': {', '.join(alive)}{hint}"


def cmd_param(args: argparse.Namespace) -> int:
    if args.op in ("get", "set") and not args.name:
        print(f"bushwhack param {args.op}: NAME is required", file=sys.stderr)
        return 2
    if args.op == "set" and args.value is None:
        print("bushwhack param set: VALUE is required", file=sys.stderr)
        return 2
    with GraphClient(args.robot, args.zenoh) as c:
        try:
            if args.op in ("list", "dump"):
                reply = c.param_list(args.node)
            elif args.op == "get":
                reply = c.param_get(args.node, args.name)
            else:
                reply = c.param_set(args.node, args.name, yaml.safe_load(args.value))
        except ServiceError as e:
            print(f"bushwhack param: {e}; {_no_such_node(c, args.node, args.robot)}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(reply, indent=2))
    elif not reply.get("ok"):
        print(f"{args.node}: {reply.get('error')}", file=sys.stderr)
    elif args.op == "dump":
        print(f"# parameters of node '{args.node}' in namespace '{args.robot}' (a --params file)")
        print(yaml.safe_dump(reply["params"], sort_keys=False).rstrip())
    elif args.op == "list":
        for k, v in reply["params"].items():
            print(f"{k}: {json.dumps(v)}")
    else:
        print(f"{args.name}: {json.dumps(reply.get('value'))}")
    return 0 if reply.get("ok") else 1


def add_hz(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("hz", help="measure the rate of a topic")
    _common(p)
    p.add_argument("topic", help="topic path (sim/imu), a ROS-style name or a full key")
    p.add_argument("--duration", type=float, default=5.0, help="seconds to listen (default 5)")
    p.set_defaults(func=cmd_hz)


def cmd_hz(args: argparse.Namespace) -> int:
    """The rate over the listening window, from the messages' own stamps (sim time in a lockstep run) and
    from their arrival here, with the spread of the intervals."""
    stamps: list[int] = []
    arrivals: list[float] = []
    heard: set[str] = set()
    with GraphClient(args.robot, args.zenoh) as c:
        key = c.topic_key(args.topic)
        try:
            for _, header, _msg in c.echo(args.topic, None, args.duration, heard=heard):
                arrivals.append(time.monotonic())
                if header is not None:
                    stamps.append(header.stamp_ns)
        except ValueError as e:
            print(f"bushwhack hz: {e}", file=sys.stderr)
            return 2
    if len(arrivals) < 2:
        note = _waiting_note(args.topic, key, heard, args.robot).replace(
            "no message yet", f"{len(arrivals)} message(s)"
        )
        print(f"bushwhack hz: {note} within {args.duration:.1f} s", file=sys.stderr)
        return 1
    result: dict[str, Any] = {"key": key, "messages": len(arrivals), "receipt": _rate(np.diff(arrivals))}
    if len(stamps) >= 2:
        result["stamps"] = _rate(np.diff(np.asarray(stamps, dtype=np.int64)) / 1e9)
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{key}: {len(arrivals)} messages in {args.duration:.1f} s")
    for what in ("stamps", "receipt"):
        r = result.get(what)
        if r:
            print(
                f"  {what:<8} {r['rate_hz']:8.2f} Hz   interval min {r['min_s'] * 1e3:.1f} ms, "
                f"max {r['max_s'] * 1e3:.1f} ms, std {r['std_s'] * 1e3:.1f} ms"
            )
    return 0


def _rate(intervals: Any) -> dict[str, float]:
    intervals = np.asarray(intervals, dtype=float)
    mean = float(intervals.mean())
    return {
        "rate_hz": 1.0 / mean if mean > 0 else float("inf"),
        "min_s": float(intervals.min()),
        "max_s": float(intervals.max()),
        "std_s": float(intervals.std()),
    }
