"""A node's voice: rate-limited warnings, handler failures, logs as foxglove.Log, the periodic status.

Pure of middleware: each part publishes through a publisher it is given, so it runs the same on
Zenoh and on the in-memory transport, and a test can drive it with a fake clock.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING, Any

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import message_class

if TYPE_CHECKING:
    from stack.runtime.node import Node


class RateLimitedWarning:
    """At most one warning per key every `period_s`, with a count of the suppressed ones."""

    def __init__(self, logger: logging.Logger, period_s: float = 5.0, clock: Callable[[], float] = time.monotonic):
        self.logger, self.period_s, self.clock = logger, period_s, clock
        self._last: dict[str, float] = {}
        self._suppressed: dict[str, int] = {}

    def warn(self, key: str, message: str) -> None:
        now = self.clock()
        if now - self._last.get(key, -1e9) >= self.period_s:
            extra = self._suppressed.pop(key, 0)
            self._last[key] = now
            self.logger.warning(message + (f" ({extra} more suppressed)" if extra else ""))
        else:
            self._suppressed[key] = self._suppressed.get(key, 0) + 1


class FailureLog:
    """A handler or tick that raised: the first time per key with its traceback, then one line per period."""

    def __init__(self, logger: logging.Logger, warnings: RateLimitedWarning):
        self.logger, self.warnings = logger, warnings
        self._seen: set[str] = set()

    def report(self, key: str, what: str, e: BaseException) -> None:
        if key not in self._seen:
            self._seen.add(key)
            self.logger.error(what, exc_info=e)
        else:
            self.warnings.warn(f"failure:{key}", f"{what}: {type(e).__name__}: {e}")


class TopicLogHandler(logging.Handler):
    """Python logging → foxglove.Log through `publish(msg, stamp_ns)` while `is_open()`."""

    LEVELS = {logging.DEBUG: 1, logging.INFO: 2, logging.WARNING: 3, logging.ERROR: 4, logging.CRITICAL: 5}

    def __init__(
        self, name: str, publish: Callable[[Any, int], Any], now_ns: Callable[[], int], is_open: Callable[[], bool]
    ):
        super().__init__(level=logging.INFO)
        self.node_name, self.publish, self.now_ns, self.is_open = name, publish, now_ns, is_open
        self._cls = message_class("foxglove.Log")
        self._busy = threading.local()

    def emit(self, record: logging.LogRecord) -> None:
        # The same handler also sits on the root logger (library logs reach the topic too), where a node's
        # own records arrive a second time by propagation: each record is published once.
        if getattr(self._busy, "on", False) or not self.is_open() or getattr(record, "bw_published", None) is self:
            return
        record.bw_published = self
        self._busy.on = True  # a log line raised while publishing one must not recurse
        try:
            stamp = self.now_ns()
            msg = self._cls(
                message=record.getMessage(),
                name=self.node_name,
                file=record.pathname,
                line=record.lineno,
                level=self.LEVELS.get(record.levelno, 2),
            )
            msg.timestamp.FromNanoseconds(stamp)
            self.publish(msg, stamp)
        except Exception:  # logging must never take the node down
            pass
        finally:
            self._busy.on = False


class StatusReporter:
    """Builds and publishes the node's NodeStatus: state, pid, uptime and per-topic counters and rates."""

    def __init__(
        self,
        name: str,
        module: str,
        publish: Callable[[bw.NodeStatus], Any],
        now_ns: Callable[[], int],
        state: Callable[[], str],
        topics: Callable[[], Iterable[Any]],
        clock: Callable[[], float] = time.monotonic,
    ):
        self.name, self.module, self.publish, self.now_ns = name, module, publish, now_ns
        self.state, self.topics, self.clock = state, topics, clock
        self.started = self._last = clock()

    @classmethod
    def for_node(cls, node: Node, period_s: float, clock: Callable[[], float] = time.monotonic) -> StatusReporter:
        """`node`'s status every `period_s` on <node>/status, and its log records on <node>/log."""
        status_pub, log_pub = node.publisher(f"{node.name}/status"), node.publisher(f"{node.name}/log")
        reporter = cls(
            node.name,
            node.module,
            status_pub.publish,
            node.now_ns,
            node.reported_state,
            lambda: node.endpoints.topics(status_pub),
            clock,
        )
        node.log.addHandler(TopicLogHandler(node.name, log_pub.publish, node.now_ns, lambda: not node.closed))
        node.log.setLevel(logging.INFO)
        node.every(period_s, reporter.report)
        return reporter

    def report(self) -> bw.NodeStatus:
        """Publish one status (rates over the time since the previous one) and return it."""
        now = self.clock()
        dt, self._last = now - self._last, now
        msg = bw.NodeStatus(
            stamp_ns=self.now_ns(),
            node=self.name,
            module=self.module,
            state=self.state(),
            pid=os.getpid(),
            uptime_s=now - self.started,
        )
        msg.topics.extend(t.stats(dt) for t in self.topics())
        self.publish(msg)
        return msg
