"""The Zenoh implementation of the transport port (stack/runtime/transport.py).

Thin on purpose: publishers are zenoh's own (no extra call on the publish path), and a received
sample is wrapped in a two-slot object whose fields convert lazily, so a newest-wins queue that
overwrites a message never copies its payload.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import zenoh

from stack.runtime.session import ZenohSettings, load_settings, open_session
from stack.runtime.transport import Handle, Links, Publisher, Query, Sample, TransportError
from stack.runtime.unique import DISCOVERY_S


class ZenohSample:
    __slots__ = ("_sample",)

    def __init__(self, sample: zenoh.Sample):
        self._sample = sample

    @property
    def key(self) -> str:
        return str(self._sample.key_expr)

    @property
    def payload(self) -> bytes:
        return self._sample.payload.to_bytes()

    @property
    def encoding(self) -> str:
        return str(self._sample.encoding)

    @property
    def attachment(self) -> bytes | None:
        att = self._sample.attachment
        return att.to_bytes() if att is not None else None


class ZenohQuery:
    __slots__ = ("_query",)

    def __init__(self, query: zenoh.Query):
        self._query = query

    @property
    def key(self) -> str:
        return str(self._query.key_expr)

    @property
    def parameters(self) -> dict[str, str]:
        return {str(k): str(v) for k, v in dict(self._query.parameters).items()}  # type: ignore[call-overload]

    @property
    def payload(self) -> bytes | None:
        p = self._query.payload
        return p.to_bytes() if p is not None else None

    def reply(self, payload: bytes, encoding: str) -> None:
        self._query.reply(self._query.key_expr, payload, encoding=zenoh.Encoding(encoding))

    def finish(self) -> None:
        self._query.drop()


class ZenohTransport:
    """A Zenoh session as a Transport. `session` is the zenoh.Session itself (tests forge traffic with it)."""

    discovery_s = DISCOVERY_S

    def __init__(self, session: zenoh.Session, block_when_congested: bool = False, mode: str = "peer"):
        self.session = session
        self.mode = mode  # peer: data only over direct links; client/router: through routers
        # Lockstep: a publisher waits for room in a full transmit queue rather than drop (Zenoh's default):
        # under heavy load a slow reader (the recorder) backed the simulator's queue up, and the dropped
        # samples held that reader's ticks (and were missing from its log). Realtime nodes keep dropping.
        self.congestion = zenoh.CongestionControl.BLOCK if block_when_congested else zenoh.CongestionControl.DROP

    @classmethod
    def open(
        cls,
        settings: ZenohSettings | None = None,
        zenoh_config: str | None = None,
        identity: str | None = None,
        block_when_congested: bool = False,
    ) -> ZenohTransport:
        settings = settings or load_settings(zenoh_config, identity=identity)
        return cls(open_session(settings), block_when_congested, settings.mode)

    def publisher(self, key: str, encoding: str) -> Publisher:
        return self.session.declare_publisher(
            key, encoding=zenoh.Encoding(encoding), congestion_control=self.congestion
        )

    def subscribe(self, key: str, callback: Callable[[Sample], None]) -> Handle:
        return self.session.declare_subscriber(key, lambda sample: callback(ZenohSample(sample)))

    def queryable(self, key: str, callback: Callable[[Query], None]) -> Handle:
        return self.session.declare_queryable(key, lambda query: callback(ZenohQuery(query)))

    def token(self, key: str) -> Handle:
        return self.session.liveliness().declare_token(key)

    def watch_tokens(self, key: str, callback: Callable[[str, bool], None]) -> Handle:
        def on_sample(sample: zenoh.Sample) -> None:
            callback(str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT)

        return self.session.liveliness().declare_subscriber(key, on_sample, history=True)

    def tokens(self, key: str, timeout_s: float) -> list[str]:
        return [str(r.ok.key_expr) for r in self.session.liveliness().get(key, timeout=timeout_s) if r.ok is not None]

    def query(self, selector: str, payload: bytes | None, timeout_s: float) -> list[bytes]:
        out = []
        for reply in self.session.get(selector, payload=payload, timeout=timeout_s):
            if reply.ok is None:
                raise TransportError(f"{selector}: {reply.err.payload.to_string() if reply.err else 'no reply'}")
            out.append(reply.ok.payload.to_bytes())
        return out

    def intersects(self, pattern: str, key: str) -> bool:
        return zenoh.KeyExpr(pattern).intersects(zenoh.KeyExpr(key))

    def links(self) -> Links:
        if self.mode != "peer":
            return Links("routed", str(self.session.info.zid()))
        peers = frozenset(str(z) for z in self.session.info.peers_zid())
        return Links("peer", str(self.session.info.zid()), peers)

    def close(self) -> None:
        time.sleep(0.05)  # let the last puts leave: closing the session at once can drop them
        self.session.close()
