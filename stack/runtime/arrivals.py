"""What a node has received and handled, per (key, publisher): the lockstep barriers' ledger.

A clock or an acknowledgement announces the sequence numbers its publisher has sent; a tick may be
handled only once those messages have been handled here (`has_seen`), and the coordinator steps only
once they are queued (`wait_enqueued`). Subscriptions write it: `enqueued` on the transport's
thread, `handled` on the worker. Keys this node does not subscribe are not waited for.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable, Iterable
from typing import Protocol

from stack.runtime.guards import SeqGuard


class Announced(Protocol):
    """A (key, seq) pair as carried by bushwhack.PublishedSeq."""

    key: str
    seq: int


class Arrivals:
    def __init__(self, seq_guard: SeqGuard, intersects: Callable[[str, str], bool]):
        self.seq_guard = seq_guard
        self._intersects = intersects
        self._enqueued: dict[tuple[str, int], int] = {}
        self._handled: dict[tuple[str, int], int] = {}
        self._given_up: dict[tuple[str, int], int] = {}  # (key, publisher) → the announced seq declared lost
        self._cond = threading.Condition()
        self._waiters = 0
        self._subscribed: set[str] = set()
        self._covers: dict[str, bool] = {}

    def subscribed(self, key: str) -> None:
        """A subscription on `key` (exact or wildcard) now exists on this node."""
        self._subscribed.add(key)
        self._covers.clear()

    def covers(self, key: str) -> bool:
        """Whether one of this node's subscriptions (exact or wildcard, e.g. the recorder's) covers `key`."""
        hit = self._covers.get(key)
        if hit is None:
            hit = key in self._subscribed or any(self._intersects(p, key) for p in self._subscribed if "*" in p)
            self._covers[key] = hit
        return hit

    def plausible(self, key: str, publisher_id: int, seq: int) -> bool:
        return self.seq_guard.plausible(key, publisher_id, seq)

    def enqueued(self, key_pid: tuple[str, int], seq: int) -> None:  # transport thread
        if seq > self._enqueued.get(key_pid, 0):
            self._enqueued[key_pid] = seq
            if self._waiters:
                with self._cond:
                    self._cond.notify_all()

    def handled(self, key_pid: tuple[str, int], seq: int) -> None:  # worker thread
        if seq > self._handled.get(key_pid, 0):
            self._handled[key_pid] = seq

    def give_up(self, publisher_id: int, published: Iterable[Announced]) -> None:
        """Inputs declared lost (their tick was handled without them): later ticks, whose announcements
        name them again, do not wait for them once more. Only the exact sequence numbers given up are
        waived, not everything below them: a forged announcement far ahead (a plausible +99,999) must
        not make every later real message count as seen before it arrives. A late arrival still counts."""
        for p in published:
            if self.covers(p.key):
                self._given_up[(p.key, publisher_id)] = p.seq

    def has_seen(self, publisher_id: int, published: Iterable[Announced], *, queued: bool = False) -> bool:
        """True when every listed (key, seq) this node subscribes to has been handled (or, with
        queued=True, has arrived in a queue), or was given up."""
        table = self._enqueued if queued else self._handled
        return all(
            table.get((p.key, publisher_id), 0) >= p.seq or self._given_up.get((p.key, publisher_id)) == p.seq
            for p in published
            if self.covers(p.key)
        )

    def wait_enqueued(self, publisher_id: int, published: list, timeout_s: float) -> bool:
        """Block until the listed messages have arrived in this node's queues (for the lockstep clock)."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            self._waiters += 1
            try:
                while not self.has_seen(publisher_id, published, queued=True):
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return False
                    self._cond.wait(min(remaining, 0.05))
            finally:
                self._waiters -= 1
        return True
