"""`bushwhack launch|status|swap|stop|start`: run a launch file, and talk to a running launch."""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import re
import shlex
import shutil
import signal
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from stack.config import ConfigError, parse_override
from stack.launcher.console import Console, format_table, status_header
from stack.launcher.spec import LaunchSpec, load_launch

if TYPE_CHECKING:
    pass

DEFAULT_ROBOT = os.environ.get("BW_ROBOT", "warthog")


# ----- launch ------------------------------------------------------------------------------------------
def add_launch(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("launch", help="start the stack from a launch file")
    p.add_argument("file", help="launch file (YAML; also looked up under launch/)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="MODULE.PARAM=VALUE",
        help="parameter override for one module (repeatable)",
    )
    p.add_argument("--robot", help="robot namespace (overrides the file's `robot`)")
    p.add_argument("--log-dir", help="folder for the per-run log folder (overrides the file's `log_dir`)")
    p.add_argument("--quiet", action="store_true", help="no status table (module output is still shown)")
    p.add_argument(
        "--status-period",
        type=float,
        default=10.0,
        help="seconds between status tables when not on a terminal (default 10)",
    )
    p.add_argument("--check", action="store_true", help="validate the file, print the plan, start nothing")
    p.add_argument(
        "--allow-duplicate",
        action="store_true",
        help="start even if a launch of this name is already running in the namespace (they will mix)",
    )
    p.add_argument(
        "--security",
        metavar="DIR",
        help="keystore (bushwhack security init): every module runs with "
        "its identity, mTLS links and the access-control policy",
    )
    p.set_defaults(func=cmd_launch)


def _run_dir(spec: LaunchSpec) -> Path:
    base = spec.log_dir / f"{spec.file.stem}-{time.strftime('%Y%m%d-%H%M%S')}"
    spec.log_dir.mkdir(parents=True, exist_ok=True)
    run_dir, n = base, 1
    while True:  # mkdir is the atomic claim: two launches in the same second get different folders
        try:
            run_dir.mkdir()
            return run_dir
        except FileExistsError:
            n += 1
            run_dir = Path(f"{base}-{n}")


def _plan(spec: LaunchSpec) -> str:
    lines = [f"{spec.file}: robot {spec.robot}, time {spec.time}, {len(spec.modules)} modules (start order):"]
    for m in spec.modules:
        extra = [
            f"after {','.join(m.after)}" if m.after else "",
            f"needs {','.join(m.depends_on)}" if m.depends_on else "",
            "lockstep" if m.lockstep else "",
            f"restart {m.restart}",
            "" if m.required else "optional",
        ]
        lines.append(f"  {m.id:<14} {shlex.join(m.argv()):<70} {' '.join(e for e in extra if e)}")
    return "\n".join(lines)


def cmd_launch(args: argparse.Namespace) -> int:
    try:
        spec = load_launch(args.file, args.set, robot=args.robot, log_dir=args.log_dir, security=args.security)
        problems = _security_problems(spec)
    except ConfigError as e:
        problems = [str(e)]
    if problems:
        for line in problems:
            print(f"bushwhack launch: {line}", file=sys.stderr)
        print("nothing was started", file=sys.stderr)
        return 2
    from stack.launcher.supervisor import Launcher, launcher_settings  # imports zenoh: only when launching
    from stack.runtime.session import exposed_endpoints

    exposed = exposed_endpoints(launcher_settings(spec)) if not spec.security else []
    if exposed:
        print(
            f"bushwhack launch: WARNING: listening on {', '.join(exposed)} without security: anyone who reaches "
            "it can drive the robot, change parameters and swap modules (give the launch `security: DIR`, "
            "see docs/tutorials/security.md)",
            file=sys.stderr,
        )
    if args.check:
        from stack.launcher.paramcheck import check_params

        problems = check_params(spec)
        if problems:
            print("\n".join(f"bushwhack launch: {p}" for p in problems), file=sys.stderr)
            print("nothing was started", file=sys.stderr)
            return 2
        print(_plan(spec))
        return 0
    from stack.runtime.unique import ENV_REPLACES, DuplicateNode

    if args.allow_duplicate:  # asked for: the launcher and its modules skip the duplicate-id check
        os.environ[ENV_REPLACES] = "1"
    run_dir = _run_dir(spec)
    console = Console(show_table=not args.quiet)
    try:
        launcher = Launcher(spec, run_dir, console, status_period_s=args.status_period)
    except DuplicateNode as e:
        shutil.rmtree(run_dir, ignore_errors=True)
        print(
            f"bushwhack launch: another launch is running: {e}; use --allow-duplicate to start anyway", file=sys.stderr
        )
        print("nothing was started", file=sys.stderr)
        return 2
    launcher.write_resolved()
    launcher.log.info(
        "launching %s (robot %s, %s): %d modules, logs in %s",
        spec.file,
        spec.robot,
        spec.time,
        len(spec.modules),
        run_dir,
    )

    def on_signal(signum: int, frame: object) -> None:
        if not launcher.shutting_down:
            launcher.stop()  # the main thread leaves run() and shuts down (bounded); later signals are ignored

    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, on_signal)
    try:
        launcher.run()
    finally:
        launcher.shutdown()
        console.release()
        launcher.close()
    sys.stdout.flush()
    os._exit(launcher.exit_code)  # no lingering zenoh threads


def _security_problems(spec: LaunchSpec) -> list[str]:
    """A secured launch: the keystore's policy must cover every module and pass the check (then it is
    compiled for the modules to read)."""
    if not spec.security:
        return []
    from stack.security import keystore
    from stack.security.layout import Keystore
    from stack.security.policy import modules_of_launch

    ks = Keystore(Path(spec.security))
    return [f"security: {ks.policy_path}: {p}" for p in keystore.prepare(ks, modules_of_launch(spec))]


# ----- talking to a running launch -----------------------------------------------------------------------
def _client_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("--robot", default=DEFAULT_ROBOT, help=f"robot namespace (default {DEFAULT_ROBOT})")
    p.add_argument("--launcher", default="launcher", help="the launch's name (default launcher)")
    p.add_argument("--zenoh", help="zenoh config file")
    p.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for the launcher (default 5)")


def _call(args: argparse.Namespace, service: str, request: dict, timeout_s: float | None = None) -> dict:
    from stack.runtime.client import GraphClient

    with GraphClient(args.robot, args.zenoh) as client:
        return client.call(args.launcher, service, request, timeout_s or args.timeout)


def _wait(args: argparse.Namespace, ticket: int, timeout_s: float) -> dict:
    from stack.runtime.client import GraphClient

    deadline = time.monotonic() + timeout_s
    with GraphClient(args.robot, args.zenoh) as client:
        while True:
            result = client.call(args.launcher, "result", {"ticket": ticket}, args.timeout)
            if result.get("done") or time.monotonic() > deadline:
                return result
            time.sleep(0.1)


def _report(args: argparse.Namespace, what: str, reply: dict, timeout_s: float, wait: bool = True) -> int:
    if not reply.get("ok"):
        print(f"bushwhack {what}: {reply.get('error', reply)}", file=sys.stderr)
        return 1
    if not wait:
        print(f"bushwhack {what}: requested (ticket {reply['ticket']})")
        return 0
    result = _wait(args, reply["ticket"], timeout_s)
    if not result.get("done"):
        print(f"bushwhack {what}: no outcome within {timeout_s:.0f} s (see `bushwhack status`)", file=sys.stderr)
        return 1
    print(
        f"bushwhack {what}: {'ok' if result['ok'] else 'FAILED'}: {result['message']}",
        file=sys.stdout if result["ok"] else sys.stderr,
    )
    return 0 if result["ok"] else 1


def _service_error(what: str, e: Exception) -> int:
    print(f"bushwhack {what}: {e}", file=sys.stderr)
    return 1


def add_status(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="status of a running launch")
    _client_args(p)
    p.add_argument("--json", action="store_true", help="print JSON")
    p.set_defaults(func=cmd_status)


def cmd_status(args: argparse.Namespace) -> int:
    from stack.runtime.client import ServiceError

    try:
        st = _call(args, "status", {})
    except ServiceError as e:
        return _service_error("status", e)
    if args.json:
        print(json.dumps(st, indent=2))
        return 0
    header = status_header(st)
    print("\n".join(format_table(st["modules"], header)))
    return 0


def add_stop(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("stop", help="stop one module of a running launch (it is not restarted)")
    p.add_argument("module_id")
    _client_args(p)
    p.add_argument("--no-wait", action="store_true", help="do not wait until it has stopped")
    p.set_defaults(func=lambda a: _module_op(a, "stop", 10.0))


def add_start(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("start", help="start a stopped, exited or failed module of a running launch")
    p.add_argument("module_id")
    _client_args(p)
    p.add_argument("--no-wait", action="store_true", help="do not wait until it is alive")
    p.set_defaults(func=lambda a: _module_op(a, "start", 60.0))


def _module_op(args: argparse.Namespace, op: str, timeout_s: float) -> int:
    from stack.runtime.client import ServiceError

    try:
        reply = _call(args, op, {"module_id": args.module_id})
        return _report(args, f"{op} {args.module_id}", reply, timeout_s, wait=not args.no_wait)
    except ServiceError as e:
        return _service_error(op, e)


def add_swap(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "swap",
        help="replace a running module make-before-break",
        description="NEW_SPEC is a python module of this project with its arguments "
        "(e.g. 'stack.runtime.demo_nodes talker') or any command; quote it if it "
        "has options. The new module keeps the id, environment and policies.",
    )
    p.add_argument("module_id")
    p.add_argument("new_spec", nargs="+", help="module name (+ args) or command")
    p.add_argument("--config", help="parameter file for the new module (default: the old one's)")
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PARAM=VALUE",
        help="parameter override, on top of the old module's overrides (repeatable)",
    )
    p.add_argument(
        "--clean",
        action="store_true",
        help="do not inherit the old module's parameter file and overrides (a different module)",
    )
    p.add_argument("--command", action="store_true", help="NEW_SPEC is a command even if it looks like a module")
    p.add_argument(
        "--alive-timeout",
        type=float,
        help="seconds the new one has to come alive (default: the module's alive_timeout_s)",
    )
    _client_args(p)
    p.set_defaults(func=cmd_swap)


def swap_request(args: argparse.Namespace) -> dict:
    """The swap service's request from the command line."""
    words = [w for part in args.new_spec for w in shlex.split(part)]
    request: dict = {"module_id": args.module_id}
    looks_like_module = re.match(r"^[A-Za-z_][\w]*(\.[A-Za-z_]\w*)*$", words[0]) and not args.command
    if looks_like_module and _findable(words[0]):
        request.update(module=words[0], args=words[1:])
    else:
        request.update(command=words, args=[])
    if args.config:
        request["params"] = args.config
    if args.set:
        request["set"] = dict(parse_override(s) for s in args.set)
    if args.clean:
        request["clean"] = True
    if args.alive_timeout:
        request["alive_timeout_s"] = args.alive_timeout
    return request


def _findable(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):
        return False


def _swap_call(args: argparse.Namespace, request: dict) -> dict:
    """Through the launcher's local socket when it runs on this machine (any command line may be
    swapped in from here), else over Zenoh (only what the launch file names)."""
    from stack.launcher.local import local_call

    path = _call(args, "status", {}).get("local_control")
    if path and Path(path).exists():
        try:
            return local_call(path, request)
        except OSError:
            pass  # not ours after all (another user's launch): ask over the network
    return _call(args, "swap", request)


def cmd_swap(args: argparse.Namespace) -> int:
    from stack.runtime.client import ServiceError

    try:
        request = swap_request(args)
    except ConfigError as e:
        return _service_error("swap", e)
    try:
        reply = _swap_call(args, request)
        timeout = (args.alive_timeout or 60.0) * 2 + 10.0
        return _report(args, f"swap {args.module_id}", reply, timeout)
    except ServiceError as e:
        return _service_error("swap", e)
