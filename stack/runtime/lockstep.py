"""Lockstep (see docs/concepts/design.md, "Time"): the participant's side and the simulator's.

`LockstepParticipant` is every node's side of sim time: it follows sim/clock (rejecting forged or
impossible clocks), and in lockstep handles tick t only once the messages announced for t and the
acknowledgements of its `after` nodes for t have been handled, then acknowledges t on <node>/ack
with the sequence numbers it has published. Participants announce themselves with the liveliness
token bw/<robot>/@lockstep/<node>.

`LockstepCoordinator` is the simulator's (or player's) side: it publishes the clock for tick t, then
waits until every participant known at that moment has acknowledged t, has left, or the timeout
passed (reported, not waited on forever). Participants joining mid-tick take part from the next
tick, so a make-before-break swap loses none.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.arrivals import Arrivals
from stack.runtime.guards import ClockGuard, Rejected, check_ack, node_of_ack_key
from stack.runtime.keys import LOCKSTEP
from stack.runtime.status import FailureLog, RateLimitedWarning
from stack.runtime.transport import Links, Sample
from stack.runtime.wire import unpack_header

if TYPE_CHECKING:
    from stack.runtime.node import Node
    from stack.runtime.pubsub import Received

STALL_S = 5.0  # a lockstep tick pending this long without being handled: the node reports "stalled"
# Lockstep: an input counts as lost only when every announcement of its tick (the clock, the upstream acks)
# has been here this long without it. Outputs go out before the announcement naming them, so only thread
# scheduling separates their arrival; a slow upstream (its ack not in yet) is waited for, never "lost".
LOST_INPUT_S = 5.0


class TickBreakdown:
    """Where the wall time of lockstep ticks goes, per participant, from its acknowledgements.

    For each tick and participant (wall clock, one machine): transport = clock published → clock
    received plus ack sent → ack received; waiting = clock received → its inputs and upstream acks in;
    handler = its handlers' time since its previous ack (messages and on_tick); cpu = the CPU time of
    its whole process (every thread: transport, runtime, handlers) between its first and last ack."""

    FIELDS = ("response_s", "transport_s", "waiting_s", "handler_s")

    def __init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.ticks = 0
        self.sums: dict[str, dict[str, float]] = {}
        self.counts: dict[str, int] = {}
        self.cpu: dict[str, tuple[float, float]] = {}  # name → (process CPU s at its first ack, at its last)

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
        if ack.process_cpu_s > 0:
            self.cpu[name] = (self.cpu.get(name, (ack.process_cpu_s, 0.0))[0], ack.process_cpu_s)

    def per_tick_ms(self) -> dict[str, dict[str, float]]:
        """participant → mean per tick (ms) of response, transport, waiting, handler and process CPU time."""
        out = {
            name: {k.replace("_s", "_ms"): 1e3 * v / self.counts[name] for k, v in s.items()}
            for name, s in sorted(self.sums.items())
        }
        for name, (first, last) in self.cpu.items():
            if self.counts[name] > 1:  # the first ack's CPU is the baseline: count the ticks after it
                out[name]["cpu_ms"] = 1e3 * (last - first) / (self.counts[name] - 1)
        return out


class LockstepParticipant:
    """A node's side of sim time and lockstep (pure bookkeeping: it publishes through `ack`).

    Its handlers `on_clock` and `on_dep_ack` take sim/clock and the `after` nodes' acks; `after_delivery`
    runs after every other message (an input a pending tick was waiting for). A clock driver (the
    simulator) has none: it makes the clock."""

    def __init__(
        self,
        name: str,
        *,
        lockstep: bool,
        after: list[str],
        clock_guard: ClockGuard,
        arrivals: Arrivals,
        on_tick: Callable[[int, int], None],
        ack: Callable[[bw.TickAck, int], Any] | None,
        published_seqs: Callable[[], list],
        handler_time: Callable[[], float],
        failures: FailureLog,
        warnings: RateLimitedWarning,
        log: logging.Logger,
        clock: Callable[[], float] = time.monotonic,
        links: Callable[[], Links] | None = None,
    ):
        self.name, self.lockstep, self.after = name, lockstep, list(after)
        self.clock_guard, self.arrivals, self.on_tick, self.ack = clock_guard, arrivals, on_tick, ack
        self.published_seqs, self.handler_time = published_seqs, handler_time
        self.failures, self.warnings, self.log, self.clock = failures, warnings, log, clock
        self.links = links  # the session's direct links, reported in tick 0's ack (the start-up mesh proof)
        self.sim_ns = 0  # newest accepted clock stamp
        self.last_tick_done = -1
        self.last_ack: bw.TickAck | None = None
        self._pending: deque = deque()  # (tick, stamp, clock publisher, announced seqs, receipt wall ns)
        self._forced: set[int] = set()
        self._announced: tuple[int, float] = (-1, 0.0)  # (tick, when its last announcement came in)
        self._acked: dict[str, tuple[int, int, list]] = {}  # dep → (tick, publisher id, published seqs)
        self.seen_participants: set[str] = set()  # lockstep tokens present (the start-up mesh proof)
        self._deps_gone: set[str] = set()  # `after` nodes whose lockstep token went away: not waited for
        self._progress_at = clock()  # last tick handled, or when the pending one started waiting
        self._stalled_reported = False

    @classmethod
    def for_node(cls, node: Node, clock: Callable[[], float] = time.monotonic) -> LockstepParticipant:
        """The participant of `node`: it hears sim/clock when the node runs on sim time, acks on <node>/ack
        in lockstep, and waits for the node's `after` nodes (their acks, their lockstep tokens)."""
        ack = node.publisher(f"{node.name}/ack").publish if node.lockstep else None
        part = cls(
            node.name,
            lockstep=node.lockstep,
            after=node.after,
            clock_guard=node.clock_guard,
            arrivals=node.arrivals,
            on_tick=node.on_tick,
            ack=ack,
            published_seqs=node.published_seqs,
            handler_time=node.worker.take_handler_time,
            failures=node.failures,
            warnings=node.warnings,
            log=node.log,
            clock=clock,
            links=node.transport.links,
        )
        if node.lockstep:
            node.worker.after_delivery = part.after_delivery
        if node.lockstep:
            node.watch_alive(part.on_dep_token, LOCKSTEP)
        return part

    def listen(self, node: Node) -> None:
        """Subscribe sim/clock (when `node` runs on sim time) and the `after` nodes' acks. Called after the
        node's setup(): Zenoh passes one session's declarations on in order, so a publisher that reaches
        us with tick 0's clock (or ack) also knows our data subscriptions, and the tick-0 handshake proves
        those routes too."""
        if (node.time_source == "sim" or node.lockstep) and not node.drives_clock:
            node.subscribe("sim/clock", self.on_clock, queue="fifo", depth=4096)
        for dep in node.after:
            node.subscribe(f"{dep}/ack", self.on_dep_ack, queue="fifo", depth=4096)

    @property
    def pending_tick(self) -> int | None:
        """The oldest tick received and not handled yet."""
        return self._pending[0][0] if self._pending else None

    def on_clock(self, msg: bw.Clock, info: Received) -> None:
        pid = info.header.publisher_id if info.header else 0
        jumps = self.clock_guard.reanchored
        reason = self.clock_guard.check(msg.tick, msg.stamp_ns, pid)
        if reason is None and msg.tick > self.last_tick_done:
            reason = self.arrivals.seq_guard.check_published(pid, msg.published)
        if reason is not None:
            raise Rejected(f"clock {reason}")
        if self.clock_guard.reanchored != jumps:
            self.log.warning(
                "clock jumped to tick %d (stamp %d ns), %d clocks in a row from one publisher: following it",
                msg.tick,
                msg.stamp_ns,
                self.clock_guard.bounds.reanchor_after,
            )
        self.sim_ns = max(self.sim_ns, msg.stamp_ns)
        if not self.lockstep:
            return
        if msg.tick <= self.last_tick_done:
            # the coordinator re-sends a clock whose ack it missed: acknowledge again, don't redo the work
            if msg.tick == self.last_tick_done and self.last_ack is not None and self.ack is not None:
                if msg.tick == 0:  # the handshake, re-sent until the mesh is complete: report the links now
                    self._report_links(self.last_ack)
                self.ack(self.last_ack, self.last_ack.stamp_ns)
            return
        if any(t == msg.tick for t, *_ in self._pending):
            # Re-sent: the coordinator is still waiting for someone, most often a slow upstream node (its
            # ack not in yet), which is simply waited for. Only an input still missing LOST_INPUT_S after
            # every announcement of the tick came in was lost: handle the tick without it (and warn).
            tick, since = self._announced
            if (
                self._pending[0][0] == msg.tick == tick
                and msg.tick not in self._forced
                and self.clock() - since >= LOST_INPUT_S
            ):
                self._forced.add(msg.tick)
                self.warnings.warn(
                    "lost-input",
                    f"lockstep: inputs announced for tick {msg.tick} did not arrive; handling it without them",
                )
                self.run_ready_ticks()
            return
        if not self._pending:
            self._progress_at = self.clock()  # "stalled" counts from when a tick starts waiting
        self._pending.append((msg.tick, msg.stamp_ns, pid, list(msg.published), info.receipt_ns))
        self.run_ready_ticks()

    def on_dep_ack(self, msg: bw.TickAck, info: Received) -> None:
        dep = node_of_ack_key(info.key)  # the key it came on says whose it is, not the body
        pid = info.header.publisher_id if info.header else 0
        reason = check_ack(msg.tick, self.clock_guard.tick, self.clock_guard.bounds, self.last_tick_done)
        if reason is None and msg.tick > self._acked.get(dep, (-1,))[0]:
            reason = self.arrivals.seq_guard.check_published(pid, msg.published)
        if reason is not None:
            raise Rejected(f"ack {reason}")
        if msg.tick > self._acked.get(dep, (-1,))[0]:
            self._acked[dep] = (msg.tick, pid, list(msg.published))
        self.run_ready_ticks()

    def on_dep_token(self, name: str, alive: bool) -> None:
        if alive:
            self.seen_participants.add(name)
        else:
            self.seen_participants.discard(name)
        if name not in self.after:
            return
        if alive:
            self._deps_gone.discard(name)
        else:  # e.g. the mission exited when done: waiting for its acks would hold every later tick
            self._deps_gone.add(name)
            self.log.info("lockstep: '%s' has left; ticks no longer wait for it", name)
            self.run_ready_ticks()

    def after_delivery(self, inbox: Any) -> None:
        """After a message was handled: a tick may have been waiting for exactly this one."""
        if self._pending and inbox.handler not in (self.on_clock, self.on_dep_ack):
            self.run_ready_ticks()

    def run_ready_ticks(self) -> None:
        while self._pending:
            tick, stamp, clock_pid, clock_published, clock_received_ns = self._pending[0]
            forced = tick in self._forced
            deps = [self._acked.get(d, (-1, 0, [])) for d in self.after if d not in self._deps_gone]
            if any(dep_tick < tick for dep_tick, _, _ in deps):
                return  # an upstream node has not finished this tick: wait for it, however long it takes
            seen = self.arrivals.has_seen
            if not forced and not (
                seen(clock_pid, clock_published) and all(seen(pid, published) for _, pid, published in deps)
            ):
                if self._announced[0] != tick:  # all announced; what they name is on its way (see LOST_INPUT_S)
                    self._announced = (tick, self.clock())
                return
            self._pending.popleft()
            self._forced.discard(tick)
            if forced:  # one lost message must not stall every later tick that announces it again
                self.arrivals.give_up(clock_pid, clock_published)
                for _, pid, published in deps:
                    self.arrivals.give_up(pid, published)
            ready_ns = time.time_ns()
            t0 = time.perf_counter()
            self._progress_at = self.clock()
            try:
                if tick > 0:  # tick 0 is the coordinator's handshake: acknowledged, not handled
                    self.on_tick(tick, stamp)
            except Exception as e:
                self.failures.report("on_tick", f"on_tick({tick}) failed", e)
            compute_s = time.perf_counter() - t0
            self.last_ack = bw.TickAck(
                stamp_ns=stamp,
                tick=tick,
                node=self.name,
                compute_s=compute_s,
                published=self.published_seqs(),
                handler_s=self.handler_time(),
                clock_received_ns=clock_received_ns,
                ready_ns=ready_ns,
                process_cpu_s=time.process_time(),
            )
            if tick == 0:
                self._report_links(self.last_ack)
            self.last_tick_done = tick
            if self.ack is not None:
                self.ack(self.last_ack, stamp)

    def _report_links(self, ack: bw.TickAck) -> None:
        if self.links is None:
            return
        links = self.links()
        ack.links, ack.session_id = links.kind, links.session_id
        del ack.linked_sessions[:], ack.seen_participants[:]
        ack.linked_sessions.extend(sorted(links.peers))
        ack.seen_participants.extend(sorted(self.seen_participants))

    def stalled(self, stall_s: float) -> bool:
        """Whether a tick has waited more than `stall_s` without being handled (logged once per stall)."""
        stalled = bool(self._pending) and self.clock() - self._progress_at > stall_s
        if stalled and not self._stalled_reported:
            self.log.warning(
                "stalled: tick %d waiting for its inputs for more than %.0f s", self._pending[0][0], stall_s
            )
        self._stalled_reported = stalled
        return stalled


ENV_LOCKSTEP_NAMES = "BW_LOCKSTEP_NAMES"  # comma-separated: the launch's lockstep modules (set by the launcher)
RESEND_S = 0.5  # re-publish a tick's clock if an acknowledgement is this late
JOIN_SETTLE_S = 1.0  # a newly seen participant is waited for from this long after its token appeared
MESH_TIMEOUT_S = 5.0  # start-up: how long tick 0 is repeated for the participants to link up pairwise
HANDSHAKE_RESEND_S = 0.05  # tick 0 is re-sent this often while the handshake waits


class LockstepCoordinator:
    """The clock driver's side: publishes sim/clock and waits for every participant's acknowledgement."""

    def __init__(
        self,
        node: Node,
        timeout_s: float = 10.0,
        period_s: float = 0.05,
        mesh_timeout_s: float = MESH_TIMEOUT_S,
        names: list[str] | None = None,
    ):
        """`names`: the participants the launch names (default: $BW_LOCKSTEP_NAMES, which the launcher
        sets to its lockstep modules); a lockstep token of any other name is then ignored (kept in
        `ignored`, warned once) instead of being waited for. Without either, every token present is a
        participant (tests, ad-hoc stacks)."""
        self.node, self.timeout_s, self.period_s, self.mesh_timeout_s = node, timeout_s, period_s, mesh_timeout_s
        if names is None and os.environ.get(ENV_LOCKSTEP_NAMES) is not None:
            names = [n for n in os.environ[ENV_LOCKSTEP_NAMES].split(",") if n]
        self.names = set(names) if names is not None else None
        self.ignored: set[str] = set()  # lockstep tokens of names the launch does not name
        self._cond = threading.Condition()
        self._participants: set[str] = set()
        self._joined: dict[str, float] = {}  # participant → when its token appeared (monotonic)
        self._acked: dict[str, tuple[int, int, list]] = {}  # participant → (tick, publisher id, published)
        # participant → its tick-0 (links kind, session id, linked session ids, lockstep tokens it has)
        self._links: dict[str, tuple[str, str, frozenset[str], frozenset[str]]] = {}
        self.late: dict[str, int] = {}  # participant → ticks it missed the timeout on
        self.unmeshed: list[str] = []  # participants not linked to every other one when tick 1 started
        self.mesh_wait_s = 0.0  # start-up: how long tick 0 was repeated after every participant had acked it
        self.rejected = 0  # acks refused: a tick not clocked yet, impossible sequence numbers
        self._current = 0  # the tick being waited for: no ack may be for a later one
        self._clock_sent_ns = 0  # wall time the current tick's clock went out
        self.breakdown = TickBreakdown()
        self.clock_pub = node.publisher("sim/clock")
        prefix = node.key(f"{LOCKSTEP}/")
        self._prefix = prefix
        node.own(node.transport.watch_tokens(prefix + "*", self._on_token))
        node.own(node.transport.subscribe(node.key("*/ack"), self._on_ack))

    def _on_token(self, key: str, alive: bool) -> None:  # transport thread; bookkeeping only
        name = key[len(self._prefix) :]
        if self.names is not None and name not in self.names:
            if alive and name not in self.ignored:
                self.ignored.add(name)
                self.node.submit(
                    lambda: self.node.warn(
                        f"token:{name}",
                        f"lockstep: ignoring participant '{name}': the launch names {sorted(self.names or ())}",
                    )
                )
            return
        with self._cond:
            if alive:
                self._participants.add(name)
                self._joined[name] = time.monotonic()
            else:
                self._participants.discard(name)
                self._joined.pop(name, None)
            self._cond.notify_all()

    def _on_ack(self, sample: Sample) -> None:  # transport thread; bookkeeping only
        received_ns = time.time_ns()
        msg = bw.TickAck()
        try:
            msg.ParseFromString(sample.payload)
        except Exception:
            return
        header = unpack_header(sample.attachment)
        pid = header.publisher_id if header else 0
        name = node_of_ack_key(sample.key)  # an ack speaks for the key it came on, whatever its body says
        with self._cond:
            reason: str | None
            if msg.tick > self._current:
                reason = f"acknowledges tick {msg.tick} before it was clocked (clock at {self._current})"
            elif msg.tick > self._acked.get(name, (-1,))[0]:
                reason = self.node.seq_guard.check_published(pid, msg.published)
            else:
                reason = None
            if reason is None and msg.tick == 0:  # every re-sent handshake: the links as they are now
                links = (msg.links, msg.session_id, frozenset(msg.linked_sessions), frozenset(msg.seen_participants))
                self._links[name] = links
            if reason is None and msg.tick > self._acked.get(name, (-1,))[0]:
                self._acked[name] = (msg.tick, pid, list(msg.published))
                if msg.tick == self._current and msg.tick > 0:
                    self.breakdown.add(name, self._clock_sent_ns, msg, received_ns)
            self._cond.notify_all()
        if reason is not None:
            self.rejected += 1
            key = sample.key
            self.node.submit(
                lambda: self.node.warn(
                    f"ack:{name}", f"lockstep: rejected ack on '{key}': {reason} ({self.rejected} rejected)"
                )
            )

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
        """Tick 0, re-sent until every named participant has acknowledged it, then until they and this
        node reach each other pairwise. An ack for tick 0 proves the routes between this node and its
        sender, and along `after` edges (a token is seen before the routes are there, and what is published
        in between is lost); it proves nothing about two participants with no edge between them (estimation
        → recorder), and in Zenoh's peer-to-peer routing a peer sends only over direct links to the peers
        whose subscriptions it has: each tick-0 ack lists its session's direct links and the lockstep
        tokens it has (see `_unlinked`), and tick 1 starts once every pair is proven (or after
        `mesh_timeout_s`, the unproven ones reported by name). Participants acknowledge tick 0 without
        handling it. Returns the names that never answered."""
        deadline = time.monotonic() + timeout_s
        clock = bw.Clock(stamp_ns=0, tick=0, period_s=self.period_s, lockstep=True)
        with self._cond:
            self._current = max(self._current, 0)
            next_resend = 0.0
            while True:
                missing = [n for n in names if self._acked.get(n, (-1,))[0] < 0]
                now = time.monotonic()
                if not missing or now >= deadline:
                    break
                if now >= next_resend:
                    self.clock_pub.publish(clock, 0)
                    next_resend = now + HANDSHAKE_RESEND_S
                self._cond.wait(max(0.0, min(next_resend, deadline) - now))
            present = [n for n in names if n not in missing]
            mesh_start = time.monotonic()
            mesh_deadline = mesh_start + self.mesh_timeout_s
            first_unlinked: list[tuple[str, str]] | None = None
            while True:
                unlinked, unproven = self._unlinked(present)
                if first_unlinked is None:
                    first_unlinked = unlinked
                now = time.monotonic()
                if not unlinked or now >= mesh_deadline:
                    break
                if now >= next_resend:  # the acks of the re-sent tick 0 report the links as they are then
                    self.clock_pub.publish(clock, 0)
                    next_resend = now + HANDSHAKE_RESEND_S
                self._cond.wait(max(0.0, min(next_resend, mesh_deadline) - now))
            now = time.monotonic()
            self.mesh_wait_s = now - mesh_start
            for n in names:  # they have answered: wait for them from the first tick on
                self._joined[n] = now - JOIN_SETTLE_S
        self.unmeshed = sorted({n for pair in unlinked for n in pair})
        if present and not unlinked:
            self.node.log.info(
                "lockstep: %d participants linked pairwise after %.3f s more%s",
                len(present),
                self.mesh_wait_s,
                f" (not yet when all had acked tick 0: {', '.join(f'{a}-{b}' for a, b in first_unlinked)})"
                if first_unlinked
                else "",
            )
        for a, b in unlinked:
            self.node.log.warning(
                "lockstep: '%s' and '%s' are not linked (a direct link, each other's declarations) after %.1f s; "
                "messages between them on the first ticks may be lost; starting anyway",
                a,
                b,
                self.mesh_timeout_s,
            )
        for n in unproven:
            self.node.log.warning(
                "lockstep: '%s' reaches the others through a router (or did not report its links): its "
                "routes to the other participants are not proven before tick 1",
                n,
            )
        return missing

    def _unlinked(self, names: list[str]) -> tuple[list[tuple[str, str]], list[str]]:
        """Pairs among this node and the named participants (those on direct links: peer mode) not yet
        proven to reach each other; and the participants whose links prove nothing (routed through a
        router, e.g. client mode, or not reported). Two participants reach each other once both list the
        other's session as a direct link AND both have the other's lockstep token: a link is listed before
        the declarations sent over it arrive (seen: a tick-1 message lost with both links listed), and on a
        new link a Zenoh peer sends its subscribers, then its queryables, then its tokens (zenoh 1.x,
        hat/p2p_peer/mod.rs `new_transport_unicast_face`), so the other's token means its subscriptions
        are in. This node's own pairs need only the links: its tick-0 round trips proved the rest. Caller
        holds the lock."""
        own = self.node.transport.links()
        members: dict[str, tuple[str, frozenset[str], frozenset[str] | None]] = {}
        if own.kind == "peer":
            members[self.node.name] = (own.session_id, own.peers, None)
        unproven = []
        for n in names:
            kind, session_id, peers, seen = self._links.get(n, ("", "", frozenset(), frozenset()))
            if kind == "peer" and session_id:
                members[n] = (session_id, peers, seen)
            elif kind != "shared":
                unproven.append(n)
        ordered = sorted(members.items())
        unlinked = []
        for i, (a, (id_a, peers_a, seen_a)) in enumerate(ordered):
            for b, (id_b, peers_b, seen_b) in ordered[i + 1 :]:
                linked = id_b in peers_a and id_a in peers_b
                declared = seen_a is None or seen_b is None or (b in seen_a and a in seen_b)
                if not (linked and declared):
                    unlinked.append((a, b))
        return unlinked, unproven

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
        clock = bw.Clock(
            stamp_ns=stamp_ns, tick=tick, period_s=self.period_s, lockstep=True, published=self.node.published_seqs()
        )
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
            if not self.node.arrivals.wait_enqueued(pid, published, LOST_INPUT_S):
                self.node.warn("barrier", f"lockstep: outputs announced for tick {tick} did not arrive")
        for name in missing:
            self.late[name] = self.late.get(name, 0) + 1
            self.node.warn(
                f"late:{name}",
                f"lockstep: no ack from '{name}' for tick {tick} within {self.timeout_s:.1f} s; stepping on",
            )
        return missing
