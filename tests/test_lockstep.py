"""Lockstep over real Zenoh: the clock waits for every participant, in dependency order."""

from __future__ import annotations

import threading
import time

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.lockstep import RESEND_S, LockstepCoordinator
from stack.runtime.node import Node
from tests.conftest import Spinning


class Upstream(Node):
    module = "mapping"

    def setup(self) -> None:
        self.handled: list[int] = []
        self.delay_s = 0.0
        self.out = self.publisher("mapping/semantic_info")

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        time.sleep(self.delay_s)
        self.out.publish(bw.SemanticMapInfo(stamp_ns=stamp_ns, source=str(tick)), stamp_ns)
        self.handled.append(tick)


class Downstream(Node):
    module = "speedmap"

    def setup(self) -> None:
        self.seen_info: list[str] = []
        self.ticks_with_input: list[tuple[int, str]] = []
        self.subscribe("mapping/semantic_info", lambda m, _: self.seen_info.append(m.source))

    def on_tick(self, tick: int, stamp_ns: int) -> None:
        self.ticks_with_input.append((tick, self.seen_info[-1] if self.seen_info else ""))


class Sim(Node):
    module = "sim"


def _spin(node: Node) -> threading.Thread:
    t = threading.Thread(target=node.run, daemon=True)
    t.start()
    return t


def test_ticks_wait_for_all_participants_and_respect_after(robot):
    up = Upstream("mapping", robot=robot, lockstep=True)
    down = Downstream("speedmap", robot=robot, lockstep=True, after=["mapping"])
    sim = Sim("sim", robot=robot)
    threads = [_spin(up), _spin(down)]
    try:
        coord = LockstepCoordinator(sim, timeout_s=5.0)
        assert coord.wait_for_participants(["mapping", "speedmap"], 5.0) == []
        up.delay_s = 0.05  # the upstream is slow: the downstream must still see tick t's output at t
        for tick in range(1, 11):
            assert coord.tick(tick, tick * 50_000_000) == []
        assert up.handled == list(range(1, 11))
        assert down.ticks_with_input == [(t, str(t)) for t in range(1, 11)]
    finally:
        for n in (up, down):
            n.stop()
        for t in threads:
            t.join(5)
        for n in (up, down, sim):
            n.close()


def test_a_slow_upstream_is_waited_for_not_handled_without(robot, caplog):
    """The clock of a tick is re-sent while the upstream is still busy with it: the downstream must keep
    waiting for the upstream's output, not take the re-send for a lost input (issue 22: a re-run drifted
    by a few ticks when an early tick of a fresh stack was slow)."""
    up = Upstream("mapping", robot=robot, lockstep=True)
    down = Downstream("speedmap", robot=robot, lockstep=True, after=["mapping"])
    sim = Sim("sim", robot=robot)
    with Spinning(up, down):
        try:
            coord = LockstepCoordinator(sim, timeout_s=30.0)
            assert coord.wait_for_participants(["mapping", "speedmap"], 10.0) == []
            for tick in range(1, 4):
                up.delay_s = 3 * RESEND_S if tick == 2 else 0.0  # the clock of tick 2 goes out again twice
                assert coord.tick(tick, tick * 50_000_000) == []
            assert down.ticks_with_input == [(1, "1"), (2, "2"), (3, "3")]
            assert not [r.getMessage() for r in caplog.records if "did not arrive" in r.getMessage()]
        finally:
            sim.close()


def test_late_participant_holds_the_clock_back_then_is_reported(robot):
    up = Upstream("mapping", robot=robot, lockstep=True)
    sim = Sim("sim", robot=robot)
    thread = _spin(up)
    try:
        coord = LockstepCoordinator(sim, timeout_s=0.3)
        assert coord.wait_for_participants(["mapping"], 5.0) == []
        up.delay_s = 0.15  # late, but within the timeout: waited for, not skipped
        t0 = time.monotonic()
        assert coord.tick(1, 1) == []
        assert time.monotonic() - t0 >= 0.15 and up.handled == [1]
        up.delay_s = 0.6   # beyond the timeout: reported
        assert coord.tick(2, 2) == ["mapping"]
        assert coord.late == {"mapping": 1}
    finally:
        up.stop()
        thread.join(5)
        up.close()
        sim.close()


def test_participant_that_leaves_is_not_waited_for(robot):
    up = Upstream("mapping", robot=robot, lockstep=True)
    sim = Sim("sim", robot=robot)
    coord = LockstepCoordinator(sim, timeout_s=3.0)
    thread = _spin(up)
    try:
        assert coord.wait_for_participants(["mapping"], 5.0) == []
        up.stop()
        thread.join(5)
        up.close()  # gone: the token disappears
        time.sleep(0.3)
        t0 = time.monotonic()
        assert coord.tick(1, 1) == []
        assert time.monotonic() - t0 < 1.0
    finally:
        sim.close()
