"""`bushwhack record | replay | log {info,plot,layout,recover,compare,counterfactual,rerun,export}`."""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Sequence

from stack.config import ConfigError, parse_override
from stack.record.playback import PlayOptions
from stack.record.reading import LogError


def _patterns(values: list[str] | None) -> list[str]:
    return [p for v in values or [] for p in v.split(",") if p]


# ----- record -------------------------------------------------------------------------------------
def add_record(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "record",
        help="record topics to an MCAP file (foreground, until Ctrl-C)",
        description="Record every key under bw/<robot>/ (or the PATTERNS) to MCAP.",
    )
    p.add_argument("patterns", nargs="*", help="topics to record: globs on the path (sim/*, */log) or bw/... keys")
    p.add_argument("-o", "--output", help="MCAP file (default configs/recorder.yaml: logs/{robot}_{time}.mcap)")
    p.add_argument("--exclude", action="append", default=[], help="patterns to leave out (repeat or comma-separate)")
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.add_argument("--split-size", type=float, help="start a new file every N MB")
    p.add_argument("--split-duration", type=float, help="start a new file every N seconds")
    p.add_argument("--robot", help="robot namespace (default $BW_ROBOT or warthog)")
    p.add_argument("--name", default=None, help="node id (default 'recorder')")
    p.add_argument("--params", help="recorder parameter file (default configs/recorder.yaml)")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="recorder parameter override")
    p.add_argument("--zenoh", help="zenoh config file")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.set_defaults(func=cmd_record)


def cmd_record(args: argparse.Namespace) -> int:
    from stack.record.recorder import Recorder
    from stack.runtime.node import install_signal_handlers

    try:
        overrides = dict(parse_override(s) for s in args.set)
    except ConfigError as e:
        print(f"bushwhack record: {e}", file=sys.stderr)
        return 2
    for key, value in (
        ("output", args.output),
        ("duration_s", args.duration),
        ("split_size_mb", args.split_size),
        ("split_duration_s", args.split_duration),
    ):
        if value is not None:
            overrides[key] = value
    if args.patterns:
        overrides["include"] = _patterns(args.patterns)
    if args.exclude:
        overrides["exclude"] = _patterns(args.exclude)
    try:
        node = Recorder(
            args.name, robot=args.robot, params_file=args.params, overrides=overrides, zenoh_config=args.zenoh
        )
    except ConfigError as e:
        print(f"bushwhack record: configuration error: {e}", file=sys.stderr)
        return 2
    except RuntimeError as e:  # DuplicateNode: a recorder of this id is already running here
        print(f"bushwhack record: {e}", file=sys.stderr)
        return 2
    if node.error:
        node.close()
        return _exit(f"bushwhack record: {node.error}", 1)
    writer = node.writer
    assert writer is not None  # None only when setup failed, reported by node.error above
    install_signal_handlers(node)
    if not args.quiet:

        def progress() -> None:
            tty = sys.stderr.isatty()
            line = f"recording {node.output}: {writer.messages} msgs, {writer.bytes / 1e6:.1f} MB"
            sys.stderr.write(("\r" + line + "   ") if tty else line + "\n")
            sys.stderr.flush()

        node.every(1.0 if sys.stderr.isatty() else 5.0, progress)
    try:
        node.run()
    finally:
        node.close()
    print(f"\nrecorded {writer.messages} messages to {', '.join(map(str, writer.paths))}", file=sys.stderr)
    return _exit(f"bushwhack record: {node.error}" if node.error else "", 1 if node.error else 0)


def _exit(message: str, code: int) -> int:
    """Print and leave at once: no lingering middleware threads after the node is closed."""
    if message:
        print(message, file=sys.stderr)
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


# ----- replay -------------------------------------------------------------------------------------
def _replay_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", nargs="?", help="MCAP file to replay")
    p.add_argument("--rate", type=float, default=1.0, help="speed factor (0 = as fast as possible; default 1)")
    p.add_argument("--loop", action="store_true", help="start over at the end")
    p.add_argument("--start", type=float, help="seconds from the log's start to begin at")
    p.add_argument("--end", type=float, help="seconds from the log's start to stop at")
    p.add_argument("--topics", action="extend", nargs="+", default=[], help="patterns to replay (default all)")
    p.add_argument("--exclude", action="extend", nargs="+", default=[], help="patterns not to replay")
    p.add_argument("--all", action="store_true", help="also replay per-node */status and */ack (left out by default)")
    p.add_argument(
        "--remap",
        action="append",
        default=[],
        metavar="FROM:TO",
        help="key prefix remap, e.g. bw/warthog:bw/other (or warthog:other)",
    )
    p.add_argument("--allow-actuation", action="store_true", help="also replay actuator topics (control/wheel_cmd)")
    p.add_argument(
        "--clock-hz", type=float, default=20.0, help="synthesised clock rate if the log has none (0 = none; default 20)"
    )
    p.add_argument("--lockstep", action="store_true", help="each clock tick waits for lockstep participants' acks")
    p.add_argument("--wait-for", default="", help="comma-separated nodes to wait for before playing")
    p.add_argument("--delay", type=float, default=0.5, help="seconds to wait before playing (discovery; default 0.5)")
    p.add_argument("--robot", help="namespace of the player node (default: the replayed keys')")
    p.add_argument("--name", default=None, help="player node id (default 'player')")
    p.add_argument("--zenoh", help="zenoh config file")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress line")
    p.add_argument("--no-keys", action="store_true", help="ignore the keyboard")
    p.add_argument(
        "--control",
        choices=["pause", "resume", "toggle", "step", "quit", "status"],
        help="control a running player instead of starting one (with --robot, --name)",
    )


def add_replay(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "replay",
        help="replay an MCAP log through the stack",
        description="Republish a log with its original timing; keys: space pause/resume, "
        "s step one clock tick, q quit.",
    )
    _replay_arguments(p)
    p.set_defaults(func=cmd_replay)


def play_options(args: argparse.Namespace) -> PlayOptions:
    from stack.record.patterns import parse_remap

    return PlayOptions(
        rate=args.rate,
        loop=args.loop,
        start_s=args.start,
        end_s=args.end,
        include=_patterns(args.topics),
        exclude=_patterns(args.exclude),
        all_topics=args.all,
        remaps=[parse_remap(r) for r in args.remap],
        allow_actuation=args.allow_actuation,
        clock_hz=args.clock_hz,
        lockstep=args.lockstep,
        wait_for=[n for n in args.wait_for.split(",") if n],
        delay_s=args.delay,
    )


def cmd_replay(args: argparse.Namespace) -> int:
    if args.control:
        return _control(args)
    if not args.log:
        print("bushwhack replay: give a LOG.mcap (or --control OP)", file=sys.stderr)
        return 2
    from stack.record.player import Player
    from stack.runtime.node import install_signal_handlers

    try:
        options = play_options(args)
        player = Player(
            args.log,
            options,
            args.name,
            robot=args.robot,
            zenoh_config=args.zenoh,
            progress=not args.quiet,
            keyboard=not args.no_keys,
        )
    except (RuntimeError, ValueError) as e:  # LogError, a bad option, DuplicateNode
        print(f"bushwhack replay: {e}", file=sys.stderr)
        return 2
    if player.playback.skipped_actuators and not args.quiet:
        print(
            f"replay: not replaying actuator topics {player.playback.skipped_actuators} (--allow-actuation to include)",
            file=sys.stderr,
        )
    install_signal_handlers(player)
    try:
        player.run()
    except LogError as e:  # a damaged log: refused input, as at start
        print(f"bushwhack replay: {e}", file=sys.stderr)
        return 2
    finally:
        player.close()
    return 0


def _control(args: argparse.Namespace) -> int:
    from stack.runtime.client import GraphClient, ServiceError

    robot = args.robot or os.environ.get("BW_ROBOT", "warthog")
    try:
        with GraphClient(robot, args.zenoh) as client:
            reply = client.call(args.name or "player", "control", {"op": args.control}, timeout_s=5.0)
    except ServiceError as e:
        print(f"bushwhack replay --control: {e}", file=sys.stderr)
        return 1
    print(json.dumps(reply))
    return 0 if reply.get("ok") else 1


def replay_main(argv: Sequence[str] | None = None) -> int:
    """`python -m stack.record.player LOG [options]` (what a launch file runs in place of the sim)."""
    import logging

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    p = argparse.ArgumentParser(prog="player")
    _replay_arguments(p)
    code = cmd_replay(p.parse_args(argv))
    sys.stderr.flush()
    os._exit(code)


# ----- log ----------------------------------------------------------------------------------------
def add_log(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("log", help="inspect, plot, recover and compare MCAP logs")
    cmds = p.add_subparsers(dest="log_command", required=True)

    info = cmds.add_parser("info", help="duration, topics, types, counts, rates, gaps, lost messages")
    info.add_argument("log")
    info.add_argument(
        "--verify",
        action="store_true",
        help="also read every byte and check chunk, data and summary CRCs (exit 1 on damage)",
    )
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=cmd_info)

    plot = cmds.add_parser("plot", help="trajectories over the semantic map + commanded vs realized speed (PNG)")
    plot.add_argument("log")
    plot.add_argument("-o", "--output", help="PNG file (default LOG with .png)")
    plot.add_argument("--robot", help="namespace to plot (default: the first found)")
    plot.add_argument("--json", action="store_true")
    plot.set_defaults(func=cmd_plot)

    rec = cmds.add_parser("recover", help="salvage a log whose recorder died (writes a new, valid file)")
    rec.add_argument("log")
    rec.add_argument("-o", "--output", help="default LOG.recovered.mcap")
    rec.add_argument("--json", action="store_true")
    rec.set_defaults(func=cmd_recover)

    lay = cmds.add_parser(
        "layout",
        help="write the Foxglove layout fitted to a log's robot namespace",
        description="The shipped layout names bw/warthog/...; demo and benchmark logs use other "
        "namespaces. This writes the layout for the namespace found in LOG.",
    )
    lay.add_argument("log")
    lay.add_argument("-o", "--output", help="layout file (default LOG with .layout.json)")
    lay.add_argument("--robot", help="namespace to lay out (default: the one in the log)")
    lay.add_argument("--json", action="store_true")
    lay.set_defaults(func=cmd_layout)

    cmp_ = cmds.add_parser("compare", help="compare two logs topic by topic (counts, identical, field means)")
    cmp_.add_argument("original")
    cmp_.add_argument("new")
    cmp_.add_argument("--topics", action="extend", nargs="+", default=[], help="patterns to compare")
    cmp_.add_argument("--json", action="store_true")
    cmp_.set_defaults(func=cmd_compare)

    cf = cmds.add_parser(
        "counterfactual",
        help="replay a run's inputs into fresh modules, record, compare",
        description="e.g. bushwhack log counterfactual run.mcap -o cf.mcap --inputs 'sim/*' "
        "--module 'stack.mapping.node' --module 'stack.speedmap.node --set beta=0.9'",
    )
    cf.add_argument("log")
    cf.add_argument("-o", "--output", required=True, help="the new log")
    cf.add_argument("--inputs", action="extend", nargs="+", required=True, help="topic patterns to replay")
    cf.add_argument(
        "--module",
        action="append",
        default=[],
        required=True,
        help="'python.module [args]' to start (repeat); --robot is added",
    )
    cf.add_argument("--compare", action="extend", nargs="+", default=[], help="topic patterns to compare")
    cf.add_argument("--namespace", help="fresh robot namespace (default cf<random>)")
    cf.add_argument("--rate", type=float, default=1.0)
    cf.add_argument("--start", type=float)
    cf.add_argument("--end", type=float)
    cf.add_argument("--lockstep", action="store_true", help="modules run in lockstep on the replayed clock")
    cf.add_argument("--allow-actuation", action="store_true")
    cf.add_argument("--settle", type=float, default=1.0, help="seconds to let outputs drain after the replay")
    cf.add_argument(
        "--no-command-inputs",
        action="store_true",
        help="do not replay the catalog's command inputs (mission/goal) with the inputs",
    )
    cf.add_argument("--json", action="store_true")
    cf.set_defaults(func=cmd_counterfactual)

    rr = cmds.add_parser(
        "rerun",
        help="re-run a log's scenario closed loop with changes; outcomes side by side",
        description="e.g. bushwhack log rerun logs/demo/nav_corridor.mcap --set speedmap.beta=0.9 "
        "-o logs/rerun_beta09.mcap",
    )
    rr.add_argument("log")
    rr.add_argument("-o", "--output", required=True, help="the new log (never overwritten)")
    rr.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="MODULE.PARAM=VALUE",
        help="a change to the recorded scenario (repeat), e.g. speedmap.beta=0.9",
    )
    rr.add_argument(
        "--module",
        action="append",
        default=[],
        metavar="ID=MODULE [ARGS]",
        help="run another entry point for a module id, e.g. 'control=my_pkg.planner --fast'",
    )
    rr.add_argument(
        "--tolerance",
        type=float,
        default=0.05,
        help="metres apart at which the true trajectories count as parted (default 0.05)",
    )
    rr.add_argument("--wall-timeout", type=float, help="seconds to wait for the mission to end")
    rr.add_argument("--verbose", action="store_true", help="show every module's output")
    rr.add_argument("--json", action="store_true")
    rr.set_defaults(func=cmd_rerun)

    from stack.record.ros.cli import add_export

    add_export(cmds)  # `log export LOG --ros2 -o DIR` (stack/record/ros/)


def _fail(command: str, e: Exception, code: int = 2) -> int:
    """One line on stderr; exit 2 for an input the tool refuses (unreadable, damaged, over a limit)."""
    print(f"bushwhack log {command}: {e}", file=sys.stderr)
    return code


def cmd_info(args: argparse.Namespace) -> int:
    from stack.record.loginfo import format_info, summarise
    from stack.record.verify import format_verify, verify

    info, error = None, None
    try:
        info = summarise(args.log)
    except LogError as e:
        error = e
    if not args.verify:
        if error is not None:
            return _fail("info", error)
        assert info is not None  # summarise returned
        print(json.dumps(info, indent=2) if args.json else format_info(info))
        return 0
    try:
        check = verify(args.log)  # a damaged file still gets its verification report
    except LogError as e:
        return _fail("info", e)
    if error is not None:
        _fail("info", error)
    if args.json:
        print(json.dumps({**(info or {"file": args.log, "error": str(error)}), "verify": check}, indent=2))
    else:
        print((format_info(info) + "\n" if info else "") + format_verify(check))
    return 0 if check["ok"] and error is None else 1  # a report: 1 = it found problems


def cmd_plot(args: argparse.Namespace) -> int:
    from pathlib import Path

    from stack.record.plots import plot

    output = args.output or str(Path(args.log).with_suffix(".png"))
    try:
        result = plot(args.log, output, args.robot)
    except (LogError, OSError) as e:
        return _fail("plot", e)
    print(
        json.dumps(result)
        if args.json
        else f"wrote {output}: {result['true_poses']} true / {result['estimated_poses']} estimated poses, "
        f"{result['speed_samples']} speed samples, map {result['map'] or 'none'}"
    )
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    from pathlib import Path

    from stack.foxglove.layout import format_fit, write_log_layout

    output = args.output or str(Path(args.log).with_suffix(".layout.json"))
    try:
        report = write_log_layout(args.log, output, args.robot)
    except (LogError, OSError) as e:
        return _fail("layout", e)
    print(json.dumps(report, indent=2) if args.json else format_fit(report))
    return 0


def cmd_recover(args: argparse.Namespace) -> int:
    from stack.record.recover import recover
    from stack.record.splitset import members, recover_set

    if len(members(args.log)) > 1:
        try:
            joined = recover_set(args.log, args.output)
        except LogError as e:
            return _fail("recover", e)
        print(
            json.dumps(joined, indent=2)
            if args.json
            else f"recovered {joined['messages']} messages from {len(joined['members'])} files of the split set "
            f"to {joined['output']}"
            + (
                ""
                if joined["complete"]
                else "; "
                + "; ".join(
                    f"{r['source']}: {r['reason'] or 'no footer'}" for r in joined["members"] if not r["complete"]
                )
            )
        )
        return 0 if joined["messages"] else 1
    try:
        report = recover(args.log, args.output)
    except LogError as e:
        return _fail("recover", e)
    if args.json:
        print(json.dumps(report.as_dict(), indent=2))
    else:
        state = "complete file" if report.complete else (report.reason or "no footer")
        print(
            f"recovered {report.messages} messages in {report.chunks} chunks ({report.channels} channels) "
            f"to {report.output}; {state}"
        )
    if not (report.messages or report.complete):
        return _fail("recover", LogError(f"nothing recovered from '{args.log}' ({report.reason or 'no messages'})"))
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from stack.record.compare import compare, format_compare

    try:
        report = compare(args.original, args.new, include=_patterns(args.topics))
    except LogError as e:
        return _fail("compare", e)
    print(json.dumps(report, indent=2) if args.json else format_compare(report))
    return 0


def cmd_counterfactual(args: argparse.Namespace) -> int:
    from stack.record.compare import format_compare
    from stack.record.counterfactual import run_counterfactual

    try:
        report = run_counterfactual(
            args.log,
            args.output,
            _patterns(args.inputs),
            args.module,
            namespace=args.namespace,
            rate=args.rate,
            lockstep=args.lockstep,
            allow_actuation=args.allow_actuation,
            settle_s=args.settle,
            compare_topics=_patterns(args.compare) or None,
            start_s=args.start,
            end_s=args.end,
            progress=not args.json,
            replay_command_inputs=not args.no_command_inputs,
        )
    except LogError as e:
        return _fail("counterfactual", e)
    except RuntimeError as e:
        return _fail("counterfactual", e, 1)
    print(json.dumps(report, indent=2) if args.json else format_compare(report))
    return 0


def cmd_rerun(args: argparse.Namespace) -> int:
    from stack.record.rerun import RerunError, format_rerun, run_rerun

    def say(text: str) -> None:
        print(text, file=sys.stderr, flush=True)

    echo = (lambda line: say("    " + line)) if args.verbose else None
    try:
        report = run_rerun(
            args.log,
            args.output,
            args.set,
            args.module,
            tolerance_m=args.tolerance,
            wall_timeout_s=args.wall_timeout,
            echo=echo,
            say=say,
        )
    except (LogError, RerunError) as e:
        return _fail("rerun", e, 2)
    except RuntimeError as e:
        return _fail("rerun", e, 1)
    print(json.dumps(report, indent=2) if args.json else format_rerun(report))
    return 0
