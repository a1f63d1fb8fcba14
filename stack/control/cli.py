"""`bushwhack goal X Y [X Y ...]`: send goals to the running mission module."""

from __future__ import annotations

import argparse
import json
import sys

from stack.runtime.client import GraphClient, ServiceError


def add_goal(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("goal", help="send navigation goals (world frame, m) to the mission module")
    p.add_argument("coords", nargs="+", type=float, help="X Y [X Y ...]")
    p.add_argument("--robot", default="warthog")
    p.add_argument("--zenoh", help="zenoh config file")
    p.add_argument("--node", default="mission", help="mission node id (default mission)")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=cmd_goal)


def cmd_goal(args: argparse.Namespace) -> int:
    if len(args.coords) % 2:
        print("bushwhack goal: give X Y pairs", file=sys.stderr)
        return 2
    goals = [[args.coords[i], args.coords[i + 1]] for i in range(0, len(args.coords), 2)]
    with GraphClient(args.robot, args.zenoh) as c:
        try:
            reply = c.call(args.node, "goal", {"goals": goals})
        except ServiceError as e:
            print(f"bushwhack goal: {e}", file=sys.stderr)
            return 1
    print(
        json.dumps(reply)
        if args.json
        else (f"goals set: {reply['goals']}" if reply.get("ok") else f"refused: {reply.get('error')}")
    )
    return 0 if reply.get("ok") else 1
