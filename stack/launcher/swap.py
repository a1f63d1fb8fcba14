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
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from stack.launcher.process import Instance
from stack.launcher.spec import ModuleSpec

if TYPE_CHECKING:
    from stack.launcher.supervisor import ModuleRun


@dataclass
class Swap:
    """One swap in progress (at most one per module)."""

    ticket: int
    run: ModuleRun
    target: ModuleSpec
    instance: Instance
    phase: str = "starting"       # starting | acking | done | failed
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
            if now - new.alive_at > timeout:
                return f"new instance did not acknowledge a lockstep tick within {timeout:.1f} s of coming alive"
        return None
