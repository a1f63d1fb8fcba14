"""The launcher's terminal: module output prefixed `[id] line`, and the status table.

On a TTY the table is kept at the bottom and redrawn in place; otherwise it is printed as a block
now and then (or never, with --quiet). Module output is always shown.
"""

from __future__ import annotations

import shutil
import sys
import threading
from typing import IO, Any

COLOURS = [32, 34, 35, 36, 33, 31, 92, 94, 95, 96]


class Console:
    def __init__(self, stream: IO[str] | None = None, show_table: bool = True):
        self.stream = stream or sys.stdout
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.show_table = show_table
        self._lock = threading.Lock()
        self._table_lines = 0
        self._colour: dict[str, int] = {}

    def _prefix(self, name: str) -> str:
        if not self.tty:
            return f"[{name}]"
        colour = self._colour.setdefault(name, COLOURS[len(self._colour) % len(COLOURS)])
        return f"\x1b[{colour}m[{name}]\x1b[0m"

    def _erase_table(self) -> None:
        if self.tty and self._table_lines:
            self.stream.write(f"\x1b[{self._table_lines}F\x1b[J")
            self._table_lines = 0

    def line(self, name: str, text: str) -> None:
        """One line of output from `name` (a module id, or 'launcher')."""
        with self._lock:
            self._erase_table()
            try:
                self.stream.write(f"{self._prefix(name)} {text}\n")
                self.stream.flush()
            except (ValueError, BrokenPipeError):
                pass

    def table(self, lines: list[str]) -> None:
        """Show the status table (redrawn in place on a TTY)."""
        if not self.show_table:
            return
        with self._lock:
            self._erase_table()
            if self.tty:  # a wrapped line would break the in-place redraw
                width = max(20, shutil.get_terminal_size().columns - 1)
                lines = [ln[:width] for ln in lines]
            try:
                self.stream.write("\n".join(lines) + "\n")
                self.stream.flush()
            except (ValueError, BrokenPipeError):
                return
            if self.tty:
                self._table_lines = len(lines)

    def release(self) -> None:
        """Leave the last table on screen (at exit)."""
        with self._lock:
            self._table_lines = 0


def format_table(modules: list[dict[str, Any]], header: str = "") -> list[str]:
    """Rows of the status table: module, pid, state, restarts, message rates, message."""
    lines = [header] if header else []
    lines.append(f"{'module':<14} {'pid':>7} {'state':<11} {'restarts':>8}  {'rates (Hz)':<36} message")
    for m in modules:
        rates = ", ".join(f"{t.rsplit('/', 1)[-1]} {hz:.1f}" for t, hz in m.get("publishes", {}).items())
        received = ", ".join(f"<{t.rsplit('/', 1)[-1]} {hz:.1f}" for t, hz in m.get("receives", {}).items())
        rates = ", ".join(r for r in (rates, received) if r)
        pid = str(m["pid"]) if m.get("pid") else "-"
        lines.append(
            f"{m['id']:<14} {pid:>7} {m['state']:<11} {m['restarts']:>8}  {rates[:36]:<36} {m.get('message', '')}"
        )
    return lines


def status_header(status: dict[str, Any]) -> str:
    """One line above the table: launch, robot, time mode, how many modules are alive, uptime, logs."""
    modules = status["modules"]
    alive = sum(m["state"] == "alive" for m in modules)
    summary = "all alive" if status["all_alive"] else f"{alive}/{len(modules)} alive"
    return (
        f"== {status['launch']}  robot {status['robot']}  {status['time']}  {summary}  "
        f"up {status['uptime_s']:.0f} s  logs {status['run_dir']}"
    )
