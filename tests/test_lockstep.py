"""Lockstep: the clock waits for every participant, in dependency order; a late participant is held
for, then reported; one that leaves is not waited for; a make-before-break swap loses no tick; a tick
that cannot be handled shows as "stalled". In one process on the in-memory transport (simulated
time: the coordinator's ticks), and once over real Zenoh."""

from __future__ import annotations

import logging
import threading

from stack.runtime.clock import ManualClock
from stack.runtime.lockstep import LockstepCoordinator
from stack.runtime.memory_transport import MemoryBus
from stack.runtime.node import Node
from stack.runtime.unique import ENV_REPLACES
from tests.conftest import Spinning, wait_until
from tests.fakes import PATIENT_S, Downstream, Sim, Upstream

TICK_NS = 50_000_000


def _in_background(fn) -> tuple[threading.Thread, dict]:
    out: dict = {}
    t = threading.Thread(target=lambda: out.setdefault("result", fn()), daemon=True)
    t.start()
    return t, out


def test_ticks_wait_for_all_participants_and_respect_after_over_zenoh(robot):
    up = Upstream("mapping", robot=robot, lockstep=True)
    down = Downstream("speedmap", robot=robot, lockstep=True, after=["mapping"])
    sim = Sim("sim", robot=robot)
    try:
        with Spinning(up, down):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
            assert coord.wait_for_participants(["mapping", "speedmap"], PATIENT_S) == []
            for tick in range(1, 11):
                assert coord.tick(tick, tick * TICK_NS) == []
        assert up.handled == list(range(1, 11))
        assert down.ticks_with_input == [(t, str(t)) for t in range(1, 11)]
        assert down.now_ns() == 10 * TICK_NS  # sim time: the clock's stamp
    finally:
        sim.close()


def test_a_slow_upstream_is_waited_for_and_its_output_reaches_the_downstream_first(caplog):
    """Also while the clock of its tick is re-sent: the downstream keeps waiting for the upstream's output
    and does not take the re-send for a lost input (issue 22: a re-run drifted by a few ticks when an
    early tick of a fresh stack was slow)."""
    bus = MemoryBus()
    up = Upstream("mapping", robot="r", lockstep=True, transport=bus.session())
    down = Downstream("speedmap", robot="r", lockstep=True, after=["mapping"], transport=bus.session())
    sim = Sim("sim", robot="r", transport=bus.session())
    try:
        with Spinning(up, down), caplog.at_level(logging.WARNING):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
            assert coord.wait_for_participants(["mapping", "speedmap"], PATIENT_S) == []
            for tick in range(1, 6):
                up.gate, up.entered = threading.Event(), threading.Event()
                thread, out = _in_background(lambda tick=tick: coord.tick(tick, tick * TICK_NS))
                assert up.entered.wait(PATIENT_S)  # the upstream is in on_tick(tick), its ack not sent
                assert thread.is_alive() and down.ticks_with_input[-1:] != [(tick, str(tick))]
                if tick == 2:  # hold it until the coordinator has said tick 2 twice more
                    clocks = down.stats()["sim/clock"]["received"]
                    assert wait_until(lambda c=clocks: down.stats()["sim/clock"]["received"] >= c + 2, PATIENT_S)
                up.gate.set()
                thread.join(PATIENT_S)
                assert out["result"] == [] and up.handled[-1] == tick
        assert down.ticks_with_input == [(t, str(t)) for t in range(1, 6)]
        assert coord.late == {} and coord.breakdown.ticks == 5
        assert not [r.getMessage() for r in caplog.records if "did not arrive" in r.getMessage()]
    finally:
        sim.close()


def test_a_participant_past_the_timeout_is_reported_and_the_clock_steps_on():
    bus = MemoryBus()
    up = Upstream("mapping", robot="r", lockstep=True, transport=bus.session())
    sim = Sim("sim", robot="r", transport=bus.session())
    try:
        with Spinning(up):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
            assert coord.wait_for_participants(["mapping"], PATIENT_S) == []
            up.gate = threading.Event()  # never opened while the coordinator waits
            coord.timeout_s = 0.3
            assert coord.tick(1, TICK_NS) == ["mapping"]
            assert coord.late == {"mapping": 1} and up.handled == []
            up.gate.set()  # it finishes tick 1 late; tick 2 is on time again
            coord.timeout_s = PATIENT_S
            assert coord.tick(2, 2 * TICK_NS) == []
            assert up.handled == [1, 2] and coord.late == {"mapping": 1}
    finally:
        sim.close()


def test_a_participant_that_leaves_mid_tick_is_not_waited_for():
    bus = MemoryBus()
    up = Upstream("mapping", robot="r", lockstep=True, transport=bus.session())
    sim = Sim("sim", robot="r", transport=bus.session())
    worker = threading.Thread(target=up.run, daemon=True)
    worker.start()
    try:
        coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
        assert coord.wait_for_participants(["mapping"], PATIENT_S) == []
        up.gate = threading.Event()
        thread, out = _in_background(lambda: coord.tick(1, TICK_NS))
        assert up.entered.wait(PATIENT_S)
        up.stop()
        up.close()  # gone mid-tick, without acknowledging: its token goes with it
        thread.join(PATIENT_S)
        assert out["result"] == [] and coord.late == {} and coord.participants() == set()
        assert coord.tick(2, 2 * TICK_NS) == []
    finally:
        up.gate.set()
        worker.join(PATIENT_S)
        sim.close()


class EveryInputDownstream(Downstream):
    """Keeps every semantic_info (FIFO). During a swap two instances publish on one key: in the catalog's
    newest-wins queue one instance's message of a tick can overwrite the other's before it is handled,
    and the tick then waits LOST_INPUT_S for it (see the report on issue 21); this test is about the
    coordinator's side of the swap."""

    def setup(self) -> None:
        self.seen_info: list[str] = []
        self.ticks_with_input: list[tuple[int, str]] = []
        self.subscribe("mapping/semantic_info", lambda m, _: self.seen_info.append(m.source), queue="fifo", depth=64)


def test_make_before_break_swap_loses_no_tick(monkeypatch):
    bus = MemoryBus()
    old = Upstream("mapping", robot="r", lockstep=True, transport=bus.session())
    down = EveryInputDownstream("speedmap", robot="r", lockstep=True, after=["mapping"], transport=bus.session())
    sim = Sim("sim", robot="r", transport=bus.session())
    try:
        with Spinning(down):
            with Spinning(old):
                coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
                assert coord.wait_for_participants(["mapping", "speedmap"], PATIENT_S) == []
                for tick in range(1, 4):
                    assert coord.tick(tick, tick * TICK_NS) == []
                monkeypatch.setenv(ENV_REPLACES, "1")  # the launcher's swap starts the new one beside the old
                new = Upstream("mapping", robot="r", lockstep=True, transport=bus.session())
                with Spinning(new):
                    for tick in range(4, 7):  # both instances answer
                        assert coord.tick(tick, tick * TICK_NS) == []
                    old.stop()
                    old.close()  # break: the old one leaves, the new one goes on alone
                    for tick in range(7, 10):
                        assert coord.tick(tick, tick * TICK_NS) == []
        assert old.handled == list(range(1, 7)) and new.handled == list(range(4, 10))
        assert down.ticks_with_input == [(t, str(t)) for t in range(1, 10)] and coord.late == {}
    finally:
        sim.close()


def test_a_tick_that_cannot_be_handled_reports_stalled_on_the_nodes_clock():
    bus = MemoryBus()
    clock = ManualClock(0.0)
    down = Downstream(
        "speedmap", robot="r", lockstep=True, after=["mapping"], transport=bus.session(), clock=clock
    )  # mapping never acknowledges
    states: list[str] = []
    watcher = Node("watcher", robot="r", transport=bus.session())
    watcher.subscribe("speedmap/status", lambda m, _: states.append(m.state))
    sim = Sim("sim", robot="r", transport=bus.session())
    try:
        coord = LockstepCoordinator(sim, timeout_s=0.2)
        coord.tick(1, TICK_NS)  # the clock goes out (the downstream, not spinning here, cannot answer)
        assert bus.settle() and down.process_pending() >= 1
        assert down.participant.pending_tick == 1  # it waits for mapping's ack, which never comes
        for _ in range(6):  # a status a second; stalled once the tick has waited more than stall_s (5 s)
            clock.advance(1.0)
            down.process_pending()
        assert bus.settle() and watcher.process_pending() == 6
        assert states == ["running"] * 5 + ["stalled"] and down.ticks_with_input == []
    finally:
        down.close()
        watcher.close()
        sim.close()
