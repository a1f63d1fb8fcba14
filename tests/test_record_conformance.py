"""The MCAP project's 416 conformance files (tests/data/mcap_conformance, made by its own generator):
every one is valid, so `log info` and replay must read each, with the generator's message counts."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from stack.record.loginfo import summarise
from stack.record.playback import Playback, PlayOptions
from stack.record.player import Player
from stack.runtime.node import Node, Received
from tests.conftest import Spinning, wait_until

ROOT = Path(__file__).parent / "data" / "mcap_conformance"
EXPECTED: dict[str, dict[str, int]] = json.loads((ROOT / "expectations.json").read_text())
# One file of each kind that used to end in a traceback (a chunk index without the channel and
# schema records in the summary), and the plainest ones around them.
SAMPLE = [
    "TenMessages/TenMessages-ch-chx-mx-st-sum.mcap",
    "TenMessages/TenMessages-ch-chx-pad.mcap",
    "OneMessage/OneMessage-ch-chx-mx-rsh.mcap",
    "OneSchemalessMessage/OneSchemalessMessage-ch-chx-mx-sum.mcap",
    "TenMessages/TenMessages.mcap",
    "OneMetadata/OneMetadata-mdx-pad-st-sum.mcap",
    "NoData/NoData.mcap",
]


def test_the_committed_files_are_the_generators_416():
    on_disk = sorted(str(p.relative_to(ROOT)) for p in ROOT.rglob("*.mcap"))
    assert on_disk == sorted(EXPECTED) and len(on_disk) == 416
    assert all(name in EXPECTED for name in SAMPLE)
    assert sum(e["messages"] for e in EXPECTED.values()) == 228 * 1 + 154 * 10


def test_info_reads_every_file_with_the_generators_message_counts():
    wrong = {}
    for name, expected in EXPECTED.items():
        info = summarise(ROOT / name)
        topics = {t["topic"]: t["count"] for t in info["topics"]}
        if info["messages"] != expected["messages"] or topics != (
            {"example": expected["messages"]} if expected["messages"] else {}
        ):
            wrong[name] = (info["messages"], topics)
    assert not wrong


def test_playback_plays_every_message_of_every_file():
    wrong = {}
    for name, expected in EXPECTED.items():
        playback = Playback(ROOT / name, PlayOptions(rate=0, clock_hz=0))
        played = [e for e in playback.events() if not e.synthetic]
        if len(played) != expected["messages"] or playback.selected_count() != expected["messages"]:
            wrong[name] = (len(played), playback.selected_count())
        elif played and {(e.key, e.payload) for e in played} != {("example", b"\x01\x02\x03")}:
            wrong[name] = "content"
    assert not wrong


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "stack.cli", *args], capture_output=True, text=True, timeout=120)


def _published(stderr: str) -> int:
    """The message count of the player's last progress line."""
    return int(re.findall(r"(\d+) msgs", stderr)[-1])


@pytest.mark.parametrize("name", SAMPLE[:4])
def test_cli_info_and_replay_as_fast_as_possible(name):
    info = _cli("log", "info", str(ROOT / name), "--json")
    assert info.returncode == 0 and "Traceback" not in info.stderr, info.stderr
    assert json.loads(info.stdout)["messages"] == EXPECTED[name]["messages"]
    played = _cli("replay", str(ROOT / name), "--rate", "0", "--clock-hz", "0", "--delay", "0", "--no-keys")
    assert played.returncode == 0 and "Traceback" not in played.stderr, played.stderr
    assert _published(played.stderr) == EXPECTED[name]["messages"]


class ExampleSink(Node):
    """Hears the conformance files' one topic, 'example' (a key outside any namespace)."""

    module = "sink"

    def setup(self) -> None:
        self.got: list[bytes] = []
        self.subscribe("example", self.on_msg, raw=True, queue="fifo", depth=1000)

    def on_msg(self, payload: bytes, info: Received) -> None:
        self.got.append(payload)


def test_a_replayed_file_without_channels_in_its_summary_reaches_a_subscriber(robot):
    name = SAMPLE[0]
    with Spinning(ExampleSink(robot=robot)) as sink:
        player = Player(
            str(ROOT / name), PlayOptions(rate=0, clock_hz=0, delay_s=1.0), robot=robot, progress=False, keyboard=False
        )
        try:
            player.run()
        finally:
            player.close()
        assert player.published == 10
        assert wait_until(lambda: len(sink.got) == 10, 10), len(sink.got)
        assert set(sink.got) == {b"\x01\x02\x03"}


@pytest.mark.slow
def test_cli_info_and_replay_on_all_416_files_end_without_a_traceback(capsys):
    """The command-line code itself (stack.cli.main, in this process: 832 interpreter starts would take
    most of an hour on a busy machine); any exception escaping it would be a traceback."""
    from stack.cli import main

    failures = {}
    for name, expected in EXPECTED.items():
        codes = (main(["log", "info", str(ROOT / name), "--json"]),)
        info = capsys.readouterr()
        codes += (main(["replay", str(ROOT / name), "--rate", "0", "--clock-hz", "0", "--delay", "0", "--no-keys"]),)
        played = capsys.readouterr()
        if codes != (0, 0):
            failures[name] = (info.err + played.err)[-300:]
        elif (json.loads(info.out)["messages"], _published(played.err)) != (expected["messages"],) * 2:
            failures[name] = "counts"
    assert not failures
