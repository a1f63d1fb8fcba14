"""A node's single worker: queued messages, submitted jobs and timers, run one at a time in arrival order.

Transport callbacks never run handlers: they hand the worker a token (a subscription with a queued
message, or a job) and the thread that calls `run()` executes them. Timers run on the worker too. The
clock is injectable: with a simulated one, `spin_once(0)` runs exactly the timers that are due.
"""

from __future__ import annotations

import heapq
import itertools
import queue
import signal
import time
from collections.abc import Callable
from typing import Any, Protocol


class Inbox(Protocol):
    """A subscription as the worker sees it: a queue and how to handle its oldest item."""

    items: Any  # a deque
    label: str

    def deliver_next(self) -> None: ...


class Worker:
    def __init__(
        self,
        on_failure: Callable[[str, str, BaseException], None],
        after_delivery: Callable[[Inbox], None] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        """`on_failure(key, what, exc)` hears every handler that raised; `after_delivery(inbox)` runs after
        each delivered message (the lockstep participant checks whether a tick became ready)."""
        self.on_failure, self.after_delivery, self.clock = on_failure, after_delivery, clock
        self._wakeups: queue.SimpleQueue = queue.SimpleQueue()  # arrival-ordered tokens: Inbox | job | None
        self._timers: list[tuple[float, int, float, Callable[[], None]]] = []
        self._timer_ids = itertools.count()
        self._stopping = False  # a plain flag: stop() runs in signal handlers, which must not take locks
        self._handler_s = 0.0  # time in handlers since take_handler_time() last ran
        self._item_t0 = time.perf_counter()  # when the running handler started

    def wake(self, inbox: Inbox) -> None:
        """An inbox has a new item (called on transport threads)."""
        self._wakeups.put(inbox)

    def submit(self, job: Callable[[], None]) -> None:
        """Run `job` on the worker, in order with the messages (safe from any thread)."""
        self._wakeups.put(job)

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Run `fn` on the worker every `period_s` seconds of the worker's clock."""
        heapq.heappush(self._timers, (self.clock() + period_s, next(self._timer_ids), period_s, fn))
        self._wakeups.put(None)  # re-evaluate the next deadline

    def _next_item(self, timeout: float | None) -> Any:
        deadline = None if timeout is None else self.clock() + timeout
        while not self._stopping:
            now = self.clock()
            if self._timers and self._timers[0][0] <= now:
                due, tid, period, fn = heapq.heappop(self._timers)
                heapq.heappush(self._timers, (max(due + period, now), tid, period, fn))
                return fn
            wait = self._timers[0][0] - now if self._timers else None
            if deadline is not None:
                wait = max(0.0, deadline - now) if wait is None else max(0.0, min(wait, deadline - now))
            try:
                token = self._wakeups.get(timeout=wait) if wait is None or wait > 0 else self._wakeups.get_nowait()
            except queue.Empty:
                if deadline is not None and self.clock() >= deadline:
                    return None
                continue
            if token is None:
                continue
            if not callable(token) and not token.items:
                continue  # its message was overwritten by a newer one (newest-wins), already handled
            return token
        return None

    def spin_once(self, timeout: float | None = 0.0) -> bool:
        """Run one queued handler (waiting up to `timeout`); False if nothing ran."""
        item = self._next_item(timeout)
        if item is None:
            return False
        self._item_t0 = t0 = time.perf_counter()
        try:
            if callable(item):
                item()
            else:
                item.deliver_next()
                if self.after_delivery is not None:
                    self.after_delivery(item)
        except Exception as e:
            label = getattr(item, "label", None) or getattr(item, "__name__", "job")
            self.on_failure(f"handler:{label}", f"handler for {label} failed", e)
        self._handler_s += time.perf_counter() - t0
        return True

    def process_pending(self) -> int:
        """Run every handler already queued; returns how many ran."""
        n = 0
        while self.spin_once(0.0):
            n += 1
        return n

    def run(self, duration_s: float | None = None) -> None:
        """Handle messages, timers and jobs until stopped (or for `duration_s` of the worker's clock)."""
        end = None if duration_s is None else self.clock() + duration_s
        while not self._stopping:
            timeout = None if end is None else end - self.clock()
            if timeout is not None and timeout <= 0:
                break
            self.spin_once(timeout if timeout is not None else 0.5)

    def take_handler_time(self) -> float:
        """Seconds spent in handlers since the previous call, the running one so far included (its
        remainder counts towards the next call). Lockstep acks carry it (TickAck.handler_s)."""
        now = time.perf_counter()
        running = now - self._item_t0
        spent, self._handler_s = self._handler_s + running, -running
        return spent

    @property
    def stopping(self) -> bool:
        return self._stopping

    def stop(self) -> None:
        """Ask the worker to stop. Safe from signal handlers (no lock: SimpleQueue.put is reentrant)."""
        self._stopping = True
        self._wakeups.put(None)


def install_signal_handlers(node: Any) -> None:
    """SIGINT/SIGTERM → `node.stop()` (a Node or a Worker); `run()` then returns and the caller closes the node."""

    def handler(signum: int, frame: object) -> None:
        node.stop()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)


class WorkerCalls:
    """The worker's share of a Node's public API, handed on to `self.worker` (the Node's Worker)."""

    worker: Worker

    def submit(self, job: Callable[[], None]) -> None:
        """Run `job` on the worker, in order with the messages (safe from any thread)."""
        self.worker.submit(job)

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Run `fn` on the worker every `period_s` seconds of wall time."""
        self.worker.every(period_s, fn)

    def spin_once(self, timeout: float | None = 0.0) -> bool:
        """Run one queued handler (waiting up to `timeout`); False if nothing ran."""
        return self.worker.spin_once(timeout)

    def process_pending(self) -> int:
        """Run every handler already queued (e.g. after a lockstep wait); returns how many ran."""
        return self.worker.process_pending()

    def run(self, duration_s: float | None = None) -> None:
        """The worker loop: handle messages, timers and queries until stopped (or for duration_s)."""
        self.worker.run(duration_s)

    @property
    def stopping(self) -> bool:
        """True once stop() was called: loops of subclasses (the simulator's) end on it."""
        return self.worker.stopping

    def stop(self) -> None:
        """Ask the worker to stop. Safe from signal handlers and from other threads."""
        self.worker.stop()
