"""The MCAP player: a Node that republishes a log through the stack (`bushwhack replay LOG.mcap`).

It may stand in place of the simulator: it publishes the recorded keys (remapped if asked) with their
original stamps, at the recorded spacing scaled by `rate` (a live parameter), and drives the clock:
recorded sim/clock messages are republished in order (their barrier list rewritten to the player's
own sequence numbers), or, if the log has none, a bushwhack.Clock is synthesised at 20 Hz of log
time. With `lockstep`, every clock tick waits for the acknowledgements of the lockstep participants
(LockstepCoordinator), so a counterfactual replay is deterministic whatever the machine's speed.

Controls: keyboard when stdin is a TTY (space = pause/resume, s = step, q = quit) and the service
bw/<robot>/player/@srv/control ({"op": "pause"|"resume"|"toggle"|"step"|"quit"|"status"}), which
`bushwhack replay --control OP` calls. A step publishes up to and including the next clock tick.
"""

from __future__ import annotations

import dataclasses
import sys
import threading
import time
from typing import Any

from google.protobuf.message import DecodeError

from stack.config import NonNegFloat
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for
from stack.record.playback import CLOCK_PATH, Event, PlayOptions, due_s, open_playback
from stack.runtime.lockstep import LockstepCoordinator
from stack.runtime.node import Node

CLOCK_ENCODING = encoding_for("bushwhack.Clock")
SLICE_S = 0.05


@dataclasses.dataclass
class PlayerParams:
    rate: NonNegFloat = 1.0  # × recorded speed; 0 = as fast as possible


class Player(Node):
    module = "player"
    Params = PlayerParams

    def __init__(
        self,
        path: str,
        options: PlayOptions,
        name: str | None = None,
        *,
        robot: str | None = None,
        progress: bool = True,
        keyboard: bool = True,
        **kwargs: Any,
    ):
        self.playback = open_playback(path, options)
        self.options = options
        self.progress_enabled = progress
        self.keyboard_enabled = keyboard
        overrides = {"rate": options.rate, **(kwargs.pop("overrides", None) or {})}
        super().__init__(name, robot=robot or self.playback.robot, overrides=overrides, **kwargs)

    # ----- setup ---------------------------------------------------------------------------------
    def setup(self) -> None:
        self.paused = False
        self.steps_requested = 0
        self.quit = False
        self.published = 0
        self.loops = 0
        # --loop: each pass is shifted past the last one (stamps and ticks), so sim time keeps advancing
        self._loop_shift_ns = self._loop_tick_shift = 0
        self._last_stamp_ns, self._last_clock_ns, self._last_tick = 0, None, -1
        self.position_ns = self.playback.start_ns
        self._anchor_wall, self._anchor_log = time.monotonic(), self.playback.start_ns
        self._last_progress = 0.0
        self._alive: set[str] = set()
        self.coordinator = LockstepCoordinator(self, self.options.lockstep_timeout_s) if self.options.lockstep else None
        self.clock_pub = self.raw_publisher(self.key(CLOCK_PATH), CLOCK_ENCODING) if not self.coordinator else None
        self.service("control", self._on_control)
        if self.options.wait_for:
            self.watch_alive(lambda name, up: self._alive.add(name) if up else self._alive.discard(name))

    def on_param_change(self, name: str, old: Any, new: Any) -> None:
        self._reanchor()

    # ----- controls --------------------------------------------------------------------------------
    def _reanchor(self) -> None:
        self._anchor_wall, self._anchor_log = time.monotonic(), self.position_ns

    def control(self, op: str) -> dict[str, Any]:
        """pause | resume | toggle | step | quit | status."""
        if op == "toggle":
            op = "resume" if self.paused else "pause"
        if op == "pause":
            self.paused = True
        elif op == "resume":
            self.paused = False
            self._reanchor()
        elif op == "step":
            self.paused = True
            self.steps_requested += 1
        elif op == "quit":
            self.stop()
        elif op != "status":
            return {"ok": False, "error": f"unknown op '{op}' (pause, resume, toggle, step, quit, status)"}
        return {"ok": True, "op": op, **self.status()}

    def status(self) -> dict[str, Any]:
        return {
            "paused": self.paused,
            "position_s": (self.position_ns - self.playback.log_start_ns) * 1e-9,
            "duration_s": (self.playback.log_end_ns - self.playback.log_start_ns) * 1e-9,
            "published": self.published,
            "rate": self.p.rate,
            "loops": self.loops,
        }

    def _on_control(self, request: dict) -> dict:
        return self.control(str(request.get("op", "status")))

    def stop(self) -> None:
        self.quit = True
        super().stop()

    # ----- playback ------------------------------------------------------------------------------
    def run(self, duration_s: float | None = None) -> None:
        """Play (and loop) until the end of the log, `quit`, or a signal."""
        keys = _Keyboard(self) if self.keyboard_enabled and sys.stdin.isatty() else None
        try:
            self._wait_for_nodes()
            self._idle(self.options.delay_s)
            while not self.quit:
                self._play_once()
                if not self.options.loop or self.quit:
                    break
                self.loops += 1
            self._progress(force=True)
            if self.progress_enabled:
                print(file=sys.stderr)
        finally:
            if keys:
                keys.restore()

    def _idle(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while not self.quit and time.monotonic() < end:
            self.spin_once(min(SLICE_S, max(0.0, end - time.monotonic())))

    def _wait_for_nodes(self) -> None:
        names = self.options.wait_for
        if not names:
            return
        deadline = time.monotonic() + 30.0
        while not self.quit and not all(n in self._alive for n in names):
            if time.monotonic() > deadline:
                self.log.warning("replay: %s not alive after 30 s; playing anyway", sorted(set(names) - self._alive))
                return
            self.spin_once(SLICE_S)
        if self.coordinator is not None:
            self.coordinator.wait_for_participants(names, 10.0)

    def _play_once(self) -> None:
        self.position_ns = self.playback.start_ns
        self._reanchor()
        if self.loops:
            period_ns = int(1e9 / self.options.clock_hz) if self.options.clock_hz > 0 else 50_000_000
            first = next((e for e in self.playback.events() if e.is_clock), None)
            first_stamp, first_tick = self._first_clock(first) if first is not None else (0, 0)
            last = self._last_clock_ns if self._last_clock_ns is not None else self._last_stamp_ns
            self._loop_shift_ns = last + period_ns - first_stamp  # the next pass starts one period on
            self._loop_tick_shift = self._last_tick + 1 - first_tick
        for event in self.playback.events():
            if not self._wait_turn(event):
                return
            self._publish(event)
            self.position_ns = event.log_time
            if event.is_clock and self.steps_requested and self.paused:
                self.steps_requested -= 1
            self._progress()

    def _wait_turn(self, event: Event) -> bool:
        """Block (serving the worker) until the event is due; False when quitting."""
        while not self.quit:
            if self.paused:
                if self.steps_requested:
                    return True
                self.spin_once(SLICE_S)
                self._progress()
                continue
            rate = self.p.rate
            if rate <= 0:
                self.process_pending()
                return True
            due = due_s(self._anchor_wall, self._anchor_log, event.log_time, rate)
            remaining = due - time.monotonic()
            if remaining <= 0:
                self.process_pending()
                return True
            self.spin_once(min(remaining, SLICE_S))
        return False

    def _first_clock(self, event: Event) -> tuple[int, int]:
        """(stamp, tick) of a clock event as recorded (before any loop shift)."""
        if event.synthetic:
            return event.stamp_ns, event.tick
        msg = bw.Clock()
        try:
            msg.ParseFromString(event.payload)
        except DecodeError:
            return event.stamp_ns, 0
        return msg.stamp_ns, msg.tick

    def _publish(self, event: Event) -> None:
        if event.is_clock:
            self._publish_clock(event)
        else:
            stamp = event.stamp_ns + self._loop_shift_ns
            self.raw_publisher(event.key, event.encoding).publish_bytes(event.payload, stamp)
            self._last_stamp_ns = max(self._last_stamp_ns, stamp)
        self.published += 1

    def _publish_clock(self, event: Event) -> None:
        if event.synthetic:
            msg = bw.Clock(stamp_ns=event.stamp_ns, tick=event.tick, period_s=1.0 / self.options.clock_hz)
        else:
            msg = bw.Clock()
            try:
                msg.ParseFromString(event.payload)
            except DecodeError:
                self.raw_publisher(event.key, event.encoding).publish_bytes(event.payload, event.stamp_ns)
                return
        msg.stamp_ns += self._loop_shift_ns
        msg.tick += self._loop_tick_shift
        self._last_clock_ns = msg.stamp_ns if self._last_clock_ns is None else max(self._last_clock_ns, msg.stamp_ns)
        self._last_tick = max(self._last_tick, msg.tick)
        if self.coordinator is not None:
            self.coordinator.tick(msg.tick, msg.stamp_ns)
            self.process_pending()
            return
        del msg.published[:]  # the recorded barrier names the simulator's numbers; ours are what count
        msg.published.extend(p for p in self.published_seqs() if not p.key.endswith("/" + CLOCK_PATH))
        pub = self.clock_pub if event.synthetic else self.raw_publisher(event.key, event.encoding)
        assert pub is not None  # clock_pub is None only with a coordinator, handled above
        pub.publish_bytes(msg.SerializeToString(), msg.stamp_ns)

    def _progress(self, force: bool = False) -> None:
        if not self.progress_enabled:
            return
        now = time.monotonic()
        if not force and now - self._last_progress < 0.5:
            return
        self._last_progress = now
        s = self.status()
        state = "PAUSED " if self.paused else ""
        line = (
            f"replay {state}{s['position_s']:7.2f} / {s['duration_s']:.2f} s  {self.published} msgs  "
            f"rate {s['rate']:g}x" + (f"  loop {self.loops}" if self.options.loop else "")
        )
        sys.stderr.write(("\r" + line + "   ") if sys.stderr.isatty() else line + "\n")
        sys.stderr.flush()


class _Keyboard:
    """space = pause/resume, s = step, q = quit (stdin in cbreak mode while playing)."""

    def __init__(self, player: Player):
        import termios
        import tty

        self.player = player
        self.fd = sys.stdin.fileno()
        self.saved = termios.tcgetattr(self.fd)
        tty.setcbreak(self.fd)
        threading.Thread(target=self._read, daemon=True).start()
        print("replay: space = pause/resume, s = step one clock tick, q = quit", file=sys.stderr)

    def _read(self) -> None:
        ops = {" ": "toggle", "s": "step", "q": "quit"}
        while not self.player.quit:
            ch = sys.stdin.read(1)
            if not ch:
                return
            op = ops.get(ch.lower())
            if op:
                self.player.control(op)

    def restore(self) -> None:
        import termios

        termios.tcsetattr(self.fd, termios.TCSADRAIN, self.saved)


if __name__ == "__main__":
    from stack.record.cli import replay_main

    sys.exit(replay_main())
