"""An in-memory transport: nodes of one process on one `MemoryBus`, no network, no zenoh.

For tests and for running several nodes in one process. It keeps the semantics the Node relies on:
callbacks run on another thread than the publisher's (one delivery thread per bus, so every
message, token change and query is delivered in the order it happened, and a callback never runs
inside the publisher's locks); a subscription hears only what is put after it was declared; key
expressions follow Zenoh's rules (`*` one chunk, `**` any number, `@` chunks verbatim); a closed
session's tokens disappear. `settle()` waits until everything put so far has been delivered, which
lets a test step nodes one handler at a time without sleeping.
"""

from __future__ import annotations

import functools
import queue
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from stack.runtime.transport import Handle, Links, Query, Sample, TransportError, parse_selector

IDLE_EXIT_S = 1.0  # a bus's delivery thread ends after this long without work


@functools.lru_cache(maxsize=65536)
def intersects(a: str, b: str) -> bool:
    """Whether two Zenoh key expressions share a key."""
    return _chunks_intersect(tuple(a.split("/")), tuple(b.split("/")))


def _chunks_intersect(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a or not b:
        rest = a or b
        return all(c == "**" for c in rest)
    if a[0] == "**" or b[0] == "**":
        wild, other = (a, b) if a[0] == "**" else (b, a)
        if _chunks_intersect(wild[1:], other):  # ** as no chunk
            return True
        return not other[0].startswith("@") and _chunks_intersect(wild, other[1:])  # ** eats one more
    if a[0] == b[0]:
        return _chunks_intersect(a[1:], b[1:])
    if (a[0] == "*" and not b[0].startswith("@")) or (b[0] == "*" and not a[0].startswith("@")):
        return _chunks_intersect(a[1:], b[1:])
    return False


@dataclass(frozen=True)
class MemorySample:
    key: str
    payload: bytes
    encoding: str
    attachment: bytes | None


@dataclass
class MemoryQuery:
    key: str
    parameters: dict[str, str]
    payload: bytes | None
    _replies: list[bytes]
    _done: threading.Semaphore

    def reply(self, payload: bytes, encoding: str) -> None:
        self._replies.append(bytes(payload))

    def finish(self) -> None:
        self._done.release()


@dataclass(eq=False)
class _Declared:
    key: str
    callback: Callable
    kind: str  # "sub" | "queryable" | "watch" | "token" | "pub"
    session: MemoryTransport
    active: bool = True


@dataclass
class _State:
    entries: list[_Declared] = field(default_factory=list)
    tokens: dict[str, int] = field(default_factory=dict)  # key → declarations alive


def _tell_watcher(watch: _Declared, key: str, alive: bool) -> None:
    if watch.active:
        watch.callback(key, alive)


class MemoryBus:
    """The in-process graph that sessions (`bus.session()`) join."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._state = _State()
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._idle = threading.Condition()
        self._queued = 0
        self._thread: threading.Thread | None = None

    def session(self) -> MemoryTransport:
        return MemoryTransport(self)

    # ----- delivery ----------------------------------------------------------------------------
    def later(self, job: Callable[[], None]) -> None:
        with self._idle:
            self._queued += 1
            if self._thread is None:
                self._thread = threading.Thread(target=self._deliver, name=f"memory-bus-{id(self):x}", daemon=True)
                self._thread.start()
        self._jobs.put(job)

    def _deliver(self) -> None:
        while True:
            try:
                job = self._jobs.get(timeout=IDLE_EXIT_S)
            except queue.Empty:
                with self._idle:
                    if self._queued == 0:  # idle: end; the next delivery starts a thread again
                        self._thread = None
                        return
                continue
            try:
                job()
            except Exception:  # a callback's failure must not stop delivery to everyone else
                pass
            with self._idle:
                self._queued -= 1
                if not self._queued:
                    self._idle.notify_all()

    def settle(self, timeout_s: float = 10.0) -> bool:
        """Wait until every message, token change and query so far has been handed to its callbacks."""
        with self._idle:
            return self._idle.wait_for(lambda: self._queued == 0, timeout_s)

    # ----- used by its sessions -----------------------------------------------------------------
    def matching(self, kind: str, key: str) -> list[_Declared]:
        with self._lock:
            return [e for e in self._state.entries if e.kind == kind and e.active and intersects(e.key, key)]

    def add(self, entry: _Declared) -> _Declared:
        with self._lock:
            self._state.entries.append(entry)
        return entry

    def remove(self, entry: _Declared) -> None:
        with self._lock:
            entry.active = False
            if entry in self._state.entries:
                self._state.entries.remove(entry)

    def put(self, key: str, sample: MemorySample) -> None:
        targets = self.matching("sub", key)
        if targets:

            def job() -> None:
                for t in targets:
                    if t.active:
                        t.callback(sample)

            self.later(job)

    def token_changed(self, key: str, delta: int) -> None:
        with self._lock:
            before = self._state.tokens.get(key, 0)
            after = before + delta
            if after:
                self._state.tokens[key] = after
            else:
                self._state.tokens.pop(key, None)
        if (before == 0) != (after == 0):
            for w in self.matching("watch", key):
                self.later(functools.partial(_tell_watcher, w, key, after > 0))

    def present(self, pattern: str) -> list[str]:
        with self._lock:
            return [k for k in self._state.tokens if intersects(pattern, k)]


class _Publisher:
    def __init__(self, session: MemoryTransport, key: str, encoding: str):
        self.session, self.key, self.encoding = session, key, encoding
        self.active = True

    def put(self, payload: bytes, *, attachment: bytes | None = None) -> None:
        if not self.active or self.session.closed:
            raise TransportError(f"publisher on '{self.key}' is undeclared")
        self.session.bus.put(
            self.key,
            MemorySample(self.key, bytes(payload), self.encoding, None if attachment is None else bytes(attachment)),
        )

    def undeclare(self) -> None:
        self.active = False


class _Undeclare:
    def __init__(self, fn: Callable[[], None]):
        self._fn, self._done = fn, False

    def undeclare(self) -> None:
        if not self._done:
            self._done = True
            self._fn()


class MemoryTransport:
    """One session on a MemoryBus (a Transport)."""

    discovery_s = 0.0  # tokens are on the bus the moment they are declared

    def __init__(self, bus: MemoryBus):
        self.bus = bus
        self.closed = False
        self._handles: list[Handle] = []

    def _check(self) -> None:
        if self.closed:
            raise TransportError("session is closed")

    def _keep(self, handle: Handle) -> Handle:
        self._handles.append(handle)
        return handle

    def _declare(self, key: str, callback: Callable, kind: str) -> Handle:
        self._check()
        entry = self.bus.add(_Declared(key, callback, kind, self))
        return self._keep(_Undeclare(lambda: self.bus.remove(entry)))

    def publisher(self, key: str, encoding: str) -> _Publisher:
        self._check()
        pub = _Publisher(self, key, encoding)
        self._keep(pub)
        return pub

    def subscribe(self, key: str, callback: Callable[[Sample], None]) -> Handle:
        return self._declare(key, callback, "sub")

    def queryable(self, key: str, callback: Callable[[Query], None]) -> Handle:
        return self._declare(key, callback, "queryable")

    def token(self, key: str) -> Handle:
        self._check()
        self.bus.token_changed(key, +1)
        return self._keep(_Undeclare(lambda: self.bus.token_changed(key, -1)))

    def watch_tokens(self, key: str, callback: Callable[[str, bool], None]) -> Handle:
        handle = self._declare(key, callback, "watch")
        for present in self.bus.present(key):  # history: the tokens already there
            self.bus.later(functools.partial(callback, present, True))
        return handle

    def tokens(self, key: str, timeout_s: float) -> list[str]:
        self._check()
        return self.bus.present(key)

    def query(self, selector: str, payload: bytes | None, timeout_s: float) -> list[bytes]:
        """Ask every matching queryable; wait up to `timeout_s` for all to finish (they may answer later,
        from their node's worker). Never call it from a transport callback: that blocks delivery."""
        self._check()
        key, params = parse_selector(selector)
        targets = self.bus.matching("queryable", key)
        replies: list[bytes] = []
        done = threading.Semaphore(0)
        for t in targets:
            self.bus.later(functools.partial(t.callback, MemoryQuery(key, dict(params), payload, replies, done)))
        for _ in targets:
            if not done.acquire(timeout=timeout_s):
                break
        return list(replies)

    def intersects(self, pattern: str, key: str) -> bool:
        return intersects(pattern, key)

    def links(self) -> Links:
        return Links("shared")  # one bus: every session reaches every other, nothing to prove

    def close(self) -> None:
        if self.closed:
            return
        for h in reversed(self._handles):
            h.undeclare()
        self._handles.clear()
        self.closed = True
