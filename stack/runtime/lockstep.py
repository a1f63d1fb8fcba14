"""The simulator's side of lockstep (see DESIGN.md, "Time").

Participants announce themselves with the liveliness token bw/<robot>/@lockstep/<node> and
acknowledge each tick on <node>/ack after publishing their outputs for it (the Node base does that).
The coordinator publishes the clock for tick t, then waits until every participant known at that
moment has acknowledged t, has left, or the timeout passed (reported, not waited on forever).
Participants joining mid-tick take part from the next tick, so a make-before-break swap loses none.
"""

from __future__ import annotations

import threading
import time

import zenoh

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.guards import node_of_ack_key
from stack.runtime.node import LOCKSTEP, LOST_INPUT_S, Node
from stack.runtime.wire import unpack_header


class TickBreakdown:
    """Where the wall time of lockstep ticks goes, per participant, from its acknowledgements.

    For each tick and participant (wall clock, one machine): transport = clock published → clock
    received plus ack sent → ack received; waiting = clock received → its inputs and upstream acks in;
    handler = its handlers' time since its previous ack (messages and on_tick)."""

    FIELDS = ("response_s", "transport_s", "waiting_s", "handler_s")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.ticks = 0
        self.sums: dict[str, dict[str, float]] = {}
        self.counts: dict[str, int] = {}

    def add(self, name: str, clock_sent_ns: int, ack: bw.TickAck, ack_received_ns: int) -> None:
        response = (ack_received_ns - clock_sent_ns) * 1e-9
        waiting = max(0.0, (ack.ready_ns - ack.clock_received_ns) * 1e-9) if ack.ready_ns else 0.0
        handler = ack.handler_s
        s = self.sums.setdefault(name, dict.fromkeys(self.FIELDS, 0.0))
        s["response_s"] += response
        s["waiting_s"] += waiting
        s["handler_s"] += handler
        s["transport_s"] += max(0.0, response - waiting - handler)
        self.counts[name] = self.counts.get(name, 0) + 1

    def per_tick_ms(self) -> dict[str, dict[str, float]]:
        """participant → mean per tick (ms) of response, transport, waiting and handler time."""
        return {name: {k.replace("_s", "_ms"): 1e3 * v / self.counts[name] for k, v in s.items()}
                for name, s in sorted(self.sums.items())}


RESEND_S = 0.5  # re-publish a tick's clock if an acknowledgement is this late
JOIN_SETTLE_S = 1.0  # a newly seen participant is waited for from this long after its token appeared


class LockstepCoordinator:
    def __init__(self, node: Node, timeout_s: float = 10.0, period_s: float = 0.05):
        self.node, self.timeout_s, self.period_s = node, timeout_s, period_s
        self._cond = threading.Condition()
        self._participants: set[str] = set()
        self._joined: dict[str, float] = {}  # participant → when its token appeared (monotonic)
        self._acked: dict[str, int] = {}
        self.late: dict[str, int] = {}   # participant → ticks it missed the timeout on
        self.rejected = 0                # acks refused: a tick not clocked yet, impossible sequence numbers
        self._current = 0                # the tick being waited for: no ack may be for a later one
        self._clock_sent_ns = 0          # wall time the current tick's clock went out
        self.breakdown = TickBreakdown()
        self.clock_pub = node.publisher("sim/clock")
        prefix = node.key(f"{LOCKSTEP}/")
        self._prefix = prefix
        live = node.session.liveliness()
        self._live_sub = live.declare_subscriber(prefix + "*", self._on_token, history=True)
        self._ack_sub = node.session.declare_subscriber(node.key("*/ack"), self._on_ack)
        node._zobjects.extend([self._live_sub, self._ack_sub])

    def _on_token(self, sample: zenoh.Sample) -> None:  # Zenoh thread; bookkeeping only
        name = str(sample.key_expr)[len(self._prefix):]
        with self._cond:
            if sample.kind == zenoh.SampleKind.PUT:
                self._participants.add(name)
                self._joined[name] = time.monotonic()
            else:
                self._participants.discard(name)
                self._joined.pop(name, None)
            self._cond.notify_all()

    def _on_ack(self, sample: zenoh.Sample) -> None:  # Zenoh thread; bookkeeping only
        received_ns = time.time_ns()
        msg = bw.TickAck()
        try:
            msg.ParseFromString(sample.payload.to_bytes())
        except Exception:
            return
        att = sample.attachment
        header = unpack_header(att.to_bytes()) if att is not None else None
        pid = header.publisher_id if header else 0
        name = node_of_ack_key(str(sample.key_expr))  # an ack speaks for the key it came on, whatever its body says
        with self._cond:
            if msg.tick > self._current:
                reason = f"acknowledges tick {msg.tick} before it was clocked (clock at {self._current})"
            elif msg.tick > self._acked.get(name, (-1,))[0]:
                reason = self.node.seq_guard.check_published(pid, msg.published)
            else:
                reason = None
            if reason is None and msg.tick > self._acked.get(name, (-1,))[0]:
                self._acked[name] = (msg.tick, pid, list(msg.published))
                if msg.tick == self._current and msg.tick > 0:
                    self.breakdown.add(name, self._clock_sent_ns, msg, received_ns)
            self._cond.notify_all()
        if reason is not None:
            self.rejected += 1
            self.node._submit(lambda: self.node._warn.warn(
                f"ack:{name}", f"lockstep: rejected ack on '{sample.key_expr}': {reason} ({self.rejected} rejected)"))

    def participants(self) -> set[str]:
        with self._cond:
            return set(self._participants)

    def wait_for_participants(self, names: list[str], timeout_s: float) -> list[str]:
        """Block until the named participants have announced themselves and settled; returns the missing."""
        deadline = time.monotonic() + timeout_s
        with self._cond:
            while True:
                missing = [n for n in names if n not in self._participants]
                remaining = deadline - time.monotonic()
                if not missing or remaining <= 0:
                    break
                self._cond.wait(remaining)
        present = [n for n in names if n not in missing]
        if present:
            missing += self._handshake(present, max(1.0, deadline - time.monotonic()))
        return missing

    def _handshake(self, names: list[str], timeout_s: float) -> list[str]:
        """Tick 0, re-sent until every named participant has acknowledged it: once a participant's ack
        for it is back, the routes both ways exist, so data published from now on reaches it (a token is
        seen before the routes are there, and what is published in between is lost). Participants
        acknowledge tick 0 without handling it. Returns the names that never answered."""
        deadline = time.monotonic() + timeout_s
        clock = bw.Clock(stamp_ns=0, tick=0, period_s=self.period_s, lockstep=True)
        with self._cond:
            self._current = max(self._current, 0)
            while True:
                missing = [n for n in names if self._acked.get(n, (-1,))[0] < 0]
                now = time.monotonic()
                if not missing or now >= deadline:
                    break
                self.clock_pub.publish(clock, 0)
                self._cond.wait(min(0.2, deadline - now))
            now = time.monotonic()
            for n in names:  # they have answered: wait for them from the first tick on
                self._joined[n] = now - JOIN_SETTLE_S
        return missing

    def tick(self, tick: int, stamp_ns: int) -> list[str]:
        """Publish the clock for `tick` and wait for the acknowledgements; returns the late participants.

        On return every output the participants announced for this tick is queued on the node:
        call `node.process_pending()` to handle them (e.g. the wheel command) before stepping."""
        with self._cond:
            self._current = tick
            # A participant is waited for once its data routes have had JOIN_SETTLE_S to form (see
            # RESEND_S); before that it may take part, but a lost first message must not hold the tick.
            now = time.monotonic()
            expected = {n for n in self._participants if now - self._joined.get(n, now) >= JOIN_SETTLE_S}
        clock = bw.Clock(stamp_ns=stamp_ns, tick=tick, period_s=self.period_s, lockstep=True,
                         published=self.node.published_seqs())
        with self._cond:
            self._clock_sent_ns = time.time_ns()
            self.breakdown.ticks += 1
        self.clock_pub.publish(clock, stamp_ns)
        start = time.monotonic()
        deadline = start + self.timeout_s
        next_resend = start + RESEND_S
        with self._cond:
            while True:
                expected &= self._participants  # a participant that left is not waited for
                missing = sorted(n for n in expected if self._acked.get(n, (-1,))[0] < tick)
                now = time.monotonic()
                if not missing or now >= deadline:
                    break
                if now >= next_resend:
                    # A participant that just appeared may not have been reachable when the clock went
                    # out (Zenoh links form a moment after discovery): say it again; duplicates are ignored.
                    self.clock_pub.publish(clock, stamp_ns)
                    next_resend = now + RESEND_S
                self._cond.wait(min(deadline, next_resend) - now)
            acks = [self._acked[n] for n in expected if n not in missing]
        # acks can overtake the outputs published before them (another callback thread): wait until those
        # are queued here; one not here LOST_INPUT_S after its ack was lost in transit
        for _, pid, published in acks:
            if not self.node.wait_enqueued(pid, published, LOST_INPUT_S):
                self.node._warn.warn("barrier", f"lockstep: outputs announced for tick {tick} did not arrive")
        for name in missing:
            self.late[name] = self.late.get(name, 0) + 1
            self.node._warn.warn(f"late:{name}", f"lockstep: no ack from '{name}' for tick {tick} within "
                                 f"{self.timeout_s:.1f} s; stepping on")
        return missing
