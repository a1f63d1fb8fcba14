"""Typed publishers and queued subscriptions over a transport port.

A subscription's transport callback only appends to its bounded queue (newest-wins or fifo, from the
topic catalog) and hands a wake-up token to the worker; decoding and the handler run on the worker
(`deliver`). Every published message carries the 20-byte header (stamp, sequence number, publisher id).
"""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable
from typing import Any

from google.protobuf.message import DecodeError, Message

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.msgs.checks import InsaneMessage
from stack.runtime.arrivals import Arrivals
from stack.runtime.guards import Rejected
from stack.runtime.status import RateLimitedWarning
from stack.runtime.transport import Sample, Transport, undeclare_quietly
from stack.runtime.wire import HEADER_SIZE, Header, pack_header, unpack_header


class Received:
    """What a handler gets besides the decoded message."""

    __slots__ = ("key", "header", "receipt_ns", "encoding")

    def __init__(self, key: str, header: Header | None, receipt_ns: int, encoding: str):
        self.key, self.header, self.receipt_ns, self.encoding = key, header, receipt_ns, encoding


class Subscription:
    """One subscribed key: its queue, counters and handler. `wake(self)` tells the worker it has an item."""

    def __init__(
        self,
        transport: Transport,
        key: str,
        cls: type[Message] | None,
        handler: Callable,
        queue: str,
        depth: int,
        label: str,
        *,
        arrivals: Arrivals,
        warnings: RateLimitedWarning,
        wake: Callable[[Any], None],
    ):
        self.key, self.cls, self.handler = key, cls, handler
        self.queue_policy, self.label = queue, label
        self.arrivals, self.warnings, self.wake = arrivals, warnings, wake
        self.items: deque = deque(maxlen=max(1, depth))
        self.received = self.dropped = self.decode_errors = self.handled = self.rejected = 0
        self._last_count = 0
        self.expected_encoding = encoding_for(cls) if cls is not None else None
        self.exact = "*" not in key
        self._handle = transport.subscribe(key, self._on_sample)

    def _on_sample(self, sample: Sample) -> None:  # transport thread: enqueue only
        # One transport thread calls this per subscription, so the deque needs no lock; the wake-up
        # token goes through a C-level SimpleQueue, the cheapest cross-thread hand-off CPython has.
        raw_att = sample.attachment
        header = unpack_header(raw_att)
        if len(self.items) == self.items.maxlen:
            self.dropped += 1
        self.received += 1
        k = (self.key if self.exact else sample.key, header.publisher_id) if header is not None else None
        problem = None
        if header is None:
            if raw_att is not None:
                problem = f"attachment of {len(raw_att)} bytes is not a {HEADER_SIZE}-byte Bushwhack header"
        elif k is not None and not self.arrivals.plausible(k[0], k[1], header.seq):
            problem = "header sequence number beyond what its publisher can have sent"
        if problem is not None:
            # a forged or corrupt header must not satisfy (or block) any lockstep barrier; a typed input
            # drops the message (the reason takes the header's place), the recorder (raw) keeps it
            self.items.append((time.time_ns(), sample, header if self.cls is None else problem))
            self.wake(self)
            return
        self.items.append((time.time_ns(), sample, header))
        if k is not None and header is not None:
            self.arrivals.enqueued(k, header.seq)
        self.wake(self)

    def deliver_next(self) -> None:  # worker thread
        """Decode the oldest queued message and run the handler on it."""
        receipt_ns, sample, header = self.items.popleft()
        self.deliver(receipt_ns, sample, header)

    def deliver(self, receipt_ns: int, sample: Sample, header: Header | str | None) -> None:  # worker thread
        if isinstance(header, str):  # marked on arrival (see _on_sample)
            self.reject(sample.key, header)
            return
        payload = sample.payload
        encoding = sample.encoding
        info = Received(self.key if self.exact else sample.key, header, receipt_ns, encoding)
        if header is not None:
            self.arrivals.handled((info.key, header.publisher_id), header.seq)
        if self.cls is None:
            self.handler(payload, info)
            self.handled += 1
            return
        if encoding != self.expected_encoding:
            self.decode_errors += 1
            self.warnings.warn(
                f"type:{self.key}",
                f"dropped message on '{info.key}': encoding '{encoding}', expected '{self.expected_encoding}'",
            )
            return
        msg = self.cls()
        try:
            msg.ParseFromString(payload)
        except (DecodeError, ValueError, RuntimeError) as e:
            self.decode_errors += 1
            self.warnings.warn(
                f"decode:{self.key}",
                f"dropped malformed {self.cls.DESCRIPTOR.full_name} on '{info.key}' ({len(payload)} bytes): {e}",
            )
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
        self.warnings.warn(
            f"rejected:{self.key}", f"rejected message on '{key}': {reason} ({self.rejected} rejected on {self.label})"
        )

    def drain(self) -> int:
        """Handle every message still queued (e.g. at shutdown, after the worker stopped); returns how many."""
        n = 0
        while self.items:
            self.deliver_next()
            n += 1
        return n

    def counters(self) -> dict[str, int]:
        return {
            "received": self.received,
            "dropped": self.dropped,
            "decode_errors": self.decode_errors,
            "rejected": self.rejected,
            "handled": self.handled,
        }

    def stats(self, dt: float) -> bw.TopicStats:
        rate = (self.received - self._last_count) / dt if dt > 0 else 0.0
        self._last_count = self.received
        return bw.TopicStats(
            topic=self.label,
            publisher=False,
            count=self.received,
            rate_hz=rate,
            dropped=self.dropped,
            decode_errors=self.decode_errors + self.rejected,
        )

    def close(self) -> None:
        undeclare_quietly(self._handle)


class RawPublisher:
    """Publishes pre-encoded payloads on any key with a given encoding (the MCAP player, bridges).
    Stamps come from `now_ns` unless given; sequence numbers count from 1."""

    def __init__(
        self,
        transport: Transport,
        key: str,
        encoding: str,
        now_ns: Callable[[], int],
        publisher_id: int,
        label: str | None = None,
    ):
        self.key, self.encoding, self.label = key, encoding, label or key
        self.now_ns, self.publisher_id = now_ns, publisher_id
        self.seq = 0
        self.count, self._last_count = 0, 0
        self.pub = transport.publisher(key, encoding)

    def publish_bytes(self, payload: bytes, stamp_ns: int | None = None) -> None:
        self.seq += 1
        stamp = self.now_ns() if stamp_ns is None else stamp_ns
        self.pub.put(payload, attachment=pack_header(stamp, self.seq, self.publisher_id))
        self.count += 1

    def stats(self, dt: float) -> bw.TopicStats:
        rate = (self.count - self._last_count) / dt if dt > 0 else 0.0
        self._last_count = self.count
        return bw.TopicStats(topic=self.label, publisher=True, count=self.count, rate_hz=rate)

    def close(self) -> None:
        undeclare_quietly(self.pub)


class TypedPublisher(RawPublisher):
    """Publishes one message type on one catalog topic; stamps and sequence-numbers every message."""

    def __init__(
        self,
        transport: Transport,
        key: str,
        cls: type[Message],
        label: str,
        now_ns: Callable[[], int],
        publisher_id: int,
    ):
        super().__init__(transport, key, encoding_for(cls), now_ns, publisher_id, label)
        self.cls = cls

    def publish(self, msg: Message, stamp_ns: int | None = None) -> int:
        if not isinstance(msg, self.cls):
            raise TypeError(f"{self.label} takes {self.cls.DESCRIPTOR.full_name}, got {type(msg).__name__}")
        self.publish_bytes(msg.SerializeToString(), stamp_ns)
        return self.seq
