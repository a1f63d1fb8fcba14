"""Runtime over real Zenoh on loopback, with separate processes."""

from __future__ import annotations

import json
import signal
import time
from pathlib import Path

import pytest

from stack.config import ConfigError
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.runtime.client import GraphClient
from stack.runtime.demo_nodes import Listener, Talker
from tests.conftest import Spinning, wait_until


def test_round_trip_between_processes(robot, spawn):
    with Spinning(Listener(robot=robot)) as listener:
        spawn("stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=50", "--set", "left=1.5")
        assert wait_until(lambda: listener.count >= 20, 10)
        assert listener.last.left == 1.5 and listener.last.right == -1.5
        stats = listener.stats()["control/wheel_cmd"]
        assert stats["decode_errors"] == 0 and stats["handled"] >= 20


def test_headers_carry_stamp_and_consecutive_sequence(robot):
    seen = []
    with Spinning(Talker(robot=robot, overrides={"rate_hz": 200.0})):
        with GraphClient(robot) as c:
            for _, header, msg in c.echo("control/wheel_cmd", count=30, timeout_s=10):
                seen.append((header.seq, header.stamp_ns, msg.left))
    seqs = [s for s, _, _ in seen]
    assert len(seqs) == 30
    assert seqs == list(range(seqs[0], seqs[0] + 30)), "sequence numbers must be consecutive"
    stamps = [t for _, t, _ in seen]
    assert stamps == sorted(stamps) and abs(stamps[-1] - time.time_ns()) < 5e9


def test_param_set_from_another_process_changes_behaviour_and_is_an_event(robot, spawn):
    talker = spawn("stack.runtime.demo_nodes", "talker", "--robot", robot, "--set", "rate_hz=50")
    events: list[bw.ParamEvent] = []
    with Spinning(Listener(robot=robot)) as listener:
        listener.subscribe("control/param_event", lambda m, _: events.append(m))
        assert wait_until(lambda: listener.count > 0, 10)
        with GraphClient(robot) as c:
            assert c.param_get("control", "left")["value"] == 1.0
            reply = c.param_set("control", "left", 2.5)
            assert reply["ok"], reply
            bad = c.param_set("control", "rate_hz", -3)
            assert not bad["ok"] and "rate_hz" in bad["error"] and "must be in" in bad["error"]
            unknown = c.param_set("control", "nope", 1)
            assert not unknown["ok"] and "nope" in unknown["error"]
            assert c.param_list("control")["params"] == {"rate_hz": 50.0, "left": 2.5}
        assert wait_until(lambda: listener.last.left == 2.5, 5)
        assert wait_until(lambda: len(events) == 1, 5)
        assert events[0].name == "left" and json.loads(events[0].new_value_json) == 2.5
        assert json.loads(events[0].old_value_json) == 1.0 and events[0].source == "cli"
    talker.terminate()


def test_liveliness_token_disappears_after_sigkill(robot, spawn):
    talker = spawn("stack.runtime.demo_nodes", "talker", "--robot", robot)
    with GraphClient(robot) as c:
        assert wait_until(lambda: "control" in c.alive(0.5), 10)
        talker.send_signal(signal.SIGKILL)
        assert wait_until(lambda: "control" not in c.alive(0.3), 20)  # how soon: a figure, not a test


def test_garbage_on_typed_topic_is_counted_and_node_keeps_running(robot, caplog):
    with Spinning(Listener(robot=robot)) as listener:
        with GraphClient(robot) as c:
            key = c.key("control/wheel_cmd")
            typed = c.session.declare_publisher(key, encoding=encoding_for("bushwhack.WheelCommand"))
            as_json = c.session.declare_publisher(key, encoding="application/json")
            # put only once the listener's subscription is routed to us (what is put before is lost)
            assert wait_until(lambda: typed.matching_status.matching and as_json.matching_status.matching, 10)
            errors = lambda: listener.stats()["control/wheel_cmd"]["decode_errors"]  # noqa: E731
            # wheel_cmd is a newest-wins queue of depth 1: send one at a time so none is overwritten
            for i in range(5):
                typed.put(b"\xff\xff\xff garbage")
                assert wait_until(lambda i=i: errors() == i + 1, 10)
            as_json.put(bw.WheelCommand(left=1).SerializeToString())
            assert wait_until(lambda: errors() == 6, 10)
            typed.put(bw.WheelCommand(left=7).SerializeToString())
            assert wait_until(lambda: listener.count == 1, 10)
            typed.undeclare()
            as_json.undeclare()
        stats = listener.stats()["control/wheel_cmd"]
        assert stats["decode_errors"] == 6 and listener.last.left == 7
    text = caplog.text
    assert "control/wheel_cmd" in text and "malformed" in text and "suppressed" not in text.split("\n")[0]


def test_sigterm_exits_zero(robot, spawn):
    talker = spawn("stack.runtime.demo_nodes", "talker", "--robot", robot)
    with GraphClient(robot) as c:
        assert wait_until(lambda: "control" in c.alive(0.5), 10)
    talker.send_signal(signal.SIGTERM)
    assert talker.wait(20) == 0


def test_bad_parameter_file_names_file_and_field(tmp_path: Path, robot):
    bad = tmp_path / "talker.yaml"
    bad.write_text("rate_hz: fast\n")
    with pytest.raises(ConfigError) as e:
        Talker(robot=robot, params_file=str(bad))
    assert str(bad) in str(e.value) and "rate_hz" in str(e.value) and "number" in str(e.value)
    bad.write_text("rate_hz: 10\nspeed: 3\n")
    with pytest.raises(ConfigError, match="field 'speed'.*unknown key"):
        Talker(robot=robot, params_file=str(bad))


def test_bad_parameter_file_fails_process_with_reason(tmp_path: Path, robot, spawn):
    bad = tmp_path / "talker.yaml"
    bad.write_text("rate_hz: -5\n")
    p = spawn("stack.runtime.demo_nodes", "talker", "--robot", robot, "--params", str(bad))
    out, _ = p.communicate(timeout=20)
    assert p.returncode == 2 and str(bad) in out and "rate_hz" in out and "must be in" in out


def test_status_reports_rates_and_logs_are_published(robot):
    logs = []
    with Spinning(Talker(robot=robot, overrides={"rate_hz": 100.0})) as talker:
        with Spinning(Listener(robot=robot)) as listener:
            listener.subscribe("control/log", lambda m, _: logs.append(m.message))
            # say it until it is heard: a log line published before the route to the listener forms is lost
            assert wait_until(
                lambda: talker.log.info("hello from the talker") or any("hello from the talker" in m for m in logs),
                10,
                period_s=0.1,
            )
            with GraphClient(robot) as c:
                statuses = c.statuses(2.2)
    st = statuses["control"]
    rates = {t.topic: t.rate_hz for t in st.topics if t.publisher}
    # reported over Zenoh; the exact rate arithmetic is checked on a manual clock (test_runtime_inprocess.py)
    assert rates["control/wheel_cmd"] > 0 and st.module == "control" and st.state == "running"
