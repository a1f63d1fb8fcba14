"""The Node base: one process's presence on the graph, put together from parts with one job each.

Transport port (transport.py: Zenoh, or in-memory) · endpoints and pub/sub (endpoints.py, pubsub.py) ·
worker (worker.py) · lockstep participant (lockstep.py) · parameter server (paramserver.py) · status,
logs and warnings (status.py). Handlers never run on the transport's threads: its callbacks only
queue, and the node's single worker (the thread that calls `run()`) runs handlers in arrival order.
"""

from __future__ import annotations

import contextlib
import logging
import os
import time
from collections.abc import Callable
from typing import Any

from stack.msgs import NODE_TOPICS
from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.arrivals import Arrivals
from stack.runtime.endpoints import Endpoints
from stack.runtime.guards import Bounds, ClockGuard, SeqGuard
from stack.runtime.keys import ALIVE, LOCKSTEP, PARAM, PARAM_SET, SERVICE
from stack.runtime.lockstep import LOST_INPUT_S, STALL_S, LockstepParticipant
from stack.runtime.params import NoParams, ParamSet
from stack.runtime.paramserver import ParamServer
from stack.runtime.pubsub import RawPublisher, Received, Subscription, TypedPublisher
from stack.runtime.session import ZenohSettings
from stack.runtime.status import FailureLog, RateLimitedWarning, StatusReporter
from stack.runtime.transport import Handle, Transport
from stack.runtime.unique import claim_id
from stack.runtime.worker import Worker, WorkerCalls, install_signal_handlers
from stack.runtime.zenoh_transport import ZenohTransport

__all__ = ["ALIVE", "LOCKSTEP", "LOST_INPUT_S", "PARAM", "PARAM_SET", "SERVICE", "STALL_S", "Node"]
__all__ += ["RateLimitedWarning", "Received", "install_signal_handlers"]  # re-exported for module nodes

STATUS_PERIOD_S = 1.0


class Node(WorkerCalls):
    """Base class of every Bushwhack process. Subclasses set `module` and `Params`, and declare
    their publishers/subscriptions in `setup()`. `transport`: a session of the node's own (it closes
    it), e.g. `MemoryBus().session()`; default a Zenoh session from the settings."""

    module: str = "node"
    Params: type = NoParams
    params_section: str | None = None  # read only this top-level section of the parameter file
    drives_clock: bool = False  # the simulator / player: publishes sim/clock, never acknowledges it
    blocks_when_congested: bool = False  # realtime puts drop at a full queue (stale data); lockstep ones block
    stall_s: float = STALL_S  # see reported_state()

    def __init__(
        self,
        name: str | None = None,
        *,
        robot: str | None = None,
        params_file: str | None = None,
        overrides: dict[str, Any] | None = None,
        zenoh_settings: ZenohSettings | None = None,
        zenoh_config: str | None = None,
        lockstep: bool | None = None,
        after: list[str] | None = None,
        time_source: str | None = None,
        transport: Transport | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        env = os.environ
        self.name = name or env.get("BW_NODE") or self.module
        self.robot = robot or env.get("BW_ROBOT", "warthog")
        # a clock driver (drives_clock) runs the lockstep it was asked for instead of joining it
        self.lockstep_requested = (
            env.get("BW_LOCKSTEP", "").lower() in ("1", "true", "yes", "on") if lockstep is None else lockstep
        )
        self.lockstep = self.lockstep_requested and not self.drives_clock
        self.after = list(after) if after is not None else [a for a in env.get("BW_AFTER", "").split(",") if a]
        self.time_source = time_source or env.get("BW_TIME", "sim" if self.lockstep else "wall")
        self.log = logging.getLogger(f"bw.{self.name}")
        self.warnings = RateLimitedWarning(self.log, clock=clock)
        self.failures = FailureLog(self.log, self.warnings)
        self.params: ParamSet[Any] = ParamSet(self.Params, params_file, overrides, self.params_section)
        self.publisher_id = (os.getpid() * 2654435761 + id(self)) & 0xFFFFFFFF
        self.lifecycle = "starting"
        self.bounds = Bounds()
        self.clock_guard, self.seq_guard = ClockGuard(self.bounds), SeqGuard(self.bounds)
        self.worker = Worker(self.failures.report, clock=clock)
        self._closed = False
        self.transport = transport = transport or ZenohTransport.open(
            zenoh_settings,
            zenoh_config,
            self.name,
            block_when_congested=self.lockstep_requested or self.blocks_when_congested,
        )
        self.session = getattr(transport, "session", None)  # the zenoh.Session (tests forge traffic with it)
        self.arrivals = Arrivals(self.seq_guard, transport.intersects)
        self.endpoints = Endpoints.for_node(self)
        claim_id(transport, self.key(f"{ALIVE}/{self.name}"), f"node '{self.name}' in namespace '{self.robot}'")
        self._event_pub = self.publisher(f"{self.name}/node_event")
        self.participant = LockstepParticipant.for_node(self, clock)
        self.param_server = ParamServer.for_node(self)
        self.status_reporter = StatusReporter.for_node(self, STATUS_PERIOD_S, clock)
        try:
            self.setup()
        except BaseException:
            # Zenoh runs each callback on a (non-daemon) thread of its own: a node that fails to start
            # must still undeclare everything, or those threads keep the process from exiting.
            self._closed = True
            self.endpoints.close()
            raise
        self.participant.listen(self)  # after setup(): see LockstepParticipant.listen
        self.endpoints.token(self.key(f"{ALIVE}/{self.name}"))
        if self.lockstep:
            self.endpoints.token(self.key(f"{LOCKSTEP}/{self.name}"))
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
        """'module/topic' → bw/<robot>/module/topic."""
        return self.endpoints.key(path)

    def publisher(self, topic: str) -> TypedPublisher:
        """Publisher for a catalog topic ('wheel_cmd' = this module's, or 'control/wheel_cmd')."""
        return self.endpoints.publisher(topic)

    def raw_publisher(self, key: str, encoding: str) -> RawPublisher:
        """Publisher for an arbitrary key expression and encoding (payloads already serialised)."""
        return self.endpoints.raw_publisher(key, encoding)

    def subscribe(
        self,
        topic: str,
        handler: Callable[[Any, Received], None],
        *,
        queue: str | None = None,
        depth: int | None = None,
        raw: bool = False,
    ) -> Subscription:
        """Subscribe a catalog topic; with raw=True, any key expression (wildcards allowed) and the
        handler gets the payload bytes plus Received (key, header, receipt time, encoding)."""
        return self.endpoints.subscribe(topic, handler, queue, depth, raw)

    def watch_alive(self, handler: Callable[[str, bool], None], which: str = ALIVE) -> None:
        """Call handler(node_name, alive) on the worker whenever a node's liveliness token appears or
        disappears in this namespace (tokens already present are reported at once)."""
        self.endpoints.watch_alive(self.key(f"{which}/"), handler)

    def service(self, name: str, handler: Callable[[dict], dict]) -> None:
        """A JSON request/reply service at bw/<robot>/<node>/@srv/<name>, handled on the worker."""
        self.endpoints.service(self.key(f"{self.name}/{SERVICE}/{name}"), handler)

    def event(
        self, kind: int, detail: str = "", *, about: str | None = None, pid: int | None = None, **fields: Any
    ) -> None:
        """A NodeEvent on this node's node_event topic: about itself, or (a launcher) about module `about`."""
        pid = os.getpid() if pid is None else pid
        msg = bw.NodeEvent(stamp_ns=self.now_ns(), node=about or self.name, kind=kind, detail=detail, pid=pid, **fields)
        self._event_pub.publish(msg)

    def own(self, handle: Handle) -> Handle:
        """Undeclare `handle` (something declared on this node's transport) when the node closes."""
        return self.endpoints.own(handle)

    @property
    def closed(self) -> bool:
        """True once close() has begun releasing the transport (nothing is published after)."""
        return self._closed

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

    def published_seqs(self) -> list[bw.PublishedSeq]:
        """Last sequence number of each module topic this node has published (for barriers)."""
        return self.endpoints.published_seqs({self.key(f"{self.name}/{t}") for t in NODE_TOPICS})

    @classmethod
    def start_problems(cls, params: Any, name: str) -> list[str]:
        """What keeps a node with these parameters from starting, beyond their types and ranges (a
        required file not given, say): one line each. `launch --check` asks this before anything runs,
        and `setup()` refuses to start with the first. `name` is the node id (a launch's module id)."""
        return []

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

    # ----- status and shutdown -----------------------------------------------------------------
    def reported_state(self) -> str:
        """The lifecycle state, or "stalled": a lockstep tick has waited `stall_s` without being handled."""
        return "stalled" if self.lifecycle == "running" and self.participant.stalled(self.stall_s) else self.lifecycle

    def stats(self) -> dict[str, dict[str, int]]:
        """Per-subscription counters (received, dropped, decode_errors, rejected, handled)."""
        return {s.label: s.counters() for s in self.endpoints.subscriptions}

    def close(self) -> None:
        """Undeclare everything and close the session."""
        if self._closed:
            return
        self.lifecycle = "stopping"
        try:
            self.on_shutdown()
        except Exception:
            self.log.exception("on_shutdown failed")
        with contextlib.suppress(Exception):  # the transport is already gone: nothing to tell
            self.event(bw.NodeEvent.STOPPED, "clean shutdown")
        self._closed = True
        self.endpoints.close()

    def __enter__(self) -> Node:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()
        self.close()
