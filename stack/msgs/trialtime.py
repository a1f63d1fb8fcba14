"""Seconds of a trial from integer stamps.

A serving stack's trials keep their stamps counting up (each reset moves the simulator's epoch on to
the next whole second), so a stamp's float seconds, `stamp_ns * 1e-9`, grow from trial to trial, and
sums and differences of them round differently in each: a last-bit difference, which a closed loop
with contacts grows into another trajectory. Seconds since the trial's epoch are formed from exact
integer differences and round the same in every trial.
"""

from __future__ import annotations

NS_PER_S = 1_000_000_000


class TrialSeconds:
    """`seconds(stamp_ns)`: float seconds since the whole second of the first stamp seen after `reset`.

    A trial's epoch is a whole second and its first messages are stamped within its first second (the
    t = 0 samples), so every node takes the same origin whichever message it happens to see first.
    `origin_ns`, where given, is the origin as it is (e.g. the stamp a filter was reset at)."""

    def __init__(self, origin_ns: int | None = None) -> None:
        self.origin_ns = None if origin_ns is None else int(origin_ns)

    def reset(self) -> None:
        self.origin_ns = None

    def __call__(self, stamp_ns: int) -> float:
        stamp = int(stamp_ns)
        if self.origin_ns is None:
            self.origin_ns = stamp - stamp % NS_PER_S
        return (stamp - self.origin_ns) * 1e-9
