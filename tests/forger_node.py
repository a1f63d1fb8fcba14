"""A node that forges lockstep traffic once, mid-run (for tests/test_lockstep_forged.py).

After `after_ticks` real clock ticks it publishes, from its own session: a clock with tick 2^63 - 1
stamped 1e9 s ahead, an ack *named* control on its own key for the next tick, and an ack on
mapping/ack announcing sequence number 2^63 - 1. Then it only listens.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received


@dataclass
class ForgerParams:
    after_ticks: int = 20


class Forger(Node):
    module = "forger"
    Params = ForgerParams

    def setup(self) -> None:
        self.done = False
        self.clock = self.publisher("sim/clock")
        self.ack = self.publisher("forger/ack")
        self.mapping_ack = self.publisher("mapping/ack")
        self.subscribe("sim/clock", self.on_clock, raw=False)

    def on_clock(self, msg: bw.Clock, info: Received) -> None:
        if self.done or msg.tick < self.p.after_ticks:
            return
        self.done = True
        self.clock.publish(bw.Clock(stamp_ns=msg.stamp_ns + 10**18, tick=(1 << 63) - 1, lockstep=True))
        self.ack.publish(bw.TickAck(stamp_ns=msg.stamp_ns, tick=msg.tick + 1, node="control"))
        self.mapping_ack.publish(
            bw.TickAck(
                stamp_ns=msg.stamp_ns,
                tick=msg.tick,
                node="mapping",
                published=[bw.PublishedSeq(key=self.key("mapping/semantic_map"), seq=(1 << 63) - 1)],
            )
        )
        self.log.info(
            "forged a clock (tick 2^63 - 1), an ack named control and an ack announcing seq 2^63 - 1 after tick %d",
            msg.tick,
        )


if __name__ == "__main__":
    sys.exit(node_main(Forger))
