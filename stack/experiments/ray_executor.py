"""Run a benchmark's trials on a Ray cluster (`bushwhack experiment nav --executor ray [--address ADDR]`).

Ray is the engine: `jobs` actors, each a `TrialWorker` that owns one navigation stack on the node Ray
placed it on (its own robot namespace and its own Zenoh hub on that node's loopback, so nothing crosses
the network but Ray's own traffic); an `ActorPool` hands each idle actor the next trial and returns the
records as they finish. A trial whose stack hung or lost a module is retried once on a fresh stack by
its worker; an actor that dies (its process or node lost) is restarted by Ray (`max_restarts`) and the
trial it was running is retried (`max_task_retries`), on whichever node Ray chooses.

Without `--address` a private Ray instance starts on 127.0.0.1 (no dashboard) with `jobs` CPUs. On a
multi-node cluster every node needs this checkout installed at the same path (trial files and world
files are read by path) — docs/tutorials/ray.md.

This module imports Ray only when an executor is built: the default local executor never needs it.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any

from stack.experiments.stackpool import ExecutorError, TrialWorker, reuse_order
from stack.experiments.trial import TrialSpec, trial_record

CPUS_PER_STACK = 1.0  # one stack per CPU Ray offers (a stack is six light processes; one core here runs one)


class StackActor:
    """A Ray actor owning one `TrialWorker` (and so one stack at a time)."""

    def __init__(self, robot: str, log_dir: str, wall_timeout_s: float):
        os.environ.setdefault("BW_TORCH_THREADS", "1")
        self.worker = TrialWorker(robot, log_dir, wall_timeout_s)

    def run(self, spec: TrialSpec) -> dict:
        import socket

        record = self.worker.run(spec)
        record["node"] = socket.gethostname()
        return record

    def close(self) -> bool:
        self.worker.close()
        return True


class RayExecutor:
    """`jobs` stack-owning actors on a Ray cluster; `run(specs)` yields trial records as they finish."""

    name = "ray"

    def __init__(
        self,
        jobs: int = 2,
        address: str | None = None,
        wall_timeout_s: float = 300.0,
        log_dir: str = "logs",
        robot_prefix: str = "ray",
    ):
        try:
            import ray
        except ImportError:
            raise ExecutorError("--executor ray needs Ray: pip install -e '.[cluster]'") from None
        self.ray = ray
        self.jobs = max(1, jobs)
        self.own_cluster = not ray.is_initialized() and address is None
        if not ray.is_initialized():
            try:
                if address is None:  # a private instance: loopback only, no dashboard, one CPU per stack
                    self._start_private_ray()
                else:
                    ray.init(address=address, log_to_driver=False, configure_logging=False)
            except (ConnectionError, RuntimeError, ValueError) as e:
                where = f"the Ray cluster at {address}" if address else "a local Ray"
                raise ExecutorError(f"cannot start or join {where}: {str(e).strip().splitlines()[0]}") from None
        actor = ray.remote(num_cpus=CPUS_PER_STACK, max_restarts=1, max_task_retries=1)(StackActor)
        log_dir = str(Path(log_dir).resolve())
        self.actors: list[Any] = [actor.remote(f"{robot_prefix}{i}", log_dir, wall_timeout_s) for i in range(self.jobs)]

    def _start_private_ray(self, attempts: int = 3) -> None:
        """ray.init of a private instance. Ray gives its raylet a fixed 30 s to register and then raises a
        bare Exception; on a busy machine (seen at load 19 on 2 cores) that is not enough, so try again."""
        for attempt in range(1, attempts + 1):
            try:
                self.ray.init(
                    num_cpus=int(self.jobs * CPUS_PER_STACK),
                    include_dashboard=False,
                    _node_ip_address="127.0.0.1",
                    log_to_driver=False,
                    configure_logging=False,
                )
                return
            except Exception as e:  # Ray raises a plain Exception for this
                if "timed out during startup" not in str(e) or attempt == attempts:
                    raise RuntimeError(str(e)) from None
                self.ray.shutdown()

    def cluster_nodes(self) -> int:
        return sum(1 for n in self.ray.nodes() if n.get("Alive"))

    def run(self, specs: Iterable[TrialSpec]) -> Iterator[dict]:
        """Hand each idle actor the next trial (as ray.util.ActorPool does, but knowing which trial a
        failed call was running); yield records as they finish."""
        from ray.exceptions import RayError

        ray = self.ray
        todo = deque(reuse_order(specs))
        idle = list(self.actors)
        running: dict = {}  # object ref → (actor, spec)
        while todo or running:
            while idle and todo:
                actor, spec = idle.pop(), todo.popleft()
                running[actor.run.remote(spec)] = (actor, spec)
            ready, _ = ray.wait(list(running), num_returns=1)
            actor, spec = running.pop(ready[0])
            try:
                record = ray.get(ready[0])
            except RayError as e:  # the actor died again after Ray's restart and retry: an error record
                text = str(e).strip().splitlines()
                record = trial_record(spec, {"ok": False, "error": f"ray: {text[0] if text else type(e).__name__}"})
            idle.append(actor)
            yield record

    def stats(self) -> dict:
        return {"executor": self.name, "actors": len(self.actors)}

    def close(self) -> None:
        ray = self.ray
        if not ray.is_initialized():
            return
        try:
            ray.get([a.close.remote() for a in self.actors], timeout=60)
        except Exception:  # an actor already gone has nothing to close
            pass
        for a in self.actors:
            ray.kill(a)
        self.actors = []
        if self.own_cluster:
            ray.shutdown()
