"""What the player publishes, in which order and when (pure: no middleware).

Timing follows log_time (the recorder's receipt time): that is the order and spacing in which the
stack saw the messages, and it is monotonic in the file whatever clock the publishers stamped with.
Each message is republished with its original stamp (publish_time) as the header stamp.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from pathlib import Path

from mcap.records import Channel, Schema

from stack.msgs.catalog import lookup_topic
from stack.record.patterns import TopicFilter, key_robot, remap_key, topic_path
from stack.record.reading import iter_messages, read_index, wire_encoding

CLOCK_PATH = "sim/clock"
DEFAULT_EXCLUDE = ["*/status", "*/ack"]  # live-graph state of the recorded nodes, not the story


@dataclasses.dataclass
class PlayOptions:
    rate: float = 1.0
    loop: bool = False
    start_s: float | None = None
    end_s: float | None = None
    include: list[str] = dataclasses.field(default_factory=list)
    exclude: list[str] = dataclasses.field(default_factory=list)
    all_topics: bool = False  # also replay */status and */ack
    remaps: list[tuple[str, str]] = dataclasses.field(default_factory=list)
    allow_actuation: bool = False
    clock_hz: float = 20.0  # synthesised clock when the log has none (0 = no clock)
    lockstep: bool = False
    lockstep_timeout_s: float = 10.0
    wait_for: list[str] = dataclasses.field(default_factory=list)
    delay_s: float = 0.5


@dataclasses.dataclass
class Route:
    """Where one recorded channel goes (or why not)."""

    key: str
    encoding: str
    is_clock: bool
    skip: str = ""  # reason, '' = replayed


@dataclasses.dataclass
class Event:
    log_time: int
    key: str
    encoding: str
    payload: bytes
    stamp_ns: int
    is_clock: bool
    synthetic: bool = False
    tick: int = 0


def due_s(anchor_s: float, anchor_log_ns: int, log_time_ns: int, rate: float) -> float:
    """When (on the clock that read `anchor_s` at log time `anchor_log_ns`) a message logged at
    `log_time_ns` is due at `rate` × recorded speed (rate > 0)."""
    return anchor_s + (log_time_ns - anchor_log_ns) * 1e-9 / rate


def is_actuator(key: str) -> bool:
    try:
        return lookup_topic(topic_path(key)).actuator
    except KeyError:
        return False


class Playback:
    """The selected, remapped message stream of one log, plus a synthesised clock if it has none."""

    def __init__(self, path: str | Path, options: PlayOptions):
        self.path, self.options = Path(path), options
        exclude = list(options.exclude) + ([] if options.all_topics else DEFAULT_EXCLUDE)
        self.filter = TopicFilter(options.include, exclude)
        index = read_index(path)  # LogError naming the file when it is damaged or was cut short
        self.log_start_ns, self.log_end_ns = index.start_ns, index.end_ns
        self.routes: dict[int, Route] = {
            cid: self._route(index.schemas.get(ch.schema_id), ch) for cid, ch in index.channels.items()
        }
        self.counts = dict(index.message_counts)
        self.has_clock = any(r.is_clock and not r.skip for r in self.routes.values())
        self.start_ns = self.log_start_ns + int((options.start_s or 0.0) * 1e9)
        self.end_ns = (
            self.log_end_ns
            if options.end_s is None
            else min(self.log_end_ns, self.log_start_ns + int(options.end_s * 1e9))
        )
        self.skipped_actuators = sorted({r.key for r in self.routes.values() if r.skip == "actuator"})

    def _route(self, schema: Schema | None, channel: Channel) -> Route:
        key = remap_key(channel.topic, self.options.remaps)
        route = Route(key, wire_encoding(schema, channel), topic_path(channel.topic) == CLOCK_PATH)
        if not self.filter(channel.topic):
            route.skip = "filtered"
        elif is_actuator(channel.topic) and not self.options.allow_actuation:
            route.skip = "actuator"
        return route

    @property
    def robot(self) -> str | None:
        """The namespace the replayed keys land in."""
        for r in self.routes.values():
            robot = key_robot(r.key)
            if robot and not r.skip:
                return robot
        return None

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.end_ns - self.start_ns) * 1e-9)

    def selected_count(self) -> int:
        return sum(n for cid, n in self.counts.items() if not self.routes[cid].skip)

    def events(self) -> Iterator[Event]:
        """Messages in log-time order within [start, end]; synthetic clock ticks interleaved after
        the messages of their instant, as the simulator does."""
        period = int(1e9 / self.options.clock_hz) if self.options.clock_hz > 0 and not self.has_clock else 0
        next_tick = self.start_ns
        tick = 0
        for _, channel, message in iter_messages(self.path, None, self.start_ns, self.end_ns + 1):
            route = self.routes.get(channel.id)
            if route is None or route.skip:
                continue
            while period and next_tick < message.log_time:
                yield self._tick(tick, next_tick)
                tick, next_tick = tick + 1, next_tick + period
            yield Event(message.log_time, route.key, route.encoding, message.data, message.publish_time, route.is_clock)
        while period and next_tick <= self.end_ns:  # the clock runs to the end of the selected span
            yield self._tick(tick, next_tick)
            tick, next_tick = tick + 1, next_tick + period

    def _tick(self, tick: int, stamp_ns: int) -> Event:
        return Event(stamp_ns, "", "", b"", stamp_ns, True, synthetic=True, tick=tick)


class PlaybackSet:
    """A split set (stack/record/splitset.py) played as one log: its members one after the other,
    with `start_s`/`end_s` counted from the set's start and a synthesised clock numbered on across
    members. Offers what the player reads of a Playback."""

    def __init__(self, paths: list[Path], options: PlayOptions):
        self.path, self.options = paths[0], options
        whole = dataclasses.replace(options, start_s=None, end_s=None)
        self.parts = [Playback(p, whole) for p in paths]
        self.log_start_ns = min(p.log_start_ns for p in self.parts)
        self.log_end_ns = max(p.log_end_ns for p in self.parts)
        self.start_ns = self.log_start_ns + int((options.start_s or 0.0) * 1e9)
        self.end_ns = (
            self.log_end_ns
            if options.end_s is None
            else min(self.log_end_ns, self.log_start_ns + int(options.end_s * 1e9))
        )
        self.skipped_actuators = sorted({k for p in self.parts for k in p.skipped_actuators})

    @property
    def robot(self) -> str | None:
        return next((r for r in (p.robot for p in self.parts) if r), None)

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.end_ns - self.start_ns) * 1e-9)

    def selected_count(self) -> int:
        return sum(p.selected_count() for p in self.parts)

    def events(self) -> Iterator[Event]:
        tick_offset = 0
        for part in self.parts:
            last_tick = -1
            for event in part.events():
                if event.synthetic:
                    event.tick += tick_offset
                    last_tick = event.tick
                if self.start_ns <= event.log_time <= self.end_ns:
                    yield event
            tick_offset = last_tick + 1 if last_tick >= 0 else tick_offset


def open_playback(path: str | Path, options: PlayOptions) -> Playback | PlaybackSet:
    """A Playback of one file, or of every member of the split set `path` names."""
    from stack.record.splitset import members

    files = members(path)
    return Playback(files[0], options) if len(files) == 1 else PlaybackSet(files, options)
