"""Nodes in one process on the in-memory transport: pub/sub, headers, parameters, services, status,
liveliness and id clashes, stepped by hand (settle the bus, run the worker) on a manual clock."""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass

import pytest

from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.runtime.clock import ManualClock
from stack.runtime.demo_nodes import Listener, Talker
from stack.runtime.memory_transport import MemoryBus
from stack.runtime.node import Node
from stack.runtime.unique import DuplicateNode
from stack.runtime.wire import unpack_header


@dataclass
class GainParams:
    gain: float = 1.0

    def validate(self) -> None:
        if self.gain < 0:
            raise ValueError("gain: must be >= 0")


class Gain(Node):
    """Refuses a gain of exactly 13 in its hook (after validation); serves `double`."""

    module = "mapping"
    Params = GainParams

    def setup(self) -> None:
        self.changes: list[tuple[str, object, object]] = []
        self.service("double", lambda req: {"ok": True, "value": 2 * req["x"] * self.p.gain})

    def on_param_change(self, name: str, old: object, new: object) -> None:
        if new == 13.0:
            raise ValueError("gain: 13 is refused by the node")
        self.changes.append((name, old, new))


def _query(session, selector: str, body: object = None) -> dict:
    replies = session.query(selector, None if body is None else json.dumps(body).encode(), 10.0)
    assert len(replies) == 1, replies
    return json.loads(replies[0])


def test_talker_to_listener_stepped_by_hand_with_headers_and_counters():
    bus = MemoryBus()
    listener = Listener(robot="r", transport=bus.session())
    talker = Talker(robot="r", transport=bus.session(), overrides={"left": 1.5})
    raw: list[tuple[bytes | None, str]] = []
    tap = bus.session()
    tap.subscribe("bw/r/control/wheel_cmd", lambda s: raw.append((s.attachment, s.encoding)))
    try:
        for _ in range(3):
            talker.tick()
            assert bus.settle()
            assert listener.process_pending() == 1
        assert listener.count == 3 and listener.last.left == 1.5 and listener.last.right == -1.5
        headers = [unpack_header(att) for att, _ in raw]
        assert [h.seq for h in headers] == [1, 2, 3] and {h.publisher_id for h in headers} == {talker.publisher_id}
        assert {enc for _, enc in raw} == {encoding_for("bushwhack.WheelCommand")}
        # newest-wins, depth 1: three commands queued before the worker runs leave the newest
        for _ in range(3):
            talker.tick()
        assert bus.settle() and listener.process_pending() == 1
        assert listener.stats()["control/wheel_cmd"] == {
            "received": 6,
            "dropped": 2,
            "decode_errors": 0,
            "rejected": 0,
            "handled": 4,
        }
    finally:
        talker.close()
        listener.close()
        tap.close()


def test_garbage_and_wrong_encoding_are_counted_and_the_listener_goes_on():
    bus = MemoryBus()
    listener = Listener(robot="r", transport=bus.session())
    forger = bus.session()
    pub = forger.publisher("bw/r/control/wheel_cmd", encoding_for("bushwhack.WheelCommand"))
    json_pub = forger.publisher("bw/r/control/wheel_cmd", "application/json")
    try:
        for payload, p in [
            (b"\xff\xff\xff garbage", pub),
            (bw.WheelCommand(left=1).SerializeToString(), json_pub),
            (bw.WheelCommand(left=7).SerializeToString(), pub),
            (b"", pub),
        ]:  # an empty payload is a valid, all-default message
            p.put(payload, attachment=b"short" if payload == b"" else None)
            assert bus.settle()
            listener.process_pending()
        stats = listener.stats()["control/wheel_cmd"]
        assert (stats["decode_errors"], stats["rejected"], stats["handled"]) == (2, 1, 1) and listener.last.left == 7
    finally:
        listener.close()
        forger.close()


def test_parameters_over_the_transport_are_validated_hooked_and_recorded_as_events():
    bus = MemoryBus()
    node = Gain("gain", robot="r", transport=bus.session())
    events: list[bw.ParamEvent] = []
    watcher = Node("watcher", robot="r", transport=bus.session())
    watcher.subscribe("gain/param_event", lambda m, _: events.append(m))
    client = bus.session()
    spinning = threading.Thread(target=node.run, daemon=True)
    spinning.start()
    try:
        assert _query(client, "bw/r/gain/@param?op=list") == {"ok": True, "node": "gain", "params": {"gain": 1.0}}
        assert _query(client, "bw/r/gain/@param/set?name=gain;source=test", 2.0) == {
            "ok": True,
            "node": "gain",
            "name": "gain",
            "value": 2.0,
        }
        refused = _query(client, "bw/r/gain/@param/set?name=gain", 13.0)
        assert not refused["ok"] and refused["error"] == "gain: 13 is refused by the node"
        invalid = _query(client, "bw/r/gain/@param/set?name=gain", -1)
        assert not invalid["ok"] and "must be >= 0" in invalid["error"]
        assert _query(client, "bw/r/gain/@param?op=get;name=gain")["value"] == 2.0  # rolled back
        assert "value is not JSON" in json.loads(client.query("bw/r/gain/@param/set?name=gain", b"{", 10.0)[0])["error"]
        assert _query(client, "bw/r/gain/@param?op=set")["error"].startswith("op 'set': @param lists and gets")
        assert _query(client, "bw/r/gain/@srv/double", {"x": 4}) == {"ok": True, "value": 16.0}
        assert _query(client, "bw/r/gain/@srv/double", {}) == {"ok": False, "error": "KeyError: 'x'"}
        assert node.changes == [("gain", 1.0, 2.0)] and node.set_param("gain", 3.0) == (True, "")
        assert bus.settle() and watcher.process_pending() == 2
        assert [(e.name, json.loads(e.old_value_json), json.loads(e.new_value_json), e.source) for e in events] == [
            ("gain", 1.0, 2.0, "test"),
            ("gain", 2.0, 3.0, "local"),
        ]
    finally:
        node.stop()
        spinning.join(10)
        node.close()
        watcher.close()
        client.close()


def test_status_on_the_nodes_clock_reports_rates_and_logs_reach_the_log_topic():
    bus = MemoryBus()
    clock = ManualClock(0.0)
    talker = Talker(robot="r", transport=bus.session(), clock=clock, overrides={"rate_hz": 4.0})
    statuses: list[bw.NodeStatus] = []
    logs: list[str] = []
    watcher = Node("watcher", robot="r", transport=bus.session())
    watcher.subscribe("control/status", lambda m, _: statuses.append(m))
    watcher.subscribe("control/log", lambda m, _: logs.append(m.message))
    try:
        assert talker.process_pending() == 0  # nothing is due before the clock moves
        for _ in range(4):  # one simulated second: a command every 0.25 s, the status at 1 s
            clock.advance(0.25)
            talker.process_pending()
        talker.log.info("hello from the talker")
        assert bus.settle() and watcher.process_pending() >= 2
        assert len(statuses) == 1
        st = statuses[0]
        cmd = next(t for t in st.topics if t.topic == "control/wheel_cmd")
        assert st.node == "control" and st.state == "running" and st.module == "control" and st.uptime_s == 1.0
        # the status and the fourth command fall due at the same instant; whichever ran first, the rate
        # is the commands counted over the node's one simulated second
        assert cmd.publisher and cmd.count in (3, 4) and cmd.rate_hz == cmd.count / 1.0
        assert "hello from the talker" in logs
    finally:
        talker.close()
        watcher.close()


def test_a_live_id_is_refused_and_liveliness_is_watched_on_the_worker():
    bus = MemoryBus()
    seen: list[tuple[str, bool]] = []
    watcher = Node("watcher", robot="r", transport=bus.session())
    watcher.watch_alive(lambda name, alive: seen.append((name, alive)))
    first = Node("talker", robot="r", transport=bus.session())
    try:
        with pytest.raises(DuplicateNode, match="node 'talker' in namespace 'r' is already alive"):
            Node("talker", robot="r", transport=bus.session())
        Node("talker", robot="other", transport=bus.session()).close()
    finally:
        first.close()
    assert bus.settle() and watcher.process_pending() >= 3
    assert seen[0] == ("watcher", True) and ("talker", True) in seen and seen[-1] == ("talker", False)
    watcher.close()
