"""Lockstep that survives forged input: clock, ack and sequence-number bounds, pure and over Zenoh."""

from __future__ import annotations

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.guards import Bounds, ClockGuard, SeqGuard, check_ack, node_of_ack_key
from stack.runtime.lockstep import LockstepCoordinator
from stack.runtime.node import Node
from tests.conftest import Spinning, wait_until
from tests.fakes import Downstream, Sim, Upstream

S = 1_000_000_000


def test_clock_guard_bounds_ticks_and_stamps_and_follows_a_consistent_jump():
    g = ClockGuard(Bounds(max_tick_step=100, max_stamp_step_s=10, reanchor_after=3))
    assert g.check(1 << 63, 0, 7) is not None  # first clock: tick beyond 2^40
    assert g.check(5, 5 * S, 7) is None and g.tick == 5
    assert "jumps" in g.check(1 << 63, 6 * S, 99)
    assert "stamp jumps 1e+09 s ahead" in g.check(6, 5 * S + 10**18, 99)
    assert g.check(6, 6 * S, 7) is None and (g.tick, g.stamp_ns) == (6, 6 * S)
    assert g.check(3, 0, 7) is None and g.tick == 6  # re-sent / older: left to the node's lockstep
    assert g.check(7, 1 * S, 7) is None  # a stamp going back (a simulator reset) is allowed
    # a real jump (another log replayed): three consistent clocks from one publisher and it is followed
    assert g.check(5000, 900 * S, 8) is not None
    assert g.check(5001, 900 * S + S // 20, 8) is not None
    assert g.check(5002, 900 * S + S // 10, 8) is None and g.tick == 5002 and g.reanchored == 1
    # ... but alternating forgers, or the same forged tick over and over, never are
    for n in range(10):
        assert g.check(10**9 + n % 2, 0, 100 + n) is not None
        assert g.check(10**9, 0, 5) is not None
    assert g.tick == 5002


def test_seq_guard_bounds_announced_numbers_per_publisher_and_key():
    g = SeqGuard(Bounds(max_seq=1000, max_seq_step=10))
    assert g.plausible("k", 1, 900) and not g.plausible("k", 1, 911) and g.plausible("k", 1, 910)
    assert not g.plausible("k", 2, 1 << 60)  # a new publisher: at most max_seq
    assert g.plausible("other", 1, 5)
    bad = g.check_published(1, [bw.PublishedSeq(key="k", seq=915), bw.PublishedSeq(key="x", seq=1 << 60)])
    assert bad == "announces seq 1152921504606846976 on 'x', beyond what its publisher can have sent"
    assert check_ack(1 << 63, 10, Bounds()) is not None and check_ack(11, 10, Bounds()) is None
    assert node_of_ack_key("bw/warthog/control/ack") == "control"


def _forge(robot: str):
    """An in-test forger: a plain Node publishing on other nodes' topics with its own session."""
    return Node("forger", robot=robot)


def test_forged_clocks_and_acks_are_rejected_counted_and_lockstep_goes_on(robot):
    up = Upstream("mapping", robot=robot, lockstep=True)
    down = Downstream("speedmap", robot=robot, lockstep=True, after=["mapping"])
    sim, forger = Sim("sim", robot=robot), _forge(robot)
    clock_pub, ack_pub = forger.publisher("sim/clock"), forger.publisher("mapping/ack")
    fake_sim_ack = forger.publisher("forger/ack")
    try:
        with Spinning(up, down):
            coord = LockstepCoordinator(sim, timeout_s=5.0)
            assert coord.wait_for_participants(["mapping", "speedmap"], 10.0) == []
            for tick in range(1, 6):
                assert coord.tick(tick, tick * 50_000_000) == []
            # forged: a clock with tick 2^63, one stamped 1e9 s ahead, one announcing seq 2^60 for a key
            # mapping has sent on, an ack for mapping at tick 2^63, and an ack *named* speedmap on our own key
            clock_pub.publish(bw.Clock(stamp_ns=6 * 50_000_000, tick=(1 << 63) - 1, lockstep=True))
            clock_pub.publish(bw.Clock(stamp_ns=10**18, tick=6, lockstep=True))
            clock_pub.publish(
                bw.Clock(
                    stamp_ns=6 * 50_000_000,
                    tick=6,
                    lockstep=True,
                    published=[bw.PublishedSeq(key=up.out.key, seq=1 << 60)],
                )
            )
            ack_pub.publish(bw.TickAck(tick=(1 << 63) - 1, node="mapping"))
            fake_sim_ack.publish(bw.TickAck(tick=7, node="speedmap"))
            assert wait_until(
                lambda: down.stats()["sim/clock"]["rejected"] >= 2 and down.stats()["mapping/ack"]["rejected"] >= 1, 10
            )
            for tick in range(6, 16):
                assert coord.tick(tick, tick * 50_000_000) == [], f"tick {tick}"
            assert up.handled == list(range(1, 16))
            assert down.ticks_with_input == [(t, str(t)) for t in range(1, 16)]
            assert up.stats()["sim/clock"]["rejected"] == 3 and down.stats()["sim/clock"]["rejected"] == 3
            assert coord.rejected >= 2  # the 2^63 ack on mapping/ack and the tick-7 ack on forger/ack
            assert up.reported_state() == down.reported_state() == "running"
            assert up.now_ns() == 15 * 50_000_000
    finally:
        sim.close()
        forger.close()
