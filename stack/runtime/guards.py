"""Bounds on what the lockstep machinery is told (pure: no middleware).

Clocks, acknowledgements and sequence numbers steer every node: one forged clock with tick 2^63, a
stamp 1e9 s ahead or an announced sequence number of 2^60 would otherwise leave a node waiting for
ever. The rules (documented in docs/concepts/runtime.md, "Untrusted input"):

- a clock tick may move forward by at most `max_tick_step` ticks, its stamp by at most
  `max_stamp_step_s` (backwards is allowed: a simulator reset restarts time); the first clock a node
  hears must have a tick <= `max_tick`. A clock out of bounds is rejected; when `reanchor_after`
  rejected clocks in a row come from one publisher and agree with each other (a real jump: a new
  simulator, a replay of another log), the node follows them.
- an announced sequence number (a clock's or an ack's `published` list, a message header) may be at
  most `max_seq_step` ahead of what this node has already heard from that publisher on that key
  (or, for the first one, at most `max_seq`).
- an acknowledgement counts only for the node whose key it came on, and only for a tick that has
  been clocked (at most `max_tick_step` ahead of the newest accepted clock; for a lockstep participant
  at most the newest clock or the tick after the last it handled, see `check_ack`).
"""

from __future__ import annotations

from dataclasses import dataclass


class Rejected(ValueError):
    """A message that decoded but is not sane; handlers raise it with the reason (counted, logged)."""


@dataclass(frozen=True)
class Bounds:
    max_tick: int = 1 << 40  # first clock heard: 2^40 ticks = 1.7 million years at 20 Hz
    max_tick_step: int = 1000  # ticks a clock may advance at once (lost clocks in between)
    max_stamp_step_s: float = 600.0  # sim seconds a clock may advance at once
    max_seq: int = 1 << 48  # first sequence number heard from a publisher on a key
    max_seq_step: int = 100_000  # messages a publisher may have sent since the last one heard
    reanchor_after: int = 3  # consistent rejected clocks from one publisher → follow them

    @property
    def max_stamp_step_ns(self) -> int:
        return int(self.max_stamp_step_s * 1e9)


MAX_STAMP_NS = 1 << 62  # |stamp| of the first clock (int64 ns is ±292 years; keep headroom for sums)


class ClockGuard:
    """Accepts or rejects each clock against the last accepted one."""

    def __init__(self, bounds: Bounds | None = None):
        self.bounds = bounds or Bounds()
        self.tick: int | None = None  # newest accepted tick
        self.stamp_ns: int | None = None  # its stamp
        self._suspects: list[tuple[int, int, int]] = []  # rejected (tick, stamp, publisher id) in a row
        self.reanchored = 0  # times it followed a jump (see Bounds.reanchor_after)

    def check(self, tick: int, stamp_ns: int, publisher_id: int) -> str | None:
        """None when the clock may be used (state updated), else the reason it is rejected. Ticks at or
        below the newest accepted one pass unchanged (re-sent clocks; the node's lockstep handles them)."""
        b = self.bounds
        if self.tick is None:
            if tick > b.max_tick or abs(stamp_ns) > MAX_STAMP_NS:
                return self._reject(
                    tick,
                    stamp_ns,
                    publisher_id,
                    f"first clock out of range (tick {tick}, stamp {stamp_ns} ns; at most tick {b.max_tick})",
                )
            self._accept(tick, stamp_ns)
            return None
        assert self.stamp_ns is not None  # set together with self.tick
        if tick <= self.tick:
            return None
        if tick - self.tick > b.max_tick_step:
            reason = f"tick {tick} jumps {tick - self.tick} ticks past {self.tick} (at most {b.max_tick_step})"
        elif stamp_ns - self.stamp_ns > b.max_stamp_step_ns:
            reason = (
                f"stamp jumps {(stamp_ns - self.stamp_ns) * 1e-9:.3g} s ahead at tick {tick} "
                f"(at most {b.max_stamp_step_s:g} s)"
            )
        else:
            self._accept(tick, stamp_ns)
            return None
        return self._reject(tick, stamp_ns, publisher_id, reason)

    def _accept(self, tick: int, stamp_ns: int) -> None:
        self.tick, self.stamp_ns = tick, stamp_ns
        self._suspects.clear()

    def _reject(self, tick: int, stamp_ns: int, publisher_id: int, reason: str) -> str | None:
        b = self.bounds
        s = self._suspects
        if s and (
            s[-1][2] != publisher_id
            or not 0 < tick - s[-1][0] <= b.max_tick_step
            or stamp_ns - s[-1][1] > b.max_stamp_step_ns
            or tick > b.max_tick
        ):
            s.clear()
        s.append((tick, stamp_ns, publisher_id))
        if len(s) >= b.reanchor_after and tick <= b.max_tick and abs(stamp_ns) <= MAX_STAMP_NS:
            self._accept(tick, stamp_ns)  # a real jump: the clock's publisher agrees with itself
            self.reanchored += 1
            return None
        return reason


class SeqGuard:
    """What each publisher can have sent on each key, from what was heard and announced so far."""

    def __init__(self, bounds: Bounds | None = None):
        self.bounds = bounds or Bounds()
        self.highest: dict[tuple[str, int], int] = {}

    def plausible(self, key: str, publisher_id: int, seq: int) -> bool:
        """Whether `seq` can be a real sequence number of `publisher_id` on `key`; remembers it if so."""
        b = self.bounds
        known = self.highest.get((key, publisher_id))
        limit = b.max_seq if known is None else known + b.max_seq_step
        if seq > limit:
            return False
        if known is None or seq > known:
            self.highest[(key, publisher_id)] = seq
        return True

    def check_published(self, publisher_id: int, published: list) -> str | None:
        """None when every announced (key, seq) of a clock or ack is plausible, else the first bad one."""
        for p in published:
            if not self.plausible(p.key, publisher_id, p.seq):
                return f"announces seq {p.seq} on '{p.key}', beyond what its publisher can have sent"
        return None


def check_ack(ack_tick: int, clock_tick: int | None, bounds: Bounds, handled: int | None = None) -> str | None:
    """An acknowledgement may only be for a tick that has been (or is about to be) clocked. A lockstep
    participant that has handled up to tick `handled` knows more: the coordinator clocks tick n + 1 only
    once every participant has acknowledged n, so no honest ack can be past max(newest clock, handled + 1)
    (an upstream's ack of the next tick may overtake that tick's clock; nothing can overtake further)."""
    if handled is not None:
        limit = max(-1 if clock_tick is None else clock_tick, handled + 1)
    else:
        limit = bounds.max_tick if clock_tick is None else clock_tick + bounds.max_tick_step
    if ack_tick > limit:
        return f"acknowledges tick {ack_tick}, never clocked (newest clock {clock_tick})"
    return None


def node_of_ack_key(key: str) -> str:
    """bw/<robot>/<node>/ack → <node>: an ack speaks for the node whose key it came on."""
    parts = key.split("/")
    return parts[-2] if len(parts) >= 2 else ""
