"""Small lockstep nodes for the launcher's tests: a clock owner and a participant.

`python -m stack.launcher.testing_nodes ticker` runs a LockstepCoordinator (as the simulator will)
and logs every tick whose acknowledgements were late; `... stepper` takes part in lockstep and acks
each tick after an optional amount of work.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass

from stack.config import PosFloat
from stack.runtime.lockstep import LockstepCoordinator
from stack.runtime.main import node_main
from stack.runtime.node import Node


@dataclass
class TickerParams:
    period_s: PosFloat = 0.02  # wall time between ticks (the sim would step physics here)
    timeout_s: PosFloat = 2.0  # how long a tick waits for acknowledgements


class Ticker(Node):
    """Owns lockstep time: publishes sim/clock tick after tick, each once every participant acked."""

    module = "ticker"
    Params = TickerParams

    def setup(self) -> None:
        self.coordinator = LockstepCoordinator(self, timeout_s=self.p.timeout_s, period_s=self.p.period_s)
        self.tick_index = 0
        self.late_ticks = 0
        self.every(self.p.period_s, self.step)

    def step(self) -> None:
        self.tick_index += 1
        late = self.coordinator.tick(self.tick_index, int(self.tick_index * self.p.period_s * 1e9))
        if late:
            self.late_ticks += 1
            self.log.warning("tick %d: late %s", self.tick_index, ",".join(late))
        if self.tick_index % 100 == 0:
            self.log.info(
                "tick %d (%d late so far), participants %s",
                self.tick_index,
                self.late_ticks,
                ",".join(sorted(self.coordinator.participants())),
            )


@dataclass
class StepperParams:
    work_s: float = 0.002  # simulated compute per tick


class Stepper(Node):
    """A lockstep participant: handles each tick (sleeping work_s) and acknowledges it."""

    module = "stepper"
    Params = StepperParams

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        time.sleep(self.p.work_s)


if __name__ == "__main__":
    kind = sys.argv.pop(1) if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else "stepper"
    sys.exit(node_main({"ticker": Ticker, "stepper": Stepper}[kind]))
