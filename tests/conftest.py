"""Shared fixtures: a private Zenoh hub on loopback for the whole test session.

Every node and client in the tests connects to it (peer mode, multicast scouting off), so tests
never touch a stack a developer may be running on the default port, and never leave loopback.
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator

import pytest
import torch

# One intra-op thread, as the controller node uses: on a 2-core machine shared with the stack's own
# processes, torch's thread pool oversubscribes the cores and an in-process MPPI test slows many-fold.
torch.set_num_threads(1)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="session", autouse=True)
def zenoh_hub() -> Iterator[str]:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    os.environ["BW_ZENOH_HUB"] = endpoint
    os.environ.pop("BW_ZENOH_CONFIG", None)
    from stack.runtime.session import load_settings, open_session

    hub = open_session(load_settings())
    yield endpoint
    hub.close()


def _zenoh_threads() -> set[threading.Thread]:
    return {t for t in threading.enumerate() if "pyo3" in t.name and not t.daemon}


@pytest.fixture(autouse=True)
def no_leaked_zenoh_threads() -> Iterator[None]:
    """Zenoh runs each declared callback on a non-daemon thread until it is undeclared: a test that leaves
    one behind (a node or client never closed) would keep the test process, and CI, from exiting."""
    before = _zenoh_threads()
    yield
    deadline = time.monotonic() + 3.0
    while (leaked := _zenoh_threads() - before) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not leaked, f"zenoh callback threads left running: {sorted(t.name for t in leaked)}"


@pytest.fixture
def robot(request: pytest.FixtureRequest) -> str:
    """A namespace of its own for each test, so tests don't hear each other."""
    return "t" + format(abs(hash(request.node.nodeid)) % 10**8, "08d")


@pytest.fixture
def spawn() -> Iterator[Callable[..., subprocess.Popen]]:
    """Start `python -m <module> args...` as a real process; killed at teardown if still running."""
    procs: list[subprocess.Popen] = []

    def start(module: str, *args: str, env: dict[str, str] | None = None) -> subprocess.Popen:
        p = subprocess.Popen(
            [sys.executable, "-m", module, *args],
            env={**os.environ, **(env or {})},
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        procs.append(p)
        return p

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(5)


class Spinning:
    """Run nodes' workers in background threads for a with-block; stop and close them after.
    `with Spinning(node) as node:` gives the node back; with several nodes, the Spinning itself."""

    def __init__(self, *nodes):
        self.nodes = nodes
        self.threads = [threading.Thread(target=n.run, daemon=True) for n in nodes]

    def __enter__(self):
        for t in self.threads:
            t.start()
        return self.nodes[0] if len(self.nodes) == 1 else self

    def __exit__(self, *exc: object) -> None:
        for n in self.nodes:
            n.stop()
        for t in self.threads:
            t.join(5)
        for n in self.nodes:
            n.close()


def wait_until(predicate: Callable[[], bool], timeout_s: float = 5.0, period_s: float = 0.02) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period_s)
    return predicate()
