"""Entry point shared by every node process: `python -m <module> [--name N] [--params FILE] ...`.

The launcher passes the robot namespace, zenoh config, time mode and lockstep settings through the
environment (BW_ROBOT, BW_ZENOH_CONFIG, BW_TIME, BW_LOCKSTEP, BW_AFTER, BW_NODE), so a module also
runs by hand with the same flags. BW_PROFILE=DIR profiles each node's worker thread with cProfile
into DIR/<robot>.<node>.prof (how `bushwhack bench stack` figures were traced).
"""

from __future__ import annotations

import argparse
import logging
import os
import sys
from collections.abc import Sequence
from typing import Any

from stack.config import ConfigError, parse_override
from stack.runtime.node import Node, install_signal_handlers
from stack.runtime.unique import DuplicateNode


def node_arg_parser(prog: str) -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog=prog)
    ap.add_argument("--name", help="node id (default: the module's role name)")
    ap.add_argument("--robot", help="robot namespace (default $BW_ROBOT or 'warthog')")
    ap.add_argument("--params", help="parameter file (YAML; relative paths also tried under configs/)")
    ap.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="parameter override")
    ap.add_argument("--zenoh", help="zenoh config file (default configs/zenoh/default.yaml)")
    ap.add_argument("--lockstep", action="store_true", default=None, help="take part in lockstep")
    ap.add_argument("--after", default=None, help="comma-separated nodes whose tick ack comes first")
    ap.add_argument("--time", choices=["wall", "sim"], help="time source")
    return ap


def node_main(node_cls: type[Node], argv: Sequence[str] | None = None, **extra: Any) -> int:
    """Parse the common flags, build the node, run it until SIGINT/SIGTERM, close cleanly."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s", stream=sys.stderr)
    args = node_arg_parser(node_cls.module).parse_args(argv)
    label = args.name or os.environ.get("BW_NODE") or node_cls.module  # the id the user knows it by
    try:
        overrides = dict(parse_override(s) for s in args.set)
        node = node_cls(
            args.name,
            robot=args.robot,
            params_file=args.params,
            overrides=overrides,
            zenoh_config=args.zenoh,
            lockstep=args.lockstep,
            after=None if args.after is None else [a for a in args.after.split(",") if a],
            time_source=args.time,
            **extra,
        )
    except ConfigError as e:
        print(f"{label}: configuration error: {e}", file=sys.stderr)
        return 2
    except DuplicateNode as e:
        print(f"{label}: {e}", file=sys.stderr)
        return 2
    install_signal_handlers(node)
    logging.getLogger().addHandler(node.log.handlers[0])  # library logs reach the log topic too
    profile_dir = os.environ.get("BW_PROFILE")  # a folder: profile the worker (cProfile), one file per node
    profiler = None
    if profile_dir:
        import cProfile

        profiler = cProfile.Profile()
        profiler.enable()
    try:
        node.run()
    finally:
        node.close()
        if profiler is not None:
            profiler.disable()
            assert profile_dir is not None  # profiling only with BW_PROFILE set
            os.makedirs(profile_dir, exist_ok=True)
            profiler.dump_stats(os.path.join(profile_dir, f"{node.robot}.{node.name}.prof"))
    sys.stdout.flush()
    os._exit(0)  # no lingering non-daemon threads after a clean close
