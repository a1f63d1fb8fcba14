"""The `bushwhack` command: one subcommand per user task.

Subcommands live next to the code they drive and are imported only when used, so `bushwhack nodes`
does not pay for torch or pybullet. Each entry names `module:function`, where the function adds the
subcommand's parser to argparse subparsers and sets `func` (args → exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

COMMANDS: dict[str, tuple[str, str]] = {
    "nodes": ("stack.runtime.cli:add_nodes", "list alive nodes with state and message rates"),
    "topics": ("stack.runtime.cli:add_topics", "list live topics with type, rate and lost messages"),
    "echo": ("stack.runtime.cli:add_echo", "print decoded messages of a topic"),
    "param": ("stack.runtime.cli:add_param", "list/get/set a running node's parameters"),
    "bench": ("stack.experiments.bench:add_bench", "performance benchmarks (runtime, mapping, speedmap, ...)"),
    "launch": ("stack.launcher.cli:add_launch", "start the stack from a launch file"),
    "status": ("stack.launcher.cli:add_status", "status of a running launch"),
    "swap": ("stack.launcher.cli:add_swap", "replace a running module make-before-break"),
    "stop": ("stack.launcher.cli:add_stop", "stop one module of a running launch"),
    "start": ("stack.launcher.cli:add_start", "start one module of a running launch"),
    "record": ("stack.record.cli:add_record", "record topics to an MCAP file"),
    "replay": ("stack.record.cli:add_replay", "replay an MCAP log through the stack"),
    "log": ("stack.record.cli:add_log", "inspect, plot and recover MCAP logs"),
    "train": ("stack.speedmap.cli:add_train_parser", "train the speed model from MCAP logs or ROS bags"),
    "model": ("stack.speedmap.cli:add_model_parser", "show a speed model file"),
    "goal": ("stack.control.cli:add_goal", "send a navigation goal"),
    "world": ("sim.world_cli:add_world", "generate test worlds, show what a world contains, measure the physics"),
    "experiment": ("stack.experiments.cli:add_experiment", "paper experiments (gridworld, nav)"),
    "demo": ("stack.experiments.demo:add_demo", "collect, train, navigate, report: the whole story"),
    "view": ("stack.foxglove.bridge:add_view", "serve the live stack to Foxglove"),
    "security": ("stack.security.cli:add_security", "identities, certificates, access-control policy, check"),
}


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: bushwhack <command> [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "Run 'bushwhack <command> --help' for a command's options."]
    return "\n".join(lines)


def build_parser(command: str) -> argparse.ArgumentParser:
    target, _ = COMMANDS[command]
    module_name, _, func_name = target.partition(":")
    parser = argparse.ArgumentParser(prog="bushwhack")
    subparsers = parser.add_subparsers(dest="command", required=True)
    getattr(importlib.import_module(module_name), func_name)(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] not in COMMANDS:
        print(f"bushwhack: unknown command '{argv[0]}'\n\n{_usage()}", file=sys.stderr)
        return 2
    try:
        parser = build_parser(argv[0])
    except ModuleNotFoundError as e:
        print(f"bushwhack {argv[0]}: not available in this build ({e})", file=sys.stderr)
        return 2
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
