"""Lockstep start-up: tick 1 starts only once every pair of participants is linked (Zenoh peer-to-peer
routing sends only over direct links, and the tick-0 handshake with the simulator alone proves only the
routes between it and each participant). Real Zenoh sessions on loopback, gossip off, so the links are
exactly those the test configures: the downstream node's link to the upstream one forms late (its first
connect attempt finds the upstream not listening yet; the next is seconds later), as a gossip link can
on a loaded machine."""

from __future__ import annotations

import logging
from typing import Any

from stack.runtime.lockstep import LockstepCoordinator
from stack.runtime.session import ZenohSettings
from tests.conftest import Spinning, free_port, wait_until
from tests.fakes import PATIENT_S, Downstream, Sim, Upstream

TICK_NS = 50_000_000
LATE_RETRY_MS = 3000  # the downstream's next attempt to link to the upstream


def _settings(hub: str, *, listen: str = "tcp/127.0.0.1:0", connect: tuple[str, ...] = (), **zenoh: Any):
    """Peer mode on loopback; gossip off: no link forms but the hub's and those in `connect`."""
    return ZenohSettings(
        hub=hub, listen=[listen], connect=list(connect), zenoh={"scouting/gossip/enabled": False, **zenoh}
    )


def _late_link() -> dict[str, Any]:
    return {
        "connect/timeout_ms": 50,  # do not wait for the upstream at open: retry in the background
        "connect/exit_on_failure": False,
        "connect/retry": {"period_init_ms": LATE_RETRY_MS, "period_max_ms": LATE_RETRY_MS, "period_increase_factor": 1},
    }


def test_tick_1_waits_until_every_pair_of_participants_is_linked(robot):
    """The downstream has no `after` (as the recorder in launch/collect.yaml): nothing in the tick-0
    handshake went from the upstream to it. Before the mesh proof it missed the upstream's first outputs
    (sent before their link existed): what a recorder would have lost from its log."""
    hub, upstream_endpoint = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    sim = Sim("sim", robot=robot, zenoh_settings=_settings(hub))
    # opened before the upstream listens: its link to the upstream forms only at its next retry
    down = Downstream(
        "speedmap",
        robot=robot,
        lockstep=True,
        zenoh_settings=_settings(hub, connect=(upstream_endpoint,), **_late_link()),
    )
    up = Upstream("mapping", robot=robot, lockstep=True, zenoh_settings=_settings(hub, listen=upstream_endpoint))
    try:
        with Spinning(up, down):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
            assert coord.wait_for_participants(["mapping", "speedmap"], PATIENT_S) == []
            assert coord.unmeshed == []
            for tick in range(1, 4):
                assert coord.tick(tick, tick * TICK_NS) == []
            wait_until(lambda: len(down.seen_info) >= 3)  # no `after`: its inputs may trail its acks
        assert up.handled == [1, 2, 3]
        assert down.seen_info == ["1", "2", "3"]
    finally:
        sim.close()


def test_participants_that_never_link_are_reported_by_name_and_the_stack_goes_on(robot, caplog):
    hub = f"tcp/127.0.0.1:{free_port()}"
    sim = Sim("sim", robot=robot, zenoh_settings=_settings(hub))
    up = Upstream("mapping", robot=robot, lockstep=True, zenoh_settings=_settings(hub))
    down = Downstream("speedmap", robot=robot, lockstep=True, zenoh_settings=_settings(hub))  # no link to `up`
    try:
        with Spinning(up, down), caplog.at_level(logging.WARNING):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S, mesh_timeout_s=0.5)
            assert coord.wait_for_participants(["mapping", "speedmap"], PATIENT_S) == []
            assert coord.unmeshed == ["mapping", "speedmap"]
            assert coord.tick(1, TICK_NS) == []  # as before the mesh proof: the stack steps on
        assert up.handled == [1]
        assert [t for t, _ in down.ticks_with_input] == [1]
        assert any("'mapping' and 'speedmap' are not linked" in r.getMessage() for r in caplog.records)
    finally:
        sim.close()


def test_a_participant_in_client_mode_is_not_waited_for_a_mesh_and_is_named(robot, caplog):
    """Through a router there are no peer links to prove: the handshake alone, and a one-line warning."""
    hub, router_endpoint = f"tcp/127.0.0.1:{free_port()}", f"tcp/127.0.0.1:{free_port()}"
    router = Sim("router", robot=robot, zenoh_settings=ZenohSettings(mode="router", hub=None, listen=[router_endpoint]))
    sim = Sim("sim", robot=robot, zenoh_settings=_settings(hub, connect=(router_endpoint,)))
    client = ZenohSettings(mode="client", hub=None, listen=[], connect=[router_endpoint])
    down = Downstream("speedmap", robot=robot, lockstep=True, zenoh_settings=client)
    try:
        with Spinning(down), caplog.at_level(logging.WARNING):
            coord = LockstepCoordinator(sim, timeout_s=PATIENT_S)
            assert coord.wait_for_participants(["speedmap"], PATIENT_S) == []
            assert coord.unmeshed == []
            assert coord.tick(1, TICK_NS) == []
        assert [t for t, _ in down.ticks_with_input] == [1]
        assert any("'speedmap' reaches the others through a router" in r.getMessage() for r in caplog.records)
    finally:
        sim.close()
        router.close()
