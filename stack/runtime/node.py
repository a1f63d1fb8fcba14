"""The Node base: one process's presence on the Zenoh graph.

A node owns a session, typed publishers and subscribers for the catalog's topics, a parameter set
served over a queryable, a liveliness token, a periodic status, logs published as foxglove.Log,
and the clock (wall or sim, lockstep acknowledgements). Handlers never run on Zenoh's threads:
Zenoh callbacks only append to a bounded per-subscription queue, and the node's single worker
(the thread that calls `run()`) executes handlers in arrival order.
"""

from __future__ import annotations

import heapq
import itertools
import json
import logging
import os
import queue
import signal
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import zenoh
from google.protobuf.message import DecodeError, Message

from stack.msgs import NODE_TOPICS, encoding_for, key_expr, lookup_topic, message_class
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs.checks import InsaneMessage
from stack.runtime.guards import Bounds, ClockGuard, Rejected, SeqGuard, check_ack, node_of_ack_key
from stack.runtime.params import NoParams, ParamSet, to_json
from stack.runtime.session import ZenohSettings, load_settings, open_session
from stack.runtime.unique import DuplicateNode, ensure_unique
from stack.runtime.wire import HEADER_SIZE, Header, pack_header, unpack_header

ALIVE = "@alive"
LOCKSTEP = "@lockstep"
PARAM = "@param"
PARAM_SET = "@param/set"
SERVICE = "@srv"
STATUS_PERIOD_S = 1.0
STALL_S = 5.0  # a lockstep tick pending this long without being handled: the node reports "stalled"
# Lockstep: an input counts as lost only when every announcement of its tick (the clock, the upstream acks)
# has been here this long without it. Outputs go out before the announcement naming them, so only thread
# scheduling separates their arrival; a slow upstream (its ack not in yet) is waited for, never "lost".
LOST_INPUT_S = 5.0


class RateLimitedWarning:
    """At most one warning per key every `period_s`, with a count of the suppressed ones."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0):
        self.logger, self.period_s = logger, period_s
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, message: str) -> None:
        now = time.monotonic()
        if now - self._last.get(key, -1e9) >= self.period_s:
            extra = self._suppressed.pop(key, 0)
            self._last[key] = now
            self.logger.warning(message + (f" ({extra} more suppressed)" if extra else ""))
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1


class Received:
    """What a handler gets besides the decoded message."""

    __slots__ = ("key", "header", "receipt_ns", "encoding")

    def __init__(self, key: str, header: Header | None, receipt_ns: int, encoding: str):
        self.key, self.header, self.receipt_ns, self.encoding = key, header, receipt_ns, encoding


class Subscription:
    def __init__(self, node: Node, key: str, cls: type[Message] | None, handler: Callable, queue: str,
                 depth: int, label: str):
        self.node, self.key, self.cls, self.handler = node, key, cls, handler
        self.queue_policy, self.label = queue, label
        self.items: deque = deque(maxlen=max(1, depth))
        self.received = self.dropped = self.decode_errors = self.handled = self.rejected = 0
        self._last_count, self._rate = 0, 0.0
        self.expected_encoding = encoding_for(cls) if cls is not None else None
        self.exact = "*" not in key
        self.zsub = node.session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: zenoh.Sample) -> None:  # Zenoh thread: enqueue only
        # One Zenoh thread per subscription calls this, so the deque needs no lock; the wake-up token
        # goes through a C-level SimpleQueue, the cheapest cross-thread hand-off CPython has.
        node = self.node
        att = sample.attachment
        raw_att = att.to_bytes() if att is not None else None
        header = unpack_header(raw_att)
        if len(self.items) == self.items.maxlen:
            self.dropped += 1
        self.received += 1
        k = (self.key if self.exact else str(sample.key_expr), header.publisher_id) if header is not None else None
        problem = None
        if raw_att is not None and header is None:
            problem = f"attachment of {len(raw_att)} bytes is not a {HEADER_SIZE}-byte Bushwhack header"
        elif k is not None and not node.seq_guard.plausible(k[0], k[1], header.seq):
            problem = "header sequence number beyond what its publisher can have sent"
        if problem is not None:
            # a forged or corrupt header must not satisfy (or block) any lockstep barrier; a typed input
            # drops the message (the reason takes the header's place), the recorder (raw) keeps it
            self.items.append((time.time_ns(), sample, header if self.cls is None else problem))
            node._wakeups.put(self)
            return
        self.items.append((time.time_ns(), sample, header))
        if k is not None:
            if header.seq > node._seq_enqueued.get(k, 0):
                node._seq_enqueued[k] = header.seq
                if node._seq_waiters:
                    with node._seq_cond:
                        node._seq_cond.notify_all()
        node._wakeups.put(self)

    def deliver(self, receipt_ns: int, sample: zenoh.Sample, header: Header | None) -> None:  # worker thread
        if isinstance(header, str):  # marked on arrival (see _on_sample)
            self.reject(str(sample.key_expr), header)
            return
        payload = sample.payload.to_bytes()
        encoding = str(sample.encoding)
        info = Received(self.key if self.exact else str(sample.key_expr), header, receipt_ns, encoding)
        if header is not None:
            k = (info.key, header.publisher_id)
            if header.seq > self.node._seq_handled.get(k, 0):
                self.node._seq_handled[k] = header.seq
        if self.cls is None:
            self.handler(payload, info)
            self.handled += 1
            return
        if encoding != self.expected_encoding:
            self.decode_errors += 1
            self.node._warn.warn(f"type:{self.key}", f"dropped message on '{info.key}': encoding "
                                 f"'{encoding}', expected '{self.expected_encoding}'")
            return
        msg = self.cls()
        try:
            msg.ParseFromString(payload)
        except (DecodeError, ValueError, RuntimeError) as e:
            self.decode_errors += 1
            self.node._warn.warn(f"decode:{self.key}", f"dropped malformed {self.cls.DESCRIPTOR.full_name} on "
                                 f"'{info.key}' ({len(payload)} bytes): {e}")
            return
        try:
            self.handler(msg, info)
        except (ValueError, OverflowError) as e:  # Rejected, or a value the handler could not take
            self.reject(info.key, str(e) if isinstance(e, (Rejected, InsaneMessage)) else f"{type(e).__name__}: {e}")
            return
        self.handled += 1

    def reject(self, key: str, reason: str) -> None:
        """Count a message that decoded but is not sane; one warning per topic per period."""
        self.rejected += 1
        self.node._warn.warn(f"rejected:{self.key}", f"rejected message on '{key}': {reason} "
                             f"({self.rejected} rejected on {self.label})")

    def drain(self) -> int:
        """Handle every message still queued (e.g. at shutdown, after the worker stopped); returns how many."""
        n = 0
        while self.items:
            receipt_ns, sample, header = self.items.popleft()
            self.deliver(receipt_ns, sample, header)
            n += 1
        return n

    def stats(self, dt: float) -> bw.TopicStats:
        rate = (self.received - self._last_count) / dt if dt > 0 else 0.0
        self._last_count = self.received
        return bw.TopicStats(topic=self.label, publisher=False, count=self.received, rate_hz=rate,
                             dropped=self.dropped, decode_errors=self.decode_errors + self.rejected)

    def close(self) -> None:
        try:
            self.zsub.undeclare()
        except zenoh.ZError:
            pass


def _congestion(node: Node) -> zenoh.CongestionControl:
    """Lockstep: a publisher waits for room in a full transmit queue rather than drop (Zenoh's default):
    under heavy load a slow reader (the recorder) backed the simulator's queue up, and the dropped
    samples held that reader's ticks (and were missing from its log). Realtime nodes keep dropping."""
    return zenoh.CongestionControl.BLOCK if node.lockstep_requested else zenoh.CongestionControl.DROP


class TypedPublisher:
    """Publishes one message type on one key; stamps and sequence-numbers every message."""

    def __init__(self, node: Node, key: str, cls: type[Message], label: str):
        self.node, self.key, self.cls, self.label = node, key, cls, label
        self.seq = 0
        self.count, self._last_count = 0, 0
        self.pub = node.session.declare_publisher(key, encoding=zenoh.Encoding(encoding_for(cls)),
                                                  congestion_control=_congestion(node))

    def publish(self, msg: Message, stamp_ns: int | None = None) -> int:
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.label} takes {self.cls.DESCRIPTOR.full_name}, got {type(msg).__name__}")
        self.publish_bytes(msg.SerializeToString(), stamp_ns)
        return self.seq

    def publish_bytes(self, payload: bytes, stamp_ns: int | None = None) -> None:
        self.seq += 1
        stamp = self.node.now_ns() if stamp_ns is None else stamp_ns
        self.pub.put(payload, attachment=pack_header(stamp, self.seq, self.node.publisher_id))
        self.count += 1

    def stats(self, dt: float) -> bw.TopicStats:
        rate = (self.count - self._last_count) / dt if dt > 0 else 0.0
        self._last_count = self.count
        return bw.TopicStats(topic=self.label, publisher=True, count=self.count, rate_hz=rate)

    def close(self) -> None:
        try:
            self.pub.undeclare()
        except zenoh.ZError:
            pass


class RawPublisher:
    """Publishes pre-encoded payloads on any key with a given encoding (the MCAP player, bridges)."""

    def __init__(self, node: Node, key: str, encoding: str):
        self.node, self.key, self.encoding, self.label = node, key, encoding, key
        self.seq = 0
        self.count, self._last_count = 0, 0
        self.pub = node.session.declare_publisher(key, encoding=zenoh.Encoding(encoding),
                                                  congestion_control=_congestion(node))

    def publish_bytes(self, payload: bytes, stamp_ns: int | None = None) -> None:
        self.seq += 1
        stamp = self.node.now_ns() if stamp_ns is None else stamp_ns
        self.pub.put(payload, attachment=pack_header(stamp, self.seq, self.node.publisher_id))
        self.count += 1

    stats = TypedPublisher.stats
    close = TypedPublisher.close


class _ZenohLogHandler(logging.Handler):
    """Python logging → foxglove.Log on the node's log topic."""

    LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4, logging.CRITICAL: 5}

    def __init__(self, node: Node):
        super().__init__(level=logging.INFO)
        self.node = node
        self._cls = message_class("foxglove.Log")
        self._busy = threading.local()

    def emit(self, record: logging.LogRecord) -> None:
        if getattr(self._busy, "on", False) or self.node._closed:
            return
        self._busy.on = True
        try:
            stamp = self.node.now_ns()
            msg = self._cls(message=record.getMessage(), name=self.node.name, file=record.pathname,
                            line=record.lineno, level=self.LEVELS.get(record.levelno, 2))
            msg.timestamp.FromNanoseconds(stamp)
            self.node._log_pub.publish(msg, stamp)
        except Exception:  # logging must never take the node down
            pass
        finally:
            self._busy.on = False


class Node:
    """Base class of every Bushwhack process. Subclasses set `module` and `Params`, and declare
    their publishers/subscriptions in `setup()`."""

    module: str = "node"
    Params: type = NoParams
    params_section: str | None = None  # read only this top-level section of the parameter file
    drives_clock: bool = False  # the simulator / player: publishes sim/clock, never acknowledges it
    stall_s: float = STALL_S  # see reported_state()

    def __init__(self, name: str | None = None, *, robot: str | None = None, params_file: str | None = None,
                 overrides: dict[str, Any] | None = None, zenoh_settings: ZenohSettings | None = None,
                 zenoh_config: str | None = None, lockstep: bool | None = None,
                 after: list[str] | None = None, time_source: str | None = None):
        env = os.environ
        self.name = name or env.get("BW_NODE") or self.module
        self.robot = robot or env.get("BW_ROBOT", "warthog")
        self.lockstep = _env_bool("BW_LOCKSTEP") if lockstep is None else lockstep
        self.lockstep_requested = self.lockstep  # a clock driver runs the lockstep instead of joining it
        if self.drives_clock:
            self.lockstep = False
        self.after = list(after) if after is not None else [a for a in env.get("BW_AFTER", "").split(",") if a]
        self.time_source = time_source or env.get("BW_TIME", "sim" if self.lockstep else "wall")
        self.log = logging.getLogger(f"bw.{self.name}")
        self._warn = RateLimitedWarning(self.log)
        self.params = ParamSet(self.Params, params_file, overrides, self.params_section)
        self.publisher_id = (os.getpid() * 2654435761 + id(self)) & 0xFFFFFFFF
        self.started_wall = time.monotonic()
        self.lifecycle = "starting"
        self._wakeups: queue.SimpleQueue = queue.SimpleQueue()  # arrival-ordered tokens: Subscription | job
        self._seq_cond = threading.Condition()
        self._seq_waiters = 0
        self._subs: list[Subscription] = []
        self._subscribed_keys: set[str] = set()
        self._key_match_cache: dict[str, bool] = {}
        self._pubs: dict[str, TypedPublisher] = {}
        self._jobs: deque = deque()
        self._timers: list[tuple[float, int, float, Callable[[], None]]] = []
        self._timer_ids = itertools.count()
        self._stopping = False  # a plain flag: stop() runs in signal handlers, which must not take locks
        self._closed = False
        self._sim_ns = 0
        self._tick_pending: deque = deque()  # (tick, stamp, clock publisher, announced seqs, receipt wall ns)
        self._handler_s = 0.0  # time in handlers since the last ack (see _run_ready_ticks)
        self._item_t0 = time.perf_counter()  # when the running handler started
        self._last_tick_done = -1
        self._forced_ticks: set[int] = set()
        self._announced: tuple[int, float] = (-1, 0.0)  # (tick, when its last announcement came in)
        self._last_ack: bw.TickAck | None = None
        self._acked: dict[str, tuple[int, int, list]] = {}  # dep → (tick, publisher id, published seqs)
        self.bounds = Bounds()
        self.clock_guard = ClockGuard(self.bounds)
        self.seq_guard = SeqGuard(self.bounds)
        self._progress_at = time.monotonic()  # last lockstep tick handled (for the "stalled" state)
        self._stalled_reported = False
        self._failures_seen: set[str] = set()
        self._seq_enqueued: dict[tuple[str, int], int] = {}
        self._seq_handled: dict[tuple[str, int], int] = {}
        self._zobjects: list[Any] = []
        self._last_status = time.monotonic()
        self.session = open_session(zenoh_settings or load_settings(zenoh_config, identity=self.name))
        try:
            ensure_unique(self.session, self.key(f"{ALIVE}/{self.name}"), f"node '{self.name}' in namespace "
                          f"'{self.robot}'", time.monotonic())
        except DuplicateNode:
            self.session.close()
            raise
        self._log_pub = self.publisher(f"{self.name}/log")
        self._status_pub = self.publisher(f"{self.name}/status")
        self._param_pub = self.publisher(f"{self.name}/param_event")
        self._event_pub = self.publisher(f"{self.name}/node_event")
        self._ack_pub = self.publisher(f"{self.name}/ack") if self.lockstep else None
        self.log.addHandler(_ZenohLogHandler(self))
        self.log.setLevel(logging.INFO)
        self._deps_gone: set[str] = set()  # `after` nodes whose lockstep token went away (exited): not waited for
        if self.after and self.lockstep:
            self.watch_alive(self._on_dep_token, LOCKSTEP)
        self._zobjects.append(self.session.declare_queryable(self.key(f"{self.name}/{PARAM}"), self._on_param_query))
        # Setting is a key of its own so access control can grant reading to all and setting to the operator.
        self._zobjects.append(self.session.declare_queryable(self.key(f"{self.name}/{PARAM_SET}"), self._on_param_set))
        self.every(STATUS_PERIOD_S, self._publish_status)
        self._token = self._lock_token = None
        try:
            self.setup()
        except BaseException:
            # Zenoh runs each callback on a (non-daemon) thread of its own: a node that fails to start
            # must still undeclare everything, or those threads keep the process from exiting.
            self._closed = True
            self._release()
            raise
        # Clock and upstream acks are subscribed after setup()'s data subscriptions: Zenoh passes one
        # session's declarations on in order, so a publisher that reaches us with tick 0's clock (or ack)
        # also knows our data subscriptions, and the tick-0 handshake proves those routes too.
        if (self.time_source == "sim" or self.lockstep) and not self.drives_clock:
            self.subscribe("sim/clock", self._on_clock, queue="fifo", depth=4096)
        for dep in self.after:
            self.subscribe(f"{dep}/ack", self._on_dep_ack, queue="fifo", depth=4096)
        self._token = self.session.liveliness().declare_token(self.key(f"{ALIVE}/{self.name}"))
        self._lock_token = (self.session.liveliness().declare_token(self.key(f"{LOCKSTEP}/{self.name}"))
                            if self.lockstep else None)
        self.lifecycle = "running"
        self.event(bw.NodeEvent.ALIVE, f"module {self.module}, pid {os.getpid()}")

    # ----- to override -------------------------------------------------------------------------
    def setup(self) -> None:
        """Declare publishers, subscriptions and timers."""

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        """Lockstep: handle sim tick `tick` (all inputs stamped up to it have been handled)."""

    def on_param_change(self, name: str, old: Any, new: Any) -> None:
        """An accepted parameter change; raise ValueError to refuse it (the change is rolled back)."""

    def on_shutdown(self) -> None:
        """Called on the worker before the session closes."""

    # ----- topics ------------------------------------------------------------------------------
    def key(self, path: str) -> str:
        module, _, topic = path.partition("/")
        return key_expr(self.robot, module, topic)

    def _resolve(self, topic: str) -> tuple[str, str]:
        path = topic if "/" in topic else f"{self.module}/{topic}"
        return path, self.key(path)

    def publisher(self, topic: str) -> TypedPublisher:
        """Publisher for a catalog topic ('wheel_cmd' = this module's, or 'control/wheel_cmd')."""
        path, key = self._resolve(topic)
        if key not in self._pubs:
            spec = lookup_topic(path)
            self._pubs[key] = TypedPublisher(self, key, message_class(spec.type), path)
        return self._pubs[key]

    def raw_publisher(self, key: str, encoding: str) -> RawPublisher:
        """Publisher for an arbitrary key expression and encoding (payloads already serialised)."""
        if key not in self._pubs:
            self._pubs[key] = RawPublisher(self, key, encoding)
        return self._pubs[key]

    def watch_alive(self, handler: Callable[[str, bool], None], which: str = ALIVE) -> None:
        """Call handler(node_name, alive) on the worker whenever a node's liveliness token appears or
        disappears in this namespace (tokens already present are reported at once)."""
        prefix = self.key(f"{which}/")

        def on_token(sample: zenoh.Sample) -> None:  # Zenoh thread
            name = str(sample.key_expr)[len(prefix):]
            alive = sample.kind == zenoh.SampleKind.PUT
            self._submit(lambda: handler(name, alive))
        self._zobjects.append(self.session.liveliness().declare_subscriber(prefix + "*", on_token, history=True))

    def subscribe(self, topic: str, handler: Callable[[Any, Received], None], *, queue: str | None = None,
                  depth: int | None = None, raw: bool = False) -> Subscription:
        """Subscribe a catalog topic; with raw=True, any key expression (wildcards allowed) and the
        handler gets the payload bytes plus Received (key, header, receipt time, encoding)."""
        if raw:
            sub = Subscription(self, topic, None, handler, queue or "fifo", depth or 1024, topic)
        else:
            path, key = self._resolve(topic)
            spec = lookup_topic(path)
            sub = Subscription(self, key, message_class(spec.type), handler, queue or spec.queue,
                               depth or spec.depth, path)
        self._subs.append(sub)
        self._subscribed_keys.add(sub.key)
        self._key_match_cache.clear()
        return sub

    def service(self, name: str, handler: Callable[[dict], dict]) -> None:
        """A JSON request/reply service at bw/<robot>/<node>/@srv/<name>, handled on the worker."""
        def on_query(query: zenoh.Query) -> None:
            self._submit(lambda: self._answer(query, handler))
        self._zobjects.append(self.session.declare_queryable(self.key(f"{self.name}/{SERVICE}/{name}"), on_query))

    def every(self, period_s: float, fn: Callable[[], None]) -> None:
        """Run `fn` on the worker every `period_s` seconds of wall time."""
        heapq.heappush(self._timers, (time.monotonic() + period_s, next(self._timer_ids), period_s, fn))
        self._wakeups.put(None)  # re-evaluate the next deadline

    def event(self, kind: int, detail: str = "") -> None:
        self._event_pub.publish(bw.NodeEvent(stamp_ns=self.now_ns(), node=self.name, kind=kind, detail=detail,
                                             pid=os.getpid()))

    # ----- clock & lockstep ----------------------------------------------------------------------
    def now_ns(self) -> int:
        """Sim time when the clock drives this node, wall time otherwise."""
        return self._sim_ns if self.time_source == "sim" else time.time_ns()

    def now(self) -> float:
        return self.now_ns() * 1e-9

    def received_stamp(self, stamp_ns: int, max_ahead_s: float = 1.0) -> int:
        """A message stamp as a staleness guard should age it: a stamp more than `max_ahead_s` ahead of
        this node's clock at receipt counts as receipt time + max_ahead_s, so a future stamp (forged or
        skewed) cannot keep stale input looking fresh."""
        return min(stamp_ns, self.now_ns() + int(max_ahead_s * 1e9))

    def _on_clock(self, msg: bw.Clock, info: Received) -> None:
        pid = info.header.publisher_id if info.header else 0
        jumps = self.clock_guard.reanchored
        reason = self.clock_guard.check(msg.tick, msg.stamp_ns, pid)
        if reason is None and msg.tick > self._last_tick_done:
            reason = self.seq_guard.check_published(pid, msg.published)
        if reason is not None:
            raise Rejected(f"clock {reason}")
        if self.clock_guard.reanchored != jumps:
            self.log.warning("clock jumped to tick %d (stamp %d ns), %d clocks in a row from one publisher: "
                             "following it", msg.tick, msg.stamp_ns, self.bounds.reanchor_after)
        self._sim_ns = max(self._sim_ns, msg.stamp_ns)
        if not self.lockstep:
            return
        if msg.tick <= self._last_tick_done:
            # the coordinator re-sends a clock whose ack it missed: acknowledge again, don't redo the work
            if msg.tick == self._last_tick_done and self._last_ack is not None:
                self._ack_pub.publish(self._last_ack, self._last_ack.stamp_ns)
            return
        if any(t == msg.tick for t, *_ in self._tick_pending):
            # Re-sent: the coordinator is still waiting for someone, most often a slow upstream node (its
            # ack not in yet), which is simply waited for. Only an input still missing LOST_INPUT_S after
            # every announcement of the tick came in was lost: handle the tick without it (and warn).
            tick, since = self._announced
            if (self._tick_pending[0][0] == msg.tick == tick and msg.tick not in self._forced_ticks
                    and time.monotonic() - since >= LOST_INPUT_S):
                self._forced_ticks.add(msg.tick)
                self._warn.warn("lost-input", f"lockstep: inputs announced for tick {msg.tick} did not arrive; "
                                "handling it without them")
                self._run_ready_ticks()
            return
        if not self._tick_pending:
            self._progress_at = time.monotonic()  # "stalled" counts from when a tick starts waiting
        self._tick_pending.append((msg.tick, msg.stamp_ns, pid, list(msg.published), info.receipt_ns))
        self._run_ready_ticks()

    def _on_dep_ack(self, msg: bw.TickAck, info: Received) -> None:
        dep = node_of_ack_key(info.key)  # the key it came on says whose it is, not the body
        pid = info.header.publisher_id if info.header else 0
        reason = check_ack(msg.tick, self.clock_guard.tick, self.bounds)
        if reason is None and msg.tick > self._acked.get(dep, (-1,))[0]:
            reason = self.seq_guard.check_published(pid, msg.published)
        if reason is not None:
            raise Rejected(f"ack {reason}")
        if msg.tick > self._acked.get(dep, (-1,))[0]:
            self._acked[dep] = (msg.tick, pid, list(msg.published))
        self._run_ready_ticks()

    def _on_dep_token(self, name: str, alive: bool) -> None:
        if name not in self.after:
            return
        if alive:
            self._deps_gone.discard(name)
        else:  # e.g. the mission exited when done: waiting for its acks would hold every later tick
            self._deps_gone.add(name)
            self.log.info("lockstep: '%s' has left; ticks no longer wait for it", name)
            self._run_ready_ticks()

    def has_seen(self, publisher_id: int, published: list, table: dict | None = None) -> bool:
        """True when every listed (key, seq) this node subscribes to has reached `table`
        (default: handled). Keys the node does not subscribe are ignored."""
        table = self._seq_handled if table is None else table
        return all(table.get((p.key, publisher_id), 0) >= p.seq for p in published if self._subscribes(p.key))

    def _subscribes(self, key: str) -> bool:
        """Whether one of this node's subscriptions (exact or wildcard, e.g. the recorder's) covers `key`."""
        hit = self._key_match_cache.get(key)
        if hit is None:
            hit = key in self._subscribed_keys or any(
                zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key)) for pattern in self._subscribed_keys
                if "*" in pattern)
            self._key_match_cache[key] = hit
        return hit

    def wait_enqueued(self, publisher_id: int, published: list, timeout_s: float) -> bool:
        """Block until the listed messages have arrived in this node's queues (for the lockstep clock)."""
        deadline = time.monotonic() + timeout_s
        with self._seq_cond:
            self._seq_waiters += 1
            try:
                while not self.has_seen(publisher_id, published, self._seq_enqueued):
                    remaining = deadline - time.monotonic()
                    if remaining <= 0:
                        return False
                    self._seq_cond.wait(min(remaining, 0.05))
            finally:
                self._seq_waiters -= 1
        return True

    def published_seqs(self) -> list[bw.PublishedSeq]:
        """Last sequence number of each module topic this node has published (for barriers)."""
        per_node = {self.key(f"{self.name}/{t}") for t in NODE_TOPICS}
        return [bw.PublishedSeq(key=p.key, seq=p.seq) for p in self._pubs.values()
                if p.seq and p.key not in per_node]

    def _run_ready_ticks(self) -> None:
        while self._tick_pending:
            tick, stamp, clock_pid, clock_published, clock_received_ns = self._tick_pending[0]
            forced = tick in self._forced_ticks
            deps = [self._acked.get(d, (-1, 0, [])) for d in self.after if d not in self._deps_gone]
            if any(dep_tick < tick for dep_tick, _, _ in deps):
                return  # an upstream node has not finished this tick: wait for it, however long it takes
            if not forced and not (self.has_seen(clock_pid, clock_published)
                                   and all(self.has_seen(pid, published) for _, pid, published in deps)):
                if self._announced[0] != tick:  # all announced; what they name is on its way (see LOST_INPUT_S)
                    self._announced = (tick, time.monotonic())
                return
            self._tick_pending.popleft()
            self._forced_ticks.discard(tick)
            ready_ns = time.time_ns()
            t0 = time.perf_counter()
            self._progress_at = time.monotonic()
            try:
                if tick > 0:  # tick 0 is the coordinator's handshake: acknowledged, not handled
                    self.on_tick(tick, stamp)
            except Exception as e:
                self._failure("on_tick", f"on_tick({tick}) failed", e)
            now = time.perf_counter()
            # handler time since the previous ack: finished handlers plus the running one so far (the
            # running one's remainder counts towards the next ack)
            handler_s = self._handler_s + (now - self._item_t0)
            self._handler_s = -(now - self._item_t0)
            self._last_ack = bw.TickAck(stamp_ns=stamp, tick=tick, node=self.name, compute_s=now - t0,
                                        published=self.published_seqs(), handler_s=handler_s,
                                        clock_received_ns=clock_received_ns, ready_ns=ready_ns)
            self._last_tick_done = tick
            self._ack_pub.publish(self._last_ack, stamp)

    def _deliver(self, sub: Subscription, receipt_ns: int, sample: zenoh.Sample, header: Header | None) -> None:
        sub.deliver(receipt_ns, sample, header)
        if self._tick_pending and sub.handler not in (self._on_clock, self._on_dep_ack):
            self._run_ready_ticks()  # a tick may have been waiting for exactly this message

    # ----- parameters --------------------------------------------------------------------------
    @property
    def p(self) -> Any:
        """The current parameter values (a dataclass instance)."""
        return self.params.values

    def set_param(self, name: str, value: Any, source: str = "local") -> tuple[bool, str]:
        """Validate, apply, run the hook and publish the event. Returns (ok, reason)."""
        try:
            new, old = self.params.propose(name, value)
        except (KeyError, ValueError) as e:
            return False, _reason(e)
        previous = self.params.values
        self.params.commit(new)
        new_value = self.params.get(name)
        try:
            self.on_param_change(name, old, new_value)
        except ValueError as e:
            self.params.commit(previous)
            return False, str(e)
        self._param_pub.publish(bw.ParamEvent(stamp_ns=self.now_ns(), node=self.name, name=name,
                                              old_value_json=to_json(old), new_value_json=to_json(new_value),
                                              source=source))
        self.log.info("parameter %s: %s -> %s (%s)", name, to_json(old), to_json(new_value), source)
        return True, ""

    def _on_param_query(self, query: zenoh.Query) -> None:  # Zenoh thread
        params = _query_params(query)
        op = params.get("op", "list")
        if op in ("list", "get"):
            try:
                body = ({"ok": True, "node": self.name, "params": self.params.as_dict()} if op == "list" else
                        {"ok": True, "node": self.name, "name": params.get("name", ""),
                         "value": self.params.get(params.get("name", ""))})
            except KeyError as e:
                body = {"ok": False, "error": _reason(e)}
            _reply_json(query, body)
            return
        _reply_json(query, {"ok": False, "error": f"op '{op}': {PARAM} lists and gets; set through "
                                                  f"{self.name}/{PARAM_SET}?name=NAME"})

    def _on_param_set(self, query: zenoh.Query) -> None:  # Zenoh thread
        params = _query_params(query)

        def do_set() -> None:
            name = params.get("name", "")
            try:
                value = json.loads(query.payload.to_bytes() if query.payload is not None else b"null")
            except ValueError as e:
                _reply_json(query, {"ok": False, "error": f"value is not JSON: {e}"})
                return
            ok, reason = self.set_param(name, value, source=params.get("source", "service"))
            _reply_json(query, {"ok": ok, "node": self.name, "name": name,
                                **({"value": self.params.get(name)} if ok else {"error": reason})})
        self._submit(do_set)

    def _answer(self, query: zenoh.Query, handler: Callable[[dict], dict]) -> None:
        try:
            request = json.loads(query.payload.to_bytes()) if query.payload is not None else {}
            reply = handler(request)
        except Exception as e:
            reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
        _reply_json(query, reply)

    # ----- worker ------------------------------------------------------------------------------
    def _submit(self, job: Callable[[], None]) -> None:
        self._wakeups.put(job)

    def _next_item(self, timeout: float | None) -> Callable[[], None] | None:
        deadline = None if timeout is None else time.monotonic() + timeout
        while not self._stopping:
            now = time.monotonic()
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
                if deadline is not None and time.monotonic() >= deadline:
                    return None
                continue
            if token is None:
                continue
            if isinstance(token, Subscription):
                if not token.items:
                    continue  # its message was overwritten by a newer one (newest-wins), already handled
                return token
            return token
        return None

    def spin_once(self, timeout: float | None = 0.0) -> bool:
        """Run one queued handler (waiting up to `timeout`); False if nothing ran."""
        item = self._next_item(timeout)
        if item is None:
            return False
        self._item_t0 = t0 = time.perf_counter()
        try:
            if isinstance(item, Subscription):
                receipt, sample, header = item.items.popleft()
                self._deliver(item, receipt, sample, header)
            else:
                item()
        except Exception as e:
            label = item.label if isinstance(item, Subscription) else getattr(item, "__name__", "job")
            self._failure(f"handler:{label}", f"handler for {label} failed", e)
        self._handler_s += time.perf_counter() - t0
        return True

    def _failure(self, key: str, what: str, e: Exception) -> None:
        """A handler or tick that raised: the first one with its traceback, then one line per period."""
        if key not in self._failures_seen:
            self._failures_seen.add(key)
            self.log.exception(what)
        else:
            self._warn.warn(f"failure:{key}", f"{what}: {type(e).__name__}: {e}")

    def process_pending(self) -> int:
        """Run every handler already queued (e.g. after a lockstep wait); returns how many ran."""
        n = 0
        while self.spin_once(0.0):
            n += 1
        return n

    def run(self, duration_s: float | None = None) -> None:
        """The worker loop: handle messages, timers and queries until stopped (or for duration_s)."""
        end = None if duration_s is None else time.monotonic() + duration_s
        while not self._stopping:
            timeout = None if end is None else end - time.monotonic()
            if timeout is not None and timeout <= 0:
                break
            self.spin_once(timeout if timeout is not None else 0.5)

    @property
    def stopping(self) -> bool:
        """True once stop() was called: loops of subclasses (the simulator's) end on it."""
        return self._stopping

    def stop(self) -> None:
        """Ask the worker to stop. Safe from signal handlers (no lock: SimpleQueue.put is reentrant)
        and from other threads."""
        self._stopping = True
        self._wakeups.put(None)

    def _publish_status(self) -> None:
        now = time.monotonic()
        dt, self._last_status = now - self._last_status, now
        msg = bw.NodeStatus(stamp_ns=self.now_ns(), node=self.name, module=self.module, state=self.reported_state(),
                            pid=os.getpid(), uptime_s=now - self.started_wall)
        msg.topics.extend([s.stats(dt) for s in self._subs] +
                          [p.stats(dt) for p in self._pubs.values() if p is not self._status_pub])
        self._status_pub.publish(msg)

    def reported_state(self) -> str:
        """The lifecycle state, or "stalled": a lockstep tick has waited STALL_S without being handled."""
        stalled = (self.lifecycle == "running" and bool(self._tick_pending)
                   and time.monotonic() - self._progress_at > self.stall_s)
        if stalled and not self._stalled_reported:
            self.log.warning("stalled: tick %d waiting for its inputs for more than %.0f s",
                             self._tick_pending[0][0], self.stall_s)
        self._stalled_reported = stalled
        return "stalled" if stalled else self.lifecycle

    def stats(self) -> dict[str, dict[str, int]]:
        """Per-subscription counters (received, dropped, decode_errors, rejected, handled)."""
        return {s.label: {"received": s.received, "dropped": s.dropped, "decode_errors": s.decode_errors,
                          "rejected": s.rejected, "handled": s.handled} for s in self._subs}

    def close(self) -> None:
        """Undeclare everything and close the session."""
        if self._closed:
            return
        self.lifecycle = "stopping"
        try:
            self.on_shutdown()
        except Exception:
            self.log.exception("on_shutdown failed")
        try:
            self.event(bw.NodeEvent.STOPPED, "clean shutdown")
        except zenoh.ZError:
            pass
        self._closed = True
        self._release()

    def _release(self) -> None:
        """Undeclare tokens, subscriptions, queryables and publishers, then close the session."""
        for token in (self._lock_token, self._token):
            if token is not None:
                try:
                    token.undeclare()
                except zenoh.ZError:
                    pass
        for sub in self._subs:
            sub.close()
        for obj in self._zobjects:
            try:
                obj.undeclare()
            except zenoh.ZError:
                pass
        for pub in self._pubs.values():
            pub.close()
        time.sleep(0.05)  # let the last puts leave: closing the session at once can drop them
        self.session.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.close()


def _reason(e: Exception) -> str:
    """The text of an error; a KeyError's str() is the repr of its message (quotes added), so take the
    message itself rather than stripping quotes (that ate the closing quote of "got 'NaN'")."""
    return str(e.args[0]) if isinstance(e, KeyError) and e.args else str(e)


def _env_bool(name: str) -> bool:
    return os.environ.get(name, "").lower() in ("1", "true", "yes", "on")


def _query_params(query: zenoh.Query) -> dict[str, str]:
    return dict(query.parameters)


def _reply_json(query: zenoh.Query, body: dict) -> None:
    try:
        query.reply(query.key_expr, json.dumps(body, default=str).encode(),
                    encoding=zenoh.Encoding("application/json"))
    except zenoh.ZError:
        pass
    finally:
        query.drop()


def install_signal_handlers(node: Node) -> None:
    """SIGINT/SIGTERM → stop the worker; `run()` then returns and the caller closes the node."""
    def handler(signum: int, frame: object) -> None:
        node.stop()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
