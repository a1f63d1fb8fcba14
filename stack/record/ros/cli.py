"""`bushwhack log export LOG.mcap --ros2 -o DIR` (added to `bushwhack log` by stack/record/cli.py)."""

from __future__ import annotations

import argparse
import json
import sys


def add_export(cmds: argparse._SubParsersAction) -> None:
    p = cmds.add_parser(
        "export",
        help="write the log as a rosbag2 (MCAP storage, standard ROS 2 types)",
        description="Convert a Bushwhack MCAP log into a rosbag2 folder (metadata.yaml + MCAP, CDR): "
        "odometry, tf, cmd_vel, speeds, terrain class, point clouds, occupancy grids and "
        "grid maps, /rosout. The other topics are listed as not exported.",
    )
    p.add_argument("log", help="Bushwhack MCAP log")
    p.add_argument("--ros2", action="store_true", help="rosbag2 with MCAP storage (the only format so far)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="rosbag2 folder to create (must not exist)")
    p.add_argument("--namespace", help="ROS namespace of the topics (default: the log's robot; '' for none)")
    p.add_argument("--vehicle", help="vehicle config for cmd_vel (default: the log's, else vehicle/warthog.yaml)")
    p.add_argument("--no-compress", action="store_true", help="plain MCAP chunks (default: zstd-compressed chunks)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_export)


def cmd_export(args: argparse.Namespace) -> int:
    if not args.ros2:
        print("bushwhack log export: choose the output format: --ros2 (rosbag2, MCAP storage)", file=sys.stderr)
        return 2
    from stack.progress import bar
    from stack.record.reading import LogError, read_index
    from stack.record.ros.export import ExportError, export_ros2, format_report

    try:
        total = read_index(args.log).messages
        with bar(total, "export", "msg", enabled=None if not args.json else False) as progress:

            def advance(n: int) -> None:
                progress.update(n - progress.n)

            report = export_ros2(args.log, args.output, args.namespace, args.vehicle, advance, not args.no_compress)
    except LogError as e:  # the log is refused (unreadable, damaged, over a limit)
        print(f"bushwhack log export: {e}", file=sys.stderr)
        return 2
    except ExportError as e:
        print(f"bushwhack log export: {e}", file=sys.stderr)
        return 1
    print(json.dumps(report.as_dict(), indent=2) if args.json else format_report(report))
    return 0
