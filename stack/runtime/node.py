"""The Node base: one process's presence on the graph, put together from parts with one job each.

transport (stack/runtime/transport.py: Zenoh, or in-memory for tests and one-process stacks) ·
pub/sub (pubsub.py) · worker (worker.py: queues, timers, spin) · lockstep participant (lockstep.py:
sim time, ticks, acks) · parameter server (paramserver.py) · status, logs, warnings (status.py).
Handlers never run on the transport's threads: its callbacks only append to a bounded
per-subscription queue, and the node's single worker (the thread that calls `run()`) executes
handlers in arrival order.
"""

from __future__ import annotations

import logging
import os
import signal
import time
from collections.abc import Callable
from typing import Any

from stack.msgs import NODE_TOPICS, key_expr, lookup_topic, message_class
from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.arrivals import Arrivals
from stack.runtime.guards import Bounds, ClockGuard, SeqGuard
from stack.runtime.keys import ALIVE, LOCKSTEP, PARAM, PARAM_SET, SERVICE
from stack.runtime.lockstep import STALL_S, LockstepParticipant
from stack.runtime.params import NoParams, ParamSet
from stack.runtime.paramserver import ParamServer, answer_json
from stack.runtime.pubsub import RawPublisher, Received, Subscription, TypedPublisher
from stack.runtime.session import ZenohSettings
from stack.runtime.status import FailureLog, RateLimitedWarning, StatusReporter, TopicLogHandler
from stack.runtime.transport import Handle, Transport, undeclare_quietly
from stack.runtime.unique import DuplicateNode, ensure_unique
from stack.runtime.worker import Worker

__all__ = ["ALIVE", "LOCKSTEP", "PARAM", "PARAM_SET", "SERVICE", "STALL_S", "Node", "RateLimitedWarning",
           "Received", "install_signal_handlers"]

STATUS_PERIOD_S = 1.0


class Node:
    """Base class of every Bushwhack process. Subclasses set `module` and `Params`, and declare
    their publishers/subscriptions in `setup()`. `transport`: a session of the node's own (it closes
    it), e.g. `MemoryBus().session()`; default a Zenoh session from the settings."""

    module: str = "node"
    Params: type = NoParams
    params_section: str | None = None  # read only this top-level section of the parameter file
    drives_clock: bool = False  # the simulator / player: publishes sim/clock, never acknowledges it
    stall_s: float = STALL_S  # see reported_state()

    def __init__(self, name: str | None = None, *, robot: str | None = None, params_file: str | None = None,
                 overrides: dict[str, Any] | None = None, zenoh_settings: ZenohSettings | None = None,
                 zenoh_config: str | None = None, lockstep: bool | None = None,
                 after: list[str] | None = None, time_source: str | None = None, transport: Transport | None = None):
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
        self.warnings = RateLimitedWarning(self.log)
        self.failures = FailureLog(self.log, self.warnings)
        self.params = ParamSet(self.Params, params_file, overrides, self.params_section)
        self.publisher_id = (os.getpid() * 2654435761 + id(self)) & 0xFFFFFFFF
        self.lifecycle = "starting"
        self.bounds = Bounds()
        self.clock_guard, self.seq_guard = ClockGuard(self.bounds), SeqGuard(self.bounds)
        self.worker = Worker(self.failures.report)
        self._closed = False
        self._subs: list[Subscription] = []
        self._pubs: dict[str, RawPublisher] = {}
        self._handles: list[Handle] = []
        self._tokens: list[Handle] = []
        if transport is None:
            from stack.runtime.zenoh_transport import ZenohTransport  # only a Zenoh node pays for zenoh

            transport = ZenohTransport.open(zenoh_settings, zenoh_config, identity=self.name)
        self.transport = transport
        self.arrivals = Arrivals(self.seq_guard, transport.intersects)
        try:
            ensure_unique(transport, self.key(f"{ALIVE}/{self.name}"), f"node '{self.name}' in namespace "
                          f"'{self.robot}'", time.monotonic())
        except DuplicateNode:
            transport.close()
            raise
        log_pub, status_pub = self.publisher(f"{self.name}/log"), self.publisher(f"{self.name}/status")
        self._event_pub = self.publisher(f"{self.name}/node_event")
        ack_pub = self.publisher(f"{self.name}/ack") if self.lockstep else None
        self.participant = LockstepParticipant(
            self.name, lockstep=self.lockstep, after=self.after, clock_guard=self.clock_guard, arrivals=self.arrivals,
            on_tick=self.on_tick, ack=ack_pub.publish if ack_pub else None, published_seqs=self.published_seqs,
            handler_time=self.worker.take_handler_time, failures=self.failures, warnings=self.warnings, log=self.log)
        if self.lockstep:
            self.worker.after_delivery = self.participant.after_delivery
        self.log.addHandler(TopicLogHandler(self.name, log_pub.publish, self.now_ns, lambda: not self._closed))
        self.log.setLevel(logging.INFO)
        if (self.time_source == "sim" or self.lockstep) and not self.drives_clock:
            self.subscribe("sim/clock", self.participant.on_clock, queue="fifo", depth=4096)
        for dep in self.after:
            self.subscribe(f"{dep}/ack", self.participant.on_dep_ack, queue="fifo", depth=4096)
        if self.after and self.lockstep:
            self.watch_alive(self.participant.on_dep_token, LOCKSTEP)
        self.param_server = ParamServer(self.params, self.name, publish_event=self.publisher(
            f"{self.name}/param_event").publish, now_ns=self.now_ns, on_change=self.on_param_change, log=self.log)
        for handle in self.param_server.serve(transport, self.key, self.submit):
            self.own(handle)
        self.status_reporter = StatusReporter(self.name, self.module, status_pub.publish, self.now_ns,
                                              self.reported_state, lambda: [*self._subs, *(
                                                  p for p in self._pubs.values() if p is not status_pub)])
        self.every(STATUS_PERIOD_S, self.status_reporter.report)
        try:
            self.setup()
        except BaseException:
            # Zenoh runs each callback on a (non-daemon) thread of its own: a node that fails to start
            # must still undeclare everything, or those threads keep the process from exiting.
            self._closed = True
            self._release()
            raise
        self._tokens.append(transport.token(self.key(f"{ALIVE}/{self.name}")))
        if self.lockstep:
            self._tokens.append(transport.token(self.key(f"{LOCKSTEP}/{self.name}")))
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
            self._pubs[key] = TypedPublisher(self.transport, key, message_class(spec.type), path, self.now_ns,
                                             self.publisher_id)
        return self._pubs[key]  # type: ignore[return-value]

    def raw_publisher(self, key: str, encoding: str) -> RawPublisher:
        """Publisher for an arbitrary key expression and encoding (payloads already serialised)."""
        if key not in self._pubs:
            self._pubs[key] = RawPublisher(self.transport, key, encoding, self.now_ns, self.publisher_id)
        return self._pubs[key]

    def subscribe(self, topic: str, handler: Callable[[Any, Received], None], *, queue: str | None = None,
                  depth: int | None = None, raw: bool = False) -> Subscription:
        """Subscribe a catalog topic; with raw=True, any key expression (wildcards allowed) and the
        handler gets the payload bytes plus Received (key, header, receipt time, encoding)."""
        if raw:
            key, cls, label, policy, depth = topic, None, topic, queue or "fifo", depth or 1024
        else:
            label, key = self._resolve(topic)
            spec = lookup_topic(label)
            cls, policy, depth = message_class(spec.type), queue or spec.queue, depth or spec.depth
        sub = Subscription(self.transport, key, cls, handler, policy, depth, label, arrivals=self.arrivals,
                           warnings=self.warnings, wake=self.worker.wake)
        self._subs.append(sub)
        self.arrivals.subscribed(key)
        return sub

    def watch_alive(self, handler: Callable[[str, bool], None], which: str = ALIVE) -> None:
        """Call handler(node_name, alive) on the worker whenever a node's liveliness token appears or
        disappears in this namespace (tokens already present are reported at once)."""
        prefix = self.key(f"{which}/")
        self.own(self.transport.watch_tokens(prefix + "*", lambda key, alive: self.submit(
            lambda: handler(key[len(prefix):], alive))))

    def service(self, name: str, handler: Callable[[dict], dict]) -> None:
        """A JSON request/reply service at bw/<robot>/<node>/@srv/<name>, handled on the worker."""
        self.own(self.transport.queryable(self.key(f"{self.name}/{SERVICE}/{name}"),
                                          lambda query: self.submit(lambda: answer_json(query, handler))))

    def event(self, kind: int, detail: str = "", *, about: str | None = None, pid: int | None = None,
              **fields: Any) -> None:
        """A NodeEvent on this node's node_event topic: about itself, or (a launcher) about module `about`."""
        self._event_pub.publish(bw.NodeEvent(stamp_ns=self.now_ns(), node=about or self.name, kind=kind,
                                             detail=detail, pid=os.getpid() if pid is None else pid, **fields))

    def own(self, handle: Handle) -> Handle:
        """Undeclare `handle` (something declared on this node's transport) when the node closes."""
        self._handles.append(handle)
        return handle

    @property
    def session(self) -> Any:
        """The zenoh.Session under a Zenoh transport (tests forge traffic with it), else None."""
        return getattr(self.transport, "session", None)

    # ----- clock, lockstep, parameters, warnings ---------------------------------------------
    def now_ns(self) -> int:
        """Sim time when the clock drives this node, wall time otherwise."""
        return self.participant.sim_ns if self.time_source == "sim" else time.time_ns()

    def now(self) -> float:
        return self.now_ns() * 1e-9

    def received_stamp(self, stamp_ns: int, max_ahead_s: float = 1.0) -> int:
        """A message stamp as a staleness guard should age it: a stamp more than `max_ahead_s` ahead of
        this node's clock at receipt counts as receipt time + max_ahead_s, so a future stamp (forged or
        skewed) cannot keep stale input looking fresh."""
        return min(stamp_ns, self.now_ns() + int(max_ahead_s * 1e9))

    def has_seen(self, publisher_id: int, published: list) -> bool:
        """True when every listed (key, seq) this node subscribes to has been handled."""
        return self.arrivals.has_seen(publisher_id, published)

    def wait_enqueued(self, publisher_id: int, published: list, timeout_s: float) -> bool:
        """Block until the listed messages have arrived in this node's queues (for the lockstep clock)."""
        return self.arrivals.wait_enqueued(publisher_id, published, timeout_s)

    def published_seqs(self) -> list[bw.PublishedSeq]:
        """Last sequence number of each module topic this node has published (for barriers)."""
        per_node = {self.key(f"{self.name}/{t}") for t in NODE_TOPICS}
        return [bw.PublishedSeq(key=p.key, seq=p.seq) for p in self._pubs.values() if p.seq and p.key not in per_node]

    @property
    def p(self) -> Any:
        """The current parameter values (a dataclass instance)."""
        return self.params.values

    def set_param(self, name: str, value: Any, source: str = "local") -> tuple[bool, str]:
        """Validate, apply, run the hook and publish the event. Returns (ok, reason)."""
        return self.param_server.set(name, value, source)

    def warn(self, key: str, message: str) -> None:
        """A warning rate-limited per `key` (one per 5 s, with the count of those suppressed)."""
        self.warnings.warn(key, message)

    # ----- worker ------------------------------------------------------------------------------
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

    # ----- status and shutdown -----------------------------------------------------------------
    def reported_state(self) -> str:
        """The lifecycle state, or "stalled": a lockstep tick has waited `stall_s` without being handled."""
        return "stalled" if self.lifecycle == "running" and self.participant.stalled(self.stall_s) else self.lifecycle

    def stats(self) -> dict[str, dict[str, int]]:
        """Per-subscription counters (received, dropped, decode_errors, rejected, handled)."""
        return {s.label: s.counters() for s in self._subs}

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
        except Exception:  # the transport is already gone: nothing to tell
            pass
        self._closed = True
        self._release()

    def _release(self) -> None:
        """Undeclare tokens, subscriptions, queryables and publishers, then close the transport."""
        for handle in self._tokens:
            undeclare_quietly(handle)
        for sub in self._subs:
            sub.close()
        for handle in self._handles:
            undeclare_quietly(handle)
        for pub in self._pubs.values():
            pub.close()
        self.transport.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.close()


def _env_bool(name: str) -> bool:
    return os.environ.get(name, "").lower() in ("1", "true", "yes", "on")


def install_signal_handlers(node: Node) -> None:
    """SIGINT/SIGTERM → stop the worker; `run()` then returns and the caller closes the node."""
    def handler(signum: int, frame: object) -> None:
        node.stop()
    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
