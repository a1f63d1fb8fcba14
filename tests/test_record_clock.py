"""One clock per log, each log line once: a lockstep launch recorded, read back from the MCAP file."""

from __future__ import annotations

import collections
import logging

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from stack.runtime.client import GraphClient
from stack.runtime.status import TopicLogHandler
from tests.fakes import Launch


def test_a_log_record_is_published_once_although_root_and_node_loggers_both_have_the_handler():
    published = []
    handler = TopicLogHandler("n", lambda msg, stamp: published.append(msg.message), lambda: 7, lambda: True)
    node_log, root = logging.getLogger("bw.test_once"), logging.getLogger()
    node_log.addHandler(handler)
    root.addHandler(handler)  # as stack/runtime/main.py does, so library logs reach the topic too
    try:
        node_log.warning("stalled")
        logging.getLogger("some.library").warning("library line")
    finally:
        node_log.removeHandler(handler)
        root.removeHandler(handler)
    assert published == ["stalled", "library line"]


def test_lockstep_log_has_sim_time_stamps_only_and_every_log_line_once(tmp_path, robot):
    out = tmp_path / "run.mcap"
    body = f"""\
    time: lockstep
    modules:
      - id: recorder
        module: stack.record.recorder
        lockstep: true
        set: {{output: "{out}"}}
      - id: ticker
        module: stack.launcher.testing_nodes
        args: [ticker]
        set: {{period_s: 0.01, timeout_s: 2.0}}
        depends_on: [recorder]
      - id: stepper
        module: stack.launcher.testing_nodes
        args: [stepper]
        lockstep: true
        depends_on: [ticker]
    """
    with Launch(tmp_path, robot, body) as launch:
        launch.wait_all_alive()
        with GraphClient(robot) as c:
            assert sum(1 for _ in c.echo("sim/clock", count=100, timeout_s=30)) == 100
        assert launch.terminate()[0] == 0, launch.output()
    stamps: dict[str, list[int]] = collections.defaultdict(list)
    lines = collections.Counter()
    with open(out, "rb") as f:
        for _, channel, message, decoded in make_reader(
            f, decoder_factories=[DecoderFactory()]
        ).iter_decoded_messages():
            topic = channel.topic.split("/", 2)[2]
            stamps[topic].append(message.publish_time)
            if topic.endswith("/log"):
                lines[(topic, decoded.file, decoded.line, decoded.message, decoded.timestamp.ToNanoseconds())] += 1
    clock_end = max(stamps["sim/clock"])
    assert clock_end < 10**12  # sim time: seconds since the start, not the wall clock's 1.8e18 ns
    launcher = {t: v for t, v in stamps.items() if t.startswith("launcher/")}
    assert "launcher/log" in launcher and "launcher/node_event" in launcher
    assert all(max(v) <= clock_end for v in stamps.values()), {t: max(v) for t, v in stamps.items()}
    assert lines and all(n == 1 for n in lines.values()), [k for k, n in lines.items() if n > 1]
