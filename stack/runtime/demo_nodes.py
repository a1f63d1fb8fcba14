"""Small nodes for tests, benchmarks and trying the runtime: a talker and a listener."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Annotated

from stack.config import in_range
from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received


@dataclass
class TalkerParams:
    rate_hz: Annotated[float, in_range(0, 10000, open_lo=True)] = 10.0
    left: float = 1.0


class Talker(Node):
    """Publishes wheel commands (left = parameter `left`) at `rate_hz`."""

    module = "control"
    Params = TalkerParams

    def setup(self) -> None:
        self.cmd = self.publisher("wheel_cmd")
        self.every(1.0 / self.p.rate_hz, self.tick)

    def tick(self) -> None:
        self.cmd.publish(bw.WheelCommand(stamp_ns=self.now_ns(), left=self.p.left, right=-self.p.left))


class Listener(Node):
    """Counts wheel commands; logs the first one."""

    module = "listener"

    def setup(self) -> None:
        self.last: bw.WheelCommand | None = None
        self.count = 0
        self.subscribe("control/wheel_cmd", self.on_cmd)

    def on_cmd(self, msg: bw.WheelCommand, info: Received) -> None:
        if self.last is None:
            self.log.info("first wheel command: left=%.3f", msg.left)
        self.last, self.count = msg, self.count + 1


if __name__ == "__main__":
    kind = sys.argv.pop(1) if len(sys.argv) > 1 and not sys.argv[1].startswith("-") else "talker"
    sys.exit(node_main({"talker": Talker, "listener": Listener}[kind]))
