"""The transport port: what a Node needs from the middleware, and nothing more.

A Node talks to the graph only through a `Transport`: publishers, subscriptions, queryables,
liveliness tokens. `ZenohTransport` (stack/runtime/zenoh_transport.py) is the real one;
`MemoryTransport` (stack/runtime/memory_transport.py) connects nodes of one process without a
network, for tests and for running several nodes in one process. Callbacks run on the transport's
threads, never the caller's: a Node only enqueues there (see stack/runtime/worker.py).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal, Protocol


class TransportError(RuntimeError):
    """The transport refused an operation (e.g. a session that is closed)."""


class Sample(Protocol):
    """One message as it arrived: its key, payload bytes, encoding and attachment (our header)."""

    @property
    def key(self) -> str: ...

    @property
    def payload(self) -> bytes: ...

    @property
    def encoding(self) -> str: ...

    @property
    def attachment(self) -> bytes | None: ...


class Query(Protocol):
    """A request to a queryable: answer with `reply`, then `finish` (the asker stops waiting)."""

    @property
    def key(self) -> str: ...

    @property
    def parameters(self) -> dict[str, str]: ...

    @property
    def payload(self) -> bytes | None: ...

    def reply(self, payload: bytes, encoding: str) -> None: ...

    def finish(self) -> None: ...


class Handle(Protocol):
    """Something declared on the transport; `undeclare` ends it (safe to call twice)."""

    def undeclare(self) -> None: ...


class Publisher(Handle, Protocol):
    def put(self, payload: bytes, *, attachment: bytes | None = None) -> None: ...


@dataclass(frozen=True)
class Links:
    """How this session reaches the others, for the lockstep start-up proof (stack/runtime/lockstep.py).

    kind "peer": data goes only over direct links to the sessions listed in `peers` (Zenoh peer-to-peer:
    nothing is forwarded for others), so a route between two sessions exists once both list each other;
    "routed": through a router (client mode), which links cannot prove; "shared": one in-process bus,
    where every session reaches every other."""

    kind: Literal["peer", "routed", "shared"]
    session_id: str = ""
    peers: frozenset[str] = frozenset()


class Transport(Protocol):
    """One session on the graph. Key expressions are Zenoh's: `*` one chunk, `**` any number."""

    discovery_s: float  # how long a fresh session may take to hear of the tokens already there

    def publisher(self, key: str, encoding: str) -> Publisher: ...

    def subscribe(self, key: str, callback: Callable[[Sample], None]) -> Handle: ...

    def queryable(self, key: str, callback: Callable[[Query], None]) -> Handle: ...

    def token(self, key: str) -> Handle:
        """A liveliness token: present while declared and the session lives."""
        ...

    def watch_tokens(self, key: str, callback: Callable[[str, bool], None]) -> Handle:
        """callback(token key, alive) when a token matching `key` appears or goes; those already
        present are reported at once."""
        ...

    def tokens(self, key: str, timeout_s: float) -> list[str]:
        """Keys of the tokens matching `key` that are present now."""
        ...

    def query(self, selector: str, payload: bytes | None, timeout_s: float) -> list[bytes]:
        """Ask the queryables matching `selector` ('key?a=1;b=2'); the payloads of their replies."""
        ...

    def intersects(self, pattern: str, key: str) -> bool: ...

    def links(self) -> Links:
        """This session's id and the sessions it has a direct link to, now."""
        ...

    def close(self) -> None: ...


def undeclare_quietly(handle: Handle | None) -> None:
    """Undeclare, ignoring a transport that has already gone (shutdown order does not matter)."""
    if handle is None:
        return
    try:
        handle.undeclare()
    except Exception:  # zenoh raises ZError, which this module does not import
        pass


def reply_json(query: Query, body: dict[str, Any]) -> None:
    """Answer a query with a JSON body and finish it; a vanished asker is not an error."""
    try:
        query.reply(json.dumps(body, default=str).encode(), "application/json")
    except Exception:  # the asker timed out or the session closed
        pass
    finally:
        query.finish()


def parse_selector(selector: str) -> tuple[str, dict[str, str]]:
    """'key?a=1;b=2' → ('key', {'a': '1', 'b': '2'}), as Zenoh splits a selector."""
    key, _, params = selector.partition("?")
    out: dict[str, str] = {}
    for part in params.split(";") if params else []:
        name, _, value = part.partition("=")
        out[name] = value
    return key, out
