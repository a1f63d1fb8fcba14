"""One node per id and namespace: a node whose id is already alive refuses to start.

Two processes under one id mix silently (two talkers on one key, `bushwhack stop` reaching one of
them, lockstep acks from both), so a node looks for its liveliness token before declaring it. A
token can outlive a killed process for a moment (until its session is seen closed), so a clash is
confirmed over `DUPLICATE_WAIT_S` before the node gives up; and a session that has just opened
hears of the other peers' tokens only once it has discovered them (tens of ms on loopback), so an
empty answer is trusted only after `DISCOVERY_S`. The launcher's make-before-break swap starts the
new instance beside the old one on purpose: it sets BW_REPLACES=1.
"""

from __future__ import annotations

import os
import time

from stack.runtime.transport import Transport

DUPLICATE_WAIT_S = 2.0
DISCOVERY_S = 0.25
ENV_REPLACES = "BW_REPLACES"


class DuplicateNode(RuntimeError):
    """Another node with this id is alive in this namespace (exit code 2, the message names it)."""


def ensure_unique(
    transport: Transport, key: str, what: str, opened_at: float, wait_s: float = DUPLICATE_WAIT_S
) -> None:
    """Raise DuplicateNode if `key` is taken and stays so for `wait_s` (unless this process replaces the
    holder); `opened_at` (monotonic) is when the session opened (see DISCOVERY_S)."""
    if os.environ.get(ENV_REPLACES, "") in ("1", "true", "yes"):
        return
    first_seen = None
    while True:
        now = time.monotonic()
        if transport.tokens(key, 0.3):
            first_seen = now if first_seen is None else first_seen
            if now - first_seen >= wait_s:
                raise DuplicateNode(
                    f"{what} is already alive ({key}): refusing to start a second one "
                    "(stop it, or choose another --name or --robot)"
                )
            time.sleep(0.2)
        elif now - opened_at >= transport.discovery_s:
            return
        else:
            time.sleep(0.05)


def claim_id(transport: Transport, key: str, what: str) -> None:
    """ensure_unique for a session that has just opened; on a clash the session is closed, then
    DuplicateNode raised."""
    try:
        ensure_unique(transport, key, what, time.monotonic())
    except DuplicateNode:
        transport.close()
        raise
