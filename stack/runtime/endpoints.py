"""Everything one node has declared on its transport, and the one place that undeclares it all.

Catalog topics resolve here ('wheel_cmd' is the node's module's, 'control/wheel_cmd' any module's,
both under bw/<robot>/). Publishers are one per key (sequence numbers per key); subscriptions are
registered with the arrivals ledger, so lockstep barriers know which keys to wait for; services and
liveliness watches hand their work to the worker (`submit`).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import key_expr, lookup_topic, message_class
from stack.runtime.arrivals import Arrivals
from stack.runtime.paramserver import answer_json
from stack.runtime.pubsub import RawPublisher, Subscription, TypedPublisher
from stack.runtime.status import RateLimitedWarning
from stack.runtime.transport import Handle, Transport, undeclare_quietly


class Endpoints:
    def __init__(
        self,
        transport: Transport,
        robot: str,
        module: str,
        *,
        now_ns: Callable[[], int],
        publisher_id: int,
        arrivals: Arrivals,
        warnings: RateLimitedWarning,
        wake: Callable[[Any], None],
        submit: Callable[[Callable[[], None]], None],
    ):
        self.transport, self.robot, self.module = transport, robot, module
        self.now_ns, self.publisher_id = now_ns, publisher_id
        self.arrivals, self.warnings, self.wake, self.submit = arrivals, warnings, wake, submit
        self.subscriptions: list[Subscription] = []
        self.publishers: dict[str, RawPublisher] = {}
        self._handles: list[Handle] = []
        self._tokens: list[Handle] = []

    @classmethod
    def for_node(cls, node: Any) -> Endpoints:
        """The endpoints of a Node: its transport, namespace and module, clock, publisher id, arrivals
        ledger, warnings and worker (set up before the endpoints)."""
        return cls(
            node.transport,
            node.robot,
            node.module,
            now_ns=node.now_ns,
            publisher_id=node.publisher_id,
            arrivals=node.arrivals,
            warnings=node.warnings,
            wake=node.worker.wake,
            submit=node.worker.submit,
        )

    def key(self, path: str) -> str:
        """'module/topic' → bw/<robot>/module/topic."""
        module, _, topic = path.partition("/")
        return key_expr(self.robot, module, topic)

    def resolve(self, topic: str) -> tuple[str, str]:
        """A topic as the node names it → (catalog path, key)."""
        path = topic if "/" in topic else f"{self.module}/{topic}"
        return path, self.key(path)

    def publisher(self, topic: str) -> TypedPublisher:
        path, key = self.resolve(topic)
        pub = self.publishers.get(key)
        if pub is None:
            cls = message_class(lookup_topic(path).type)
            pub = self.publishers[key] = TypedPublisher(self.transport, key, cls, path, self.now_ns, self.publisher_id)
        return pub  # type: ignore[return-value]

    def raw_publisher(self, key: str, encoding: str) -> RawPublisher:
        pub = self.publishers.get(key)
        if pub is None:
            pub = self.publishers[key] = RawPublisher(self.transport, key, encoding, self.now_ns, self.publisher_id)
        return pub

    def subscribe(self, topic: str, handler: Callable, queue: str | None, depth: int | None, raw: bool) -> Subscription:
        if raw:
            key, label, cls, queue, depth = topic, topic, None, queue or "fifo", depth or 1024
        else:
            label, key = self.resolve(topic)
            spec = lookup_topic(label)
            cls, queue, depth = message_class(spec.type), queue or spec.queue, depth or spec.depth
        sub = Subscription(
            self.transport,
            key,
            cls,
            handler,
            queue,
            depth,
            label,
            arrivals=self.arrivals,
            warnings=self.warnings,
            wake=self.wake,
        )
        self.subscriptions.append(sub)
        self.arrivals.subscribed(key)
        return sub

    def service(self, key: str, handler: Callable[[dict], dict]) -> None:
        """A JSON request/reply queryable at `key`, answered on the worker."""
        self.own(self.transport.queryable(key, lambda query: self.submit(lambda: answer_json(query, handler))))

    def watch_alive(self, prefix: str, handler: Callable[[str, bool], None]) -> None:
        """handler(name, alive) on the worker for tokens `prefix`<name> appearing or going."""
        self.own(
            self.transport.watch_tokens(
                prefix + "*", lambda key, alive: self.submit(lambda: handler(key[len(prefix) :], alive))
            )
        )

    def own(self, handle: Handle) -> Handle:
        """Undeclare `handle` on close."""
        self._handles.append(handle)
        return handle

    def token(self, key: str) -> None:
        """Declare a liveliness token, withdrawn first on close."""
        self._tokens.append(self.transport.token(key))

    def published_seqs(self, exclude: set[str]) -> list[bw.PublishedSeq]:
        """Last sequence number of each key published on (those in `exclude` left out)."""
        return [
            bw.PublishedSeq(key=p.key, seq=p.seq) for p in self.publishers.values() if p.seq and p.key not in exclude
        ]

    def topics(self, exclude: Any = None) -> list[Any]:
        """Subscriptions and publishers (but `exclude`) for the status message."""
        return [*self.subscriptions, *(p for p in self.publishers.values() if p is not exclude)]

    def close(self) -> None:
        """Withdraw tokens, then undeclare subscriptions, queryables and publishers; close the transport."""
        for handle in self._tokens:
            undeclare_quietly(handle)
        for sub in self.subscriptions:
            sub.close()
        for handle in self._handles:
            undeclare_quietly(handle)
        for pub in self.publishers.values():
            pub.close()
        self.transport.close()
