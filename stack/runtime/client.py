"""A light Zenoh client for command-line tools: who is alive, what is published, parameters, services.

Not a Node (no liveliness, no status): it observes and asks, so `bushwhack nodes` does not show itself.
"""

from __future__ import annotations

import json
import threading
import time
from collections import defaultdict
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import zenoh
from google.protobuf import json_format
from google.protobuf.message import DecodeError

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import key_expr, message_class, type_from_encoding
from stack.msgs.catalog import split_key
from stack.runtime.keys import ALIVE, LOCKSTEP, PARAM, PARAM_SET, SERVICE
from stack.runtime.session import load_settings, open_session
from stack.runtime.wire import unpack_header


class ServiceError(RuntimeError):
    pass


class GraphClient:
    def __init__(
        self,
        robot: str = "warthog",
        zenoh_config: str | None = None,
        identity: str | None = None,
        hub: str | None = None,
    ):
        """`identity`: which keystore identity to present when $BW_SECURITY_DIR secures the session
        (default: $BW_IDENTITY, else the operator). `hub`: another hub endpoint than the configured one."""
        self.robot = robot
        settings = load_settings(zenoh_config, identity=identity)
        self.identity = settings.security.identity if settings.security else None
        self.session = open_session(replace(settings, hub=hub) if hub else settings, take_hub=False)

    def close(self) -> None:
        self.session.close()

    def __enter__(self) -> GraphClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def key(self, path: str) -> str:
        module, _, topic = path.partition("/")
        return key_expr(self.robot, module, topic)

    # ----- discovery ---------------------------------------------------------------------------
    def alive(self, timeout_s: float = 1.0, which: str = ALIVE) -> list[str]:
        prefix = self.key(f"{which}/")
        names = []
        for reply in self.session.liveliness().get(prefix + "*", timeout=timeout_s):
            if reply.ok is not None:
                names.append(str(reply.ok.key_expr)[len(prefix) :])
        return sorted(set(names))

    def lockstep_participants(self, timeout_s: float = 1.0) -> list[str]:
        return self.alive(timeout_s, LOCKSTEP)

    def _collect_statuses(self, out: dict[str, bw.NodeStatus], lock: threading.Lock) -> Any:
        """Subscribe to every node's status, keeping the latest per node in `out` (under `lock`)."""

        def on(sample: zenoh.Sample) -> None:
            msg = bw.NodeStatus()
            try:
                msg.ParseFromString(sample.payload.to_bytes())
            except DecodeError:
                return
            with lock:
                out[msg.node] = msg

        return self.session.declare_subscriber(self.key("*/status"), on)

    def statuses(self, listen_s: float = 1.3) -> dict[str, bw.NodeStatus]:
        """Latest NodeStatus of every node heard within `listen_s` (status is published every second)."""
        out: dict[str, bw.NodeStatus] = {}
        lock = threading.Lock()
        sub = self._collect_statuses(out, lock)
        time.sleep(listen_s)
        sub.undeclare()
        return out

    def alive_with_status(self, max_wait_s: float = 4.0) -> tuple[list[str], dict[str, bw.NodeStatus]]:
        """Every alive node and its status. A session that has just opened may not have heard of every
        peer's token yet: liveliness is asked again while listening, for at least one status period,
        until every node found has reported its status (or `max_wait_s`)."""
        out: dict[str, bw.NodeStatus] = {}
        lock = threading.Lock()
        sub = self._collect_statuses(out, lock)
        start = time.monotonic()
        names: set[str] = set()
        try:
            while True:
                names |= set(self.alive(0.3))
                elapsed = time.monotonic() - start
                with lock:
                    complete = names <= set(out)
                if (complete and elapsed >= 1.2) or elapsed >= max_wait_s:
                    break
                time.sleep(0.1)
        finally:
            sub.undeclare()
        with lock:
            return sorted(names), dict(out)

    def topics(self, listen_s: float = 2.0) -> list[dict[str, Any]]:
        """Every key heard under the namespace within `listen_s`: type, count, rate, bytes, lost."""
        stats: dict[str, dict[str, Any]] = defaultdict(
            lambda: {"count": 0, "bytes": 0, "type": "", "lost": 0, "last_seq": {}}
        )
        lock = threading.Lock()

        def on(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            att = sample.attachment
            header = unpack_header(att.to_bytes() if att is not None else None)
            with lock:
                s = stats[key]
                s["count"] += 1
                s["bytes"] += len(sample.payload)
                s["type"] = type_from_encoding(str(sample.encoding)) or str(sample.encoding)
                if header is not None:
                    last = s["last_seq"].get(header.publisher_id)
                    if last is not None and header.seq > last + 1:
                        s["lost"] += header.seq - last - 1
                    s["last_seq"][header.publisher_id] = header.seq

        sub = self.session.declare_subscriber(f"bw/{self.robot}/**", on)
        time.sleep(listen_s)
        sub.undeclare()
        rows = []
        for key, s in sorted(stats.items()):
            split = split_key(key)
            rows.append(
                {
                    "topic": split[1] if split else key,
                    "key": key,
                    "type": s["type"],
                    "count": s["count"],
                    "rate_hz": s["count"] / listen_s,
                    "bytes_per_s": s["bytes"] / listen_s,
                    "lost": s["lost"],
                }
            )
        return rows

    def subscribe(self, topic: str, callback: Callable[[str, Any, Any], None]) -> Callable[[], None]:
        """Call `callback(key, header, decoded message)` on a Zenoh thread for every message on a topic
        path or key (wildcards allowed); returns the function that ends the subscription."""
        key = topic if topic.startswith("bw/") else self.key(topic)
        sub = self.session.declare_subscriber(key, lambda sample: callback(*decode_sample(sample)))

        def undeclare() -> None:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass

        return undeclare

    def topic_key(self, topic: str) -> str:
        """The key of a topic path (`control/wheel_cmd`), a key (`bw/r/control/wheel_cmd`), or a ROS-style
        name with a leading slash: `/control/wheel_cmd` in this namespace, `/r/control/wheel_cmd` in r's."""
        if topic.startswith("bw/"):
            return topic
        if topic.startswith("/"):
            parts = topic.strip("/").split("/")
            if len(parts) >= 3:
                return f"bw/{'/'.join(parts)}"
            return self.key("/".join(parts))
        return self.key(topic)

    def echo(
        self,
        topic: str,
        count: int | None = None,
        timeout_s: float | None = None,
        heard: set[str] | None = None,
        on_idle: Callable[[], None] | None = None,
        idle_s: float = 3.0,
    ):
        """Yield (key, header, decoded message or raw bytes) for messages on a topic path or key.

        `heard`, when given, collects the keys of everything else heard in the namespace meanwhile (what a
        user who typed the wrong name wants to see); `on_idle` is called once when `idle_s` passed with
        nothing received. A key that is no valid key expression raises ValueError naming it."""
        key = self.topic_key(topic)
        try:
            sub = self.session.declare_subscriber(key, zenoh.handlers.FifoChannel(1024))
        except zenoh.ZError as e:
            raise ValueError(f"'{topic}' is not a valid topic or key expression ({key}: {e})") from None
        lock = threading.Lock()
        watch = None
        if heard is not None:

            def on_any(sample: zenoh.Sample) -> None:
                with lock:
                    heard.add(str(sample.key_expr))

            watch = self.session.declare_subscriber(f"bw/{self.robot}/**", on_any)
        start = time.monotonic()
        deadline = None if timeout_s is None else start + timeout_s
        n = 0
        idle_reported = False
        try:
            while count is None or n < count:
                now = time.monotonic()
                if deadline is not None and now > deadline:
                    return
                if n == 0 and on_idle is not None and not idle_reported and now - start >= idle_s:
                    idle_reported = True
                    on_idle()
                sample = sub.try_recv()
                if sample is None:
                    time.sleep(0.005)
                    continue
                n += 1
                yield decode_sample(sample)
        finally:
            sub.undeclare()
            if watch is not None:
                watch.undeclare()

    # ----- parameters & services -----------------------------------------------------------------
    def _get_json(self, selector: str, payload: bytes | None, timeout_s: float) -> dict:
        # A fresh session learns of remote queryables a moment after it connects: a query that found
        # no queryable returns at once with no reply, so ask again until the deadline.
        deadline = time.monotonic() + timeout_s
        while True:
            started = time.monotonic()
            for reply in self.session.get(selector, payload=payload, timeout=max(0.1, deadline - started)):
                if reply.ok is not None:
                    return json.loads(reply.ok.payload.to_bytes())
                assert reply.err is not None  # a zenoh reply is either ok or err
                raise ServiceError(f"{selector}: {reply.err.payload.to_string()}")
            if time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        hint = f"; or the access policy does not let identity '{self.identity}' ask it" if self.identity else ""
        raise ServiceError(f"no answer from '{selector.split('?')[0]}' within {timeout_s:.1f} s (is it running?{hint})")

    def param_list(self, node: str, timeout_s: float = 2.0) -> dict:
        return self._get_json(self.key(f"{node}/{PARAM}") + "?op=list", None, timeout_s)

    def param_get(self, node: str, name: str, timeout_s: float = 2.0) -> dict:
        return self._get_json(self.key(f"{node}/{PARAM}") + f"?op=get;name={name}", None, timeout_s)

    def param_set(self, node: str, name: str, value: Any, timeout_s: float = 5.0, source: str = "cli") -> dict:
        return self._get_json(
            self.key(f"{node}/{PARAM_SET}") + f"?name={name};source={source}", json.dumps(value).encode(), timeout_s
        )

    def call(self, node: str, service: str, request: dict | None = None, timeout_s: float = 10.0) -> dict:
        return self._get_json(self.key(f"{node}/{SERVICE}/{service}"), json.dumps(request or {}).encode(), timeout_s)


def decode_sample(sample: zenoh.Sample) -> tuple[str, Any, Any]:
    key = str(sample.key_expr)
    att = sample.attachment
    header = unpack_header(att.to_bytes() if att is not None else None)
    payload = sample.payload.to_bytes()
    type_name = type_from_encoding(str(sample.encoding))
    if type_name:
        try:
            msg = message_class(type_name)()
            msg.ParseFromString(payload)
            return key, header, msg
        except (KeyError, DecodeError):
            pass
    return key, header, payload


def message_to_dict(msg: Any) -> Any:
    if isinstance(msg, bytes):
        return {"raw_bytes": len(msg)}
    return json_format.MessageToDict(msg, preserving_proto_field_name=True)
