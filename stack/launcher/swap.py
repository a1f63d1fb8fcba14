"""Make-before-break module swap.

The new instance runs under the same node id as the old one (`--name <id>`), so after the swap every
per-node topic, parameter service and lockstep acknowledgement carries the same name as before. During
the overlap both processes declare the liveliness token bw/<robot>/@alive/<id>; Zenoh aggregates equal
tokens (one PUT for the first, one DELETE after the last), so the token says nothing about the new
process. The launcher therefore tracks the new one by process: it is alive once a NodeStatus or ALIVE
event named <id> carries a pid of the new process group.

Phases: starting (new process up, old one untouched) → [lockstep: acking — the new one's status shows
at least one tick acknowledgement] → retiring the old one (SIGTERM: it finishes the handler it is in,
i.e. the tick in progress, acks it and leaves). A new instance that exits, or is not alive (or has not
acked) within its timeout, is killed and the old one keeps running.

What a swap may start comes from the network, so it is checked against the launch file before anything
runs (`check_request`): a module entry point that the launch file names (any module's `module:`) or
that its `swap_allow:` list names, or a command line the launch file or `swap_allow:` names exactly.
Anything else — `sh -c ...`, a project module nobody listed — is refused with the reason.
"""

from __future__ import annotations

import math
import re
import shlex
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

from stack.config import REPO_ROOT, resolve_config_path
from stack.launcher.process import Instance
from stack.launcher.spec import LaunchSpec, ModuleSpec, parse_command

REQUEST_KEYS = {"module_id", "id", "module", "command", "args", "params", "set", "clean", "alive_timeout_s"}
MODULE_NAME = re.compile(r"^[A-Za-z_]\w*(\.[A-Za-z_]\w*)*$")
PARAM_NAME = re.compile(r"^[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*$")
MAX_ARGS, MAX_ARG_LEN = 32, 1024

if TYPE_CHECKING:
    from stack.launcher.supervisor import ModuleRun


@dataclass
class Swap:
    """One swap in progress (at most one per module)."""

    ticket: int
    run: ModuleRun
    target: ModuleSpec
    instance: Instance
    phase: str = "starting"  # starting | acking | done | failed
    started: float = field(default_factory=time.monotonic)
    reason: str = ""

    def step(self, now: float) -> str | None:
        """Advance; returns None while in progress, "" when the old one may be retired, else why it failed."""
        new = self.instance
        timeout = self.target.alive_timeout_s
        if new.poll() is not None:
            what = "before coming alive" if new.alive_at is None else "during the swap"
            words = new.last_words()
            return f"new instance exited with code {new.returncode} {what}" + (f": {words}" if words else "")
        if self.phase == "starting":
            if new.alive_at is None:
                if now - new.started > timeout:
                    return f"new instance not alive within {timeout:.1f} s (no status from pid {new.pid})"
                return None
            if not self.target.lockstep:
                return ""
            self.phase = "acking"
        if self.phase == "acking":
            if new.acked_tick:
                return ""
            assert new.alive_at is not None  # the "acking" phase starts once it is alive
            if now - new.alive_at > timeout:
                return f"new instance did not acknowledge a lockstep tick within {timeout:.1f} s of coming alive"
        return None


def allowed_entry_points(spec: LaunchSpec) -> tuple[set[str], list[list[str]]]:
    """(modules, command lines) a swap may start: the launch file's own and its swap_allow list."""
    modules = {m.module for m in spec.modules if m.module}
    commands = [[*m.command, *m.args] for m in spec.modules if m.command]
    for entry in spec.swap_allow:
        if MODULE_NAME.match(entry):
            modules.add(entry)
        else:
            commands.append(parse_command(entry))
    return modules, commands


def check_request(spec: LaunchSpec, request: dict) -> None:
    """Refuse (ValueError, one line with the reason) a swap request the launch file does not allow."""
    if not isinstance(request, dict):
        raise ValueError("swap request must be a JSON object")
    unknown = sorted(set(request) - REQUEST_KEYS)
    if unknown:
        raise ValueError(f"unknown request field '{unknown[0]}' (known: {', '.join(sorted(REQUEST_KEYS))})")
    args = request.get("args", [])
    if (
        not isinstance(args, list)
        or len(args) > MAX_ARGS
        or not all(
            isinstance(a, (str, int, float))
            and not isinstance(a, bool)
            and len(str(a)) <= MAX_ARG_LEN
            and not any(c in str(a) for c in "\0\n\r")
            for a in args
        )
    ):
        raise ValueError(f"args: expected at most {MAX_ARGS} single-line strings")
    modules, commands = allowed_entry_points(spec)
    module, command = request.get("module"), request.get("command")
    if module is not None:
        if not isinstance(module, str) or not MODULE_NAME.match(module):
            raise ValueError(f"module: {module!r} is not a python module name")
        if module not in modules:
            raise ValueError(
                f"module '{module}' is not named by the launch file or its swap_allow list "
                f"(allowed: {', '.join(sorted(modules)) or 'none'})"
            )
        _check_module_args(spec, module, [str(a) for a in args])
    elif command is not None:
        words = parse_command(command) if isinstance(command, (str, list)) else None
        if words is None or [*words, *(str(a) for a in args)] not in commands:
            shown = shlex.join(words) if words else repr(command)
            raise ValueError(
                f"command lines are not accepted over the network ('{shown}'); name the command "
                f"exactly in the launch file's swap_allow list to make it swappable"
            )
    overrides = request.get("set") or {}
    if not isinstance(overrides, dict) or not all(isinstance(k, str) and PARAM_NAME.match(k) for k in overrides):
        raise ValueError("set: expected a mapping of parameter names (letters, digits, '_', dots) to values")
    params = request.get("params")
    if params:
        _check_params_file(spec, str(params))
    timeout = request.get("alive_timeout_s")
    if timeout is not None and (
        isinstance(timeout, bool)
        or not isinstance(timeout, (int, float))
        or not math.isfinite(timeout)
        or not 0 < timeout <= 600
    ):
        raise ValueError(f"alive_timeout_s: must be a number in (0, 600], got {timeout!r}")


def _check_module_args(spec: LaunchSpec, module: str, args: list[str]) -> None:
    """A module's arguments from the network obey the rules of the request's fields: `--set NAME=VALUE`
    (a parameter name, as `set`), `--params FILE` (a file under configs/ or the launch file's folder, as
    `params`), and otherwise only words the launch file itself passes to that entry point. Every other
    option is refused: the launcher owns a node's --name, --robot, --zenoh, --lockstep, --after and
    --time (argparse also takes a prefix such as `--zen` for --zenoh, and the last value wins)."""
    named = {str(a) for m in spec.modules if m.module == module for a in m.args}
    i = 0
    while i < len(args):
        word = args[i]
        flag, eq, inline = word.partition("=")
        if flag in ("--set", "--params"):
            if eq:
                value = inline
            elif i + 1 < len(args):
                value, i = args[i + 1], i + 1
            else:
                raise ValueError(f"args: '{flag}' needs a value")
            if flag == "--set" and not PARAM_NAME.match(value.partition("=")[0]):
                raise ValueError(f"args: '--set {value}': expected NAME=VALUE with a parameter name")
            if flag == "--params":
                _check_params_file(spec, value)
        elif word not in named:
            what = "option" if word.startswith("-") else "argument"
            raise ValueError(
                f"args: {what} '{word}' is not accepted over the network (a swap may pass --set NAME=VALUE, "
                f"--params FILE and the words the launch file gives {module})"
            )
        i += 1


def _check_params_file(spec: LaunchSpec, params: str) -> None:
    """A parameter file from the network: one the launch names, or a YAML file under configs/ or the
    launch file's folder (a request must not point a module at an arbitrary file)."""

    path = resolve_config_path(params).resolve()
    named = {str(Path(m.params).resolve()) for m in spec.modules if m.params}
    roots = [(REPO_ROOT / "configs").resolve(), spec.file.resolve().parent]
    if str(path) in named:
        return
    if path.suffix not in (".yaml", ".yml") or not any(path.is_relative_to(r) for r in roots):
        raise ValueError(f"params: '{params}' must be a YAML file under configs/ or next to the launch file")
