"""The `bushwhack` command: one subcommand per user task.

PYTHON_ARGCOMPLETE_OK (shell completion: `eval "$(register-python-argcomplete bushwhack)"`)

Subcommands live next to the code they drive and are imported only when used, so `bushwhack nodes`
does not pay for torch or pybullet. Each entry names `module:function`, where the function adds the
subcommand's parser to argparse subparsers and sets `func` (args → exit code).
"""

from __future__ import annotations

import argparse
import difflib
import importlib
import importlib.metadata
import os
import sys
from collections.abc import Sequence

COMMANDS: dict[str, tuple[str, str]] = {
    "nodes": ("stack.runtime.cli:add_nodes", "list alive nodes with state and message rates"),
    "topics": ("stack.runtime.cli:add_topics", "list live topics with type, rate and lost messages"),
    "echo": ("stack.runtime.cli:add_echo", "print decoded messages of a topic"),
    "hz": ("stack.runtime.cli:add_hz", "measure the rate of a topic"),
    "param": ("stack.runtime.cli:add_param", "list/get/set/dump a running node's parameters"),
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


# ROS habits: `bushwhack topic list` is `bushwhack topics`, and so on (the first two words are rewritten).
ALIASES: dict[tuple[str, str], list[str]] = {
    ("topic", "list"): ["topics"],
    ("topic", "echo"): ["echo"],
    ("topic", "hz"): ["hz"],
    ("node", "list"): ["nodes"],
    ("bag", "record"): ["record"],
    ("bag", "play"): ["replay"],
    ("bag", "info"): ["log", "info"],
}


def version() -> str:
    try:
        return importlib.metadata.version("bushwhack")
    except importlib.metadata.PackageNotFoundError:  # running from a tree that was not installed
        return "unknown"


def _usage() -> str:
    width = max(map(len, COMMANDS))
    lines = ["usage: bushwhack <command> [options]", "", "commands:"]
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    lines += ["", "ROS-style aliases: " + ", ".join(f"{' '.join(k)} = {' '.join(v)}" for k, v in ALIASES.items())]
    lines += ["Run 'bushwhack <command> --help' for a command's options; 'bushwhack --version' for the version."]
    return "\n".join(lines)


def build_parser(command: str) -> argparse.ArgumentParser:
    target, _ = COMMANDS[command]
    module_name, _, func_name = target.partition(":")
    parser = argparse.ArgumentParser(prog="bushwhack")
    subparsers = parser.add_subparsers(dest="command", required=True)
    getattr(importlib.import_module(module_name), func_name)(subparsers)
    return parser


def full_parser() -> argparse.ArgumentParser:
    """Every command's parser under one (for shell completion and the generated CLI reference)."""
    parser = argparse.ArgumentParser(prog="bushwhack")
    parser.add_argument("--version", action="version", version=f"bushwhack {version()}")
    subparsers = parser.add_subparsers(dest="command", required=True)
    for target, _ in COMMANDS.values():
        module_name, _, func_name = target.partition(":")
        try:
            getattr(importlib.import_module(module_name), func_name)(subparsers)
        except ModuleNotFoundError:  # a command whose optional dependency is missing is left out
            continue
    return parser


def _complete() -> None:
    """Shell completion through argcomplete, when the shell asks (it sets _ARGCOMPLETE); exits then."""
    if "_ARGCOMPLETE" not in os.environ:
        return
    try:
        import argcomplete
    except ModuleNotFoundError:
        return
    argcomplete.autocomplete(full_parser())


def _unknown(command: str) -> str:
    names = [*COMMANDS, *{k[0] for k in ALIASES}]
    close = difflib.get_close_matches(command, names, n=3, cutoff=0.5)
    hint = f" (did you mean {' or '.join(repr(c) for c in close)}?)" if close else ""
    return f"bushwhack: unknown command '{command}'{hint}; 'bushwhack --help' lists the commands"


def main(argv: Sequence[str] | None = None) -> int:
    if argv is None:
        _complete()
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help", "help"):
        print(_usage())
        return 0
    if argv[0] in ("--version", "-V", "version"):
        print(f"bushwhack {version()}")
        return 0
    if len(argv) >= 2 and (argv[0], argv[1]) in ALIASES:
        argv = ALIASES[(argv[0], argv[1])] + argv[2:]
    elif argv[0] in {k[0] for k in ALIASES} and argv[0] not in COMMANDS:
        subs = sorted(k[1] for k in ALIASES if k[0] == argv[0])
        got = f" '{argv[1]}'" if len(argv) > 1 else ""
        print(f"bushwhack {argv[0]}: unknown subcommand{got}; known: {', '.join(subs)}", file=sys.stderr)
        return 2
    if argv[0] not in COMMANDS:
        print(_unknown(argv[0]), file=sys.stderr)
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
