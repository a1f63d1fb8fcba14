"""The runtime's parts, each alone: the in-memory transport, the worker, warnings and failures, the
arrivals ledger, the parameter server. No network, and time from a clock the test moves."""

from __future__ import annotations

import json
import logging
import threading

import pytest
import zenoh

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.arrivals import Arrivals
from stack.runtime.clock import ManualClock
from stack.runtime.demo_nodes import TalkerParams
from stack.runtime.guards import SeqGuard
from stack.runtime.memory_transport import MemoryBus, intersects
from stack.runtime.params import ParamSet
from stack.runtime.paramserver import ParamServer
from stack.runtime.status import FailureLog, RateLimitedWarning
from stack.runtime.transport import TransportError
from stack.runtime.worker import Worker
from tests.conftest import wait_until


@pytest.mark.parametrize(
    "a, b",
    [
        ("bw/r/**", "bw/r/a/b"),
        ("bw/r/*/ack", "bw/r/mapping/ack"),
        ("bw/r/*/ack", "bw/r/a/b/ack"),
        ("bw/r/@lockstep/*", "bw/r/@lockstep/mapping"),
        ("bw/r/**", "bw/r/@alive/x"),
        ("bw/r/**", "bw/r/n/@param"),
        ("bw/r/*", "bw/r/@alive"),
        ("bw/**/ack", "bw/r/x/ack"),
        ("bw/*/x", "bw/**"),
        ("a/*", "a"),
        ("a/**", "a"),
        ("bw/r/n/@param/set", "bw/r/n/@param"),
        ("bw/r/**", "bw/q/x"),
        ("a/**/c", "a/c"),
        ("a/**/c", "a/b/d/c"),
        ("bw/r/@alive/*", "bw/r/@alive/x/y"),
        ("**/@alive/x", "bw/r/@alive/x"),
    ],
)
def test_memory_key_expressions_match_as_zenohs_do(a, b):
    assert intersects(a, b) == zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))


def test_memory_bus_delivers_in_order_only_what_was_put_after_subscribing():
    bus = MemoryBus()
    pub_side, sub_side = bus.session(), bus.session()
    pub = pub_side.publisher("bw/r/a/x", "application/octet-stream")
    pub.put(b"before")
    heard: list[tuple[str, bytes, bytes | None, str]] = []
    sub_side.subscribe("bw/r/*/x", lambda s: heard.append((s.key, s.payload, s.attachment, s.encoding)))
    for i in range(50):
        pub.put(str(i).encode(), attachment=b"h" if i == 0 else None)
    assert bus.settle()
    assert [p for _, p, _, _ in heard] == [str(i).encode() for i in range(50)]
    assert heard[0] == ("bw/r/a/x", b"0", b"h", "application/octet-stream") and heard[1][2] is None
    pub_side.close()
    with pytest.raises(TransportError):
        pub.put(b"after close")


def test_an_idle_bus_leaves_no_thread_behind():
    bus = MemoryBus()
    session = bus.session()
    heard: list[bytes] = []
    session.subscribe("bw/r/x", lambda s: heard.append(s.payload))
    session.publisher("bw/r/x", "application/octet-stream").put(b"1")
    name = f"memory-bus-{id(bus):x}"
    assert bus.settle()
    assert wait_until(lambda: name not in {t.name for t in threading.enumerate()}, 10)
    session.publisher("bw/r/x", "application/octet-stream").put(b"2")  # and it starts again when needed
    assert bus.settle() and heard == [b"1", b"2"]
    session.close()


def test_memory_tokens_are_reported_with_history_and_vanish_with_their_session():
    bus = MemoryBus()
    a, b, watcher = bus.session(), bus.session(), bus.session()
    a.token("bw/r/@alive/a")
    events: list[tuple[str, bool]] = []
    watcher.watch_tokens("bw/r/@alive/*", lambda key, alive: events.append((key, alive)))
    b.token("bw/r/@alive/b")
    assert bus.settle() and events == [("bw/r/@alive/a", True), ("bw/r/@alive/b", True)]
    assert sorted(watcher.tokens("bw/r/@alive/*", 0)) == ["bw/r/@alive/a", "bw/r/@alive/b"]
    a.close()
    assert bus.settle() and events[-1] == ("bw/r/@alive/a", False)
    assert watcher.tokens("bw/r/@alive/*", 0) == ["bw/r/@alive/b"]


def test_memory_query_waits_for_answers_given_later_on_another_thread():
    bus = MemoryBus()
    server, client = bus.session(), bus.session()
    pending = []
    asked = threading.Event()
    server.queryable("bw/r/n/@srv/echo", lambda q: (pending.append(q), asked.set()))

    def answer() -> None:  # later, on another thread, as a node's worker would
        assert asked.wait(10)
        q = pending[0]
        q.reply(json.dumps({"a": q.parameters["a"], "body": q.payload.decode()}).encode(), "application/json")
        q.finish()

    t = threading.Thread(target=answer)
    t.start()
    replies = client.query("bw/r/n/@srv/echo?a=1;b=2", b"hi", 10.0)
    t.join(10)
    assert [json.loads(r) for r in replies] == [{"a": "1", "body": "hi"}]
    assert client.query("bw/r/nobody/@srv/echo", None, 10.0) == []  # no queryable: no wait, no reply


def test_worker_runs_jobs_in_order_and_timers_when_due_on_its_own_clock():
    clock = ManualClock(100.0)
    ran: list = []
    failures: list = []
    w = Worker(on_failure=lambda key, what, e: failures.append((key, what, str(e))), clock=clock)
    w.every(1.0, lambda: ran.append(("timer", clock())))
    w.submit(lambda: ran.append("a"))

    def broken() -> None:
        raise RuntimeError("boom")

    w.submit(broken)
    w.submit(lambda: ran.append("b"))
    assert w.process_pending() == 3 and ran == ["a", "b"]
    assert failures == [("handler:broken", "handler for broken failed", "boom")]  # and the worker went on
    clock.advance(0.5)
    assert w.process_pending() == 0
    clock.advance(0.5)
    assert w.process_pending() == 1 and ran[-1] == ("timer", 101.0)
    clock.advance(1.0)
    assert w.process_pending() == 1 and ran[-1] == ("timer", 102.0)
    w.stop()
    assert w.stopping and not w.spin_once(0.0)


def test_warnings_are_rate_limited_per_key_and_failures_keep_their_first_traceback(caplog):
    clock = ManualClock()
    log = logging.getLogger("bw.test_parts")
    warnings = RateLimitedWarning(log, period_s=5.0, clock=clock)
    failures = FailureLog(log, warnings)
    with caplog.at_level(logging.WARNING, logger="bw.test_parts"):
        for _ in range(3):
            warnings.warn("k", "first")
        warnings.warn("other", "another key")
        clock.advance(5.0)
        warnings.warn("k", "again")
        for _ in range(2):
            try:
                raise ValueError("bad value")
            except ValueError as e:
                failures.report("handler:x", "handler for x failed", e)
    assert [r.getMessage() for r in caplog.records] == [
        "first",
        "another key",
        "again (2 more suppressed)",
        "handler for x failed",
        "handler for x failed: ValueError: bad value",
    ]
    assert caplog.records[3].exc_info is not None and caplog.records[4].exc_info is None


def test_arrivals_wait_only_for_keys_subscribed_and_see_queued_before_handled():
    arrivals = Arrivals(SeqGuard(), intersects)
    arrivals.subscribed("bw/r/mapping/grid")
    arrivals.subscribed("bw/r/sim/*")
    announced = [
        bw.PublishedSeq(key="bw/r/mapping/grid", seq=3),
        bw.PublishedSeq(key="bw/r/sim/pose", seq=2),
        bw.PublishedSeq(key="bw/r/control/wheel_cmd", seq=99),
    ]  # not subscribed: not waited for
    assert not arrivals.has_seen(7, announced, queued=True)
    arrivals.enqueued(("bw/r/mapping/grid", 7), 3)
    threading.Thread(target=arrivals.enqueued, args=(("bw/r/sim/pose", 7), 2)).start()
    assert arrivals.wait_enqueued(7, announced, 10.0)
    assert not arrivals.has_seen(7, announced)  # queued, not handled yet
    assert not arrivals.has_seen(8, announced, queued=True)  # another publisher's numbers are its own
    arrivals.handled(("bw/r/mapping/grid", 7), 3)
    arrivals.handled(("bw/r/sim/pose", 7), 2)
    assert arrivals.has_seen(7, announced)
    assert not arrivals.wait_enqueued(7, [bw.PublishedSeq(key="bw/r/sim/pose", seq=3)], 0.01)


def test_arrivals_given_up_are_not_waited_for_again_and_a_late_one_still_counts():
    arrivals = Arrivals(SeqGuard(), intersects)
    arrivals.subscribed("bw/r/sim/*")
    lost = [bw.PublishedSeq(key="bw/r/sim/truth_map", seq=1), bw.PublishedSeq(key="bw/r/sim/pose", seq=4)]
    arrivals.handled(("bw/r/sim/pose", 7), 4)
    assert not arrivals.has_seen(7, lost)  # the truth map never came
    arrivals.give_up(7, lost)  # its tick was handled without it
    assert arrivals.has_seen(7, lost)  # the next tick's announcement names it again: not waited for
    assert not arrivals.has_seen(7, [bw.PublishedSeq(key="bw/r/sim/truth_map", seq=2)])  # a newer one is
    arrivals.handled(("bw/r/sim/truth_map", 7), 1)  # the late message itself arrives after all
    assert arrivals.has_seen(7, lost)


def test_param_server_validates_refuses_and_rolls_back_and_publishes_each_change():
    events: list[bw.ParamEvent] = []

    def hook(name: str, old: object, new: object) -> None:
        if new == 13.0:
            raise ValueError("left: 13 is unlucky")

    server = ParamServer(
        ParamSet(TalkerParams),
        "talker",
        publish_event=events.append,
        now_ns=lambda: 42,
        on_change=hook,
        log=logging.getLogger("bw.test_parts"),
    )
    assert server.set("left", 2.5, "cli") == (True, "")
    ok, reason = server.set("rate_hz", -1)
    assert not ok and "rate_hz" in reason and "must be in (0, 10000]" in reason
    assert server.set("left", 13.0) == (False, "left: 13 is unlucky")
    ok, reason = server.set("nope", 1)
    assert not ok and "no parameter 'nope'" in reason
    assert server.params.as_dict() == {"rate_hz": 10.0, "left": 2.5}  # refused changes left nothing behind
    assert [(e.name, e.old_value_json, e.new_value_json, e.source, e.stamp_ns) for e in events] == [
        ("left", "1.0", "2.5", "cli", 42)
    ]
