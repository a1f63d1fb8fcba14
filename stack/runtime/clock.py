"""A clock that moves only when told: inject it (`Node(clock=...)`, `Worker(clock=...)`) to run
timers, rate limits and stall detection on simulated time, in tests or in-process simulations."""

from __future__ import annotations


class ManualClock:
    """Monotonic seconds that advance by `advance()` only."""

    def __init__(self, start: float = 0.0):
        self.t = start

    def __call__(self) -> float:
        return self.t

    def advance(self, dt: float) -> float:
        if dt < 0:
            raise ValueError(f"a monotonic clock cannot go back ({dt} s)")
        self.t += dt
        return self.t
