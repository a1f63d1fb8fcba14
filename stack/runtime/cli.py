"""`bushwhack nodes|topics|echo|param`: look at and poke a running stack."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import yaml

from stack.runtime.client import GraphClient, ServiceError, message_to_dict


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default="warthog", help="robot namespace (default warthog)")
    p.add_argument("--zenoh", help="zenoh config file")
    p.add_argument("--json", action="store_true", help="print JSON")


def add_nodes(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("nodes", help="alive nodes")
    _common(p)
    p.set_defaults(func=cmd_nodes)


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
                "state": st.state if st else "?",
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
    p.add_argument("topic", help="topic path (e.g. control/wheel_cmd) or a full key expression")
    p.add_argument("-n", "--count", type=int, help="stop after N messages")
    p.add_argument("--timeout", type=float, help="stop after this many seconds")
    p.set_defaults(func=cmd_echo)


def cmd_echo(args: argparse.Namespace) -> int:
    with GraphClient(args.robot, args.zenoh) as c:
        for key, header, msg in c.echo(args.topic, args.count, args.timeout):
            body = message_to_dict(msg)
            if args.json:
                print(
                    json.dumps(
                        {
                            "key": key,
                            "stamp_ns": header.stamp_ns if header else None,
                            "seq": header.seq if header else None,
                            "msg": body,
                        }
                    ),
                    flush=True,
                )
            else:
                stamp = f" stamp={header.stamp_ns} seq={header.seq}" if header else ""
                print(f"--- {key}{stamp}\n{yaml.safe_dump(body, sort_keys=False).rstrip()}", flush=True)
    return 0


def add_param(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("param", help="list/get/set parameters of a running node")
    _common(p)
    p.add_argument("op", choices=["list", "get", "set"])
    p.add_argument("node")
    p.add_argument("name", nargs="?")
    p.add_argument("value", nargs="?", help="YAML value, e.g. 0.5, true, '[1, 2]'")
    p.set_defaults(func=cmd_param)


def cmd_param(args: argparse.Namespace) -> int:
    if args.op in ("get", "set") and not args.name:
        print(f"bushwhack param {args.op}: NAME is required", file=sys.stderr)
        return 2
    if args.op == "set" and args.value is None:
        print("bushwhack param set: VALUE is required", file=sys.stderr)
        return 2
    with GraphClient(args.robot, args.zenoh) as c:
        try:
            if args.op == "list":
                reply = c.param_list(args.node)
            elif args.op == "get":
                reply = c.param_get(args.node, args.name)
            else:
                reply = c.param_set(args.node, args.name, yaml.safe_load(args.value))
        except ServiceError as e:
            print(f"bushwhack param: {e}", file=sys.stderr)
            return 1
    if args.json:
        print(json.dumps(reply, indent=2))
    elif not reply.get("ok"):
        print(f"{args.node}: {reply.get('error')}", file=sys.stderr)
    elif args.op == "list":
        for k, v in reply["params"].items():
            print(f"{k}: {json.dumps(v)}")
    else:
        print(f"{args.name}: {json.dumps(reply.get('value'))}")
    return 0 if reply.get("ok") else 1
