"""Stepping helpers: free-run (as fast as possible) and realtime (paced to the wall clock).

Lockstep is the sim node's business (it calls `Simulator.step` once per acknowledged tick).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

from sim.readings import StepOutput
from sim.simulator import Simulator

Controller = Callable[[Simulator, StepOutput | None], tuple[float, float] | None]


class RealtimePacer:
    """Sleeps so that sim time advances at `rate` x the wall clock (rate 1.0 = real time)."""

    def __init__(
        self,
        rate: float = 1.0,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not rate > 0:
            raise ValueError(f"rate must be > 0, got {rate}")
        self.rate, self.clock, self.sleep = rate, clock, sleep
        self._wall0: float | None = None
        self._sim0 = 0.0
        self.late = 0.0  # s the wall clock is behind the schedule at the last wait (0 when on time)

    def wait(self, sim_time: float) -> None:
        """Block until the wall clock reaches the moment for `sim_time`."""
        now = self.clock()
        if self._wall0 is None:
            self._wall0, self._sim0 = now, sim_time
            return
        due = self._wall0 + (sim_time - self._sim0) / self.rate
        if due > now:
            self.sleep(due - now)
            self.late = 0.0
        else:
            self.late = now - due


def run(
    sim: Simulator,
    duration: float,
    period: float = 0.05,
    controller: Controller | None = None,
    realtime: bool = False,
    rate: float = 1.0,
) -> Iterator[StepOutput]:
    """Step `sim` for `duration` s in ticks of `period`; `controller(sim, last_output)` may return a new
    (left, right) command each tick. Free-run by default, paced to the wall clock with `realtime`."""
    pacer = RealtimePacer(rate) if realtime else None
    last: StepOutput | None = None
    for _ in range(int(round(duration / period))):
        command = controller(sim, last) if controller is not None else None
        last = sim.step(period, command=command)
        if pacer is not None:
            pacer.wait(sim.time)
        yield last
