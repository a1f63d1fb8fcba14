"""Stacks that serve many trials, and the executors that run a benchmark's trials on them.

A `TrialStack` is one `bushwhack launch` of the navigation stack in lockstep with the simulator held
(`sim.hold=true`): it starts once, then runs trial after trial through services, in this order —
sim `reset` (world, seed, start; the simulator pauses), mapping `reset` (an empty grid), speedmap
`reset` (β, α, model, online β; the rule starts afresh), control `reset` (a new planner: warm start,
random stream, goal), mission `start` (the goal and timeout), sim `resume`. The simulator pauses by
itself at the end of the tick on which the mission reports the goal ended, and `trial_stats` tells
the trial's ticks, message counts and where the wall time went. Every piece of per-trial state is
reset, so a (world, route, seed, β) trial gives the same trajectory whether it is the first trial
of a fresh stack or the fortieth of a reused one (tests/test_experiments_stackpool.py).

A `TrialWorker` owns at most one stack: it (re)starts the stack when needed (first trial, a trial
with other launch settings, a broken stack) and retries a trial once on a new stack when its stack
hung (no result within the wall timeout) or a module died (the launcher's EXITED/RESTARTING events);
the record says so (`attempts`, `retried_because`).

Executors run a list of `TrialSpec`s and yield the records as they finish: `LocalExecutor` (default)
keeps `jobs` workers, each with its own stack, namespace and Zenoh hub on loopback;
`stack.experiments.ray_executor.RayExecutor` does the same with Ray actors on a cluster. Both hand
out the trials in `reuse_order`: a recorded trial needs a stack of its own, closed after it, so the
recorded ones go last and never make a worker start its serving stack again.
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from stack.config import resolve_config_path
from stack.experiments.trial import AUTO_BETA, LaunchRun, TrialSpec, trial_record, unclean_line, yaml_value
from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.lockstep import JOIN_SETTLE_S

if TYPE_CHECKING:
    from stack.runtime.client import GraphClient

STARTUP_TIMEOUT_S = 180.0  # a stack that is not serving within this long has failed to start
SERVICE_TIMEOUT_S = 30.0  # one reset/start call (the sim's reset rebuilds the world)
ENDED = (bw.NavStatus.SUCCEEDED, bw.NavStatus.FAILED_TIMEOUT, bw.NavStatus.ABORTED)
BROKEN_EVENTS = {bw.NodeEvent.EXITED: "exited", bw.NodeEvent.RESTARTING: "restarting", bw.NodeEvent.FAILED: "failed"}
DEFAULT_LAUNCH = "nav_bench.yaml"
RECORD_LAUNCH = "nav.yaml"
# launch settings of a serving stack: held simulator, a mission that stays up and writes no file, and
# patient lockstep (a busy machine must slow a trial down, never let the simulator step past a module)
SERVING_SETS = (
    "sim.hold=true",
    "mission.exit_when_done=false",
    "mission.result_file=",
    "sim.participant_timeout_s=300",
    "sim.lockstep_timeout_s=120",
)


class ExecutorError(RuntimeError):
    """An executor cannot be built (Ray missing, a cluster that does not answer): a one-line reason."""


class StackFailure(RuntimeError):
    """The stack could not run the trial (it hung, a module died, a service failed)."""


@dataclass(frozen=True)
class StackKey:
    """What a stack is launched with; trials with another key need another stack."""

    launch_file: str
    sets: tuple[str, ...]


def stack_key(spec: TrialSpec) -> StackKey:
    """The launch file and launch-time settings a trial needs (its per-trial values go through services)."""
    sets = [f"speedmap.model_path={spec.model}", *spec.extra_sets]
    launch = spec.launch_file or (RECORD_LAUNCH if spec.record else DEFAULT_LAUNCH)
    if spec.record:
        sets.append(f"recorder.output={spec.record}")
    # the simulator's reset loads worlds only from configs/worlds/ and the folders its launch names
    world_dir = resolve_config_path(spec.world).resolve().parent
    sets.append(f"sim.reset_world_dirs={yaml_value([str(world_dir)])}")
    return StackKey(launch, tuple(sets))


def speedmap_request(spec: TrialSpec, start_beta: float | None = None) -> dict:
    """The speed map's per-trial parameters: a fixed β with online β off, or online β from its start β."""
    request = {"model_path": spec.model, "alpha": spec.alpha}
    if spec.beta == AUTO_BETA:
        request["online_beta.enabled"] = True
        if start_beta is not None:
            request["beta"] = start_beta
    else:
        request.update({"online_beta.enabled": False, "beta": float(spec.beta)})
    return request


def variant_requests(name: str | None) -> dict[str, dict]:
    """The per-module reset requests of a stack variant (none for the plain β trials)."""
    if name is None:
        return {}
    from stack.experiments.variants import configured_critics, variant_of

    return variant_of(name).requests(configured_critics())


class TrialStack:
    """One running navigation stack that runs trials one after another (see the module docstring)."""

    def __init__(self, key: StackKey, robot: str, log_dir: str, echo: Callable[[str], None] | None = None):
        self.key, self.robot, self.log_dir, self.echo = key, robot, log_dir, echo
        self.run_: LaunchRun | None = None
        self.client: GraphClient | None = None
        self.broken: str | None = None
        self.trials = 0
        self.startup_s: float | None = None
        self.start_beta: float | None = None
        self._ended = threading.Event()
        self._goal_id = -1
        self.module_ids: set[str] = {"estimation"}
        self._unsubscribe: list[Callable[[], None]] = []

    # ----- life ---------------------------------------------------------------------------------------
    def start(self) -> TrialStack:
        from stack.runtime.client import GraphClient, ServiceError

        t0 = time.monotonic()
        self.run_ = LaunchRun(
            self.key.launch_file, [*SERVING_SETS, *self.key.sets], self.robot, self.log_dir, self.echo
        ).start()
        assert self.run_.proc is not None  # set by start()
        self.client = GraphClient(self.robot, hub=self.run_.hub)
        self._unsubscribe = [
            self.client.subscribe("mission/nav_status", self._on_status),
            self.client.subscribe("*/node_event", self._on_event),
        ]
        deadline = t0 + STARTUP_TIMEOUT_S
        while True:  # the held simulator answers once every participant has joined (tick 0 done)
            if self.run_.proc.poll() is not None:
                raise StackFailure(f"stack {self.robot} exited while starting:\n" + "\n".join(self.run_.lines[-15:]))
            try:
                wait = min(5.0, max(0.5, deadline - time.monotonic()))
                stats = self.client.call("sim", "trial_stats", timeout_s=wait)
                if not stats["missing"]:  # (a simulator that gave up waiting starts without the late ones)
                    break
                missing = stats["missing"]
            except ServiceError:
                missing = ["sim"]
            if time.monotonic() >= deadline:
                raise StackFailure(
                    f"stack {self.robot} not serving within {STARTUP_TIMEOUT_S:.0f} s (missing "
                    f"{missing}):\n" + "\n".join(self.run_.lines[-15:])
                )
            time.sleep(0.2)
        try:
            params = self.client.param_get("speedmap", "beta", timeout_s=SERVICE_TIMEOUT_S)
        except ServiceError as e:
            raise StackFailure(f"stack {self.robot}: {e}") from None
        self.start_beta = float(params["value"])  # the configured β: online-β trials start from it
        from stack.launcher.spec import load_launch

        spec = load_launch(self.key.launch_file)
        self.module_ids = {m.id for m in spec.modules}  # which modules have state to reset per trial
        time.sleep(JOIN_SETTLE_S)  # late joiners are waited for from JOIN_SETTLE_S after they appeared
        self.startup_s = time.monotonic() - t0
        # a module the launcher restarted while the stack came up (slow to announce itself on a busy
        # machine) is a fresh one: the stack serves, so it is sound
        self.broken = None
        return self

    def close(self) -> None:
        for undeclare in self._unsubscribe:
            undeclare()
        self._unsubscribe = []
        if self.client is not None:
            self.client.close()
            self.client = None
        if self.run_ is not None:
            self.run_.stop()

    def pids(self) -> dict[str, int]:
        """node → process id, from the nodes' status (for tests that kill a module)."""
        assert self.client is not None  # started
        return {name: status.pid for name, status in self.client.statuses().items()}

    # ----- Zenoh threads ------------------------------------------------------------------------------
    def _on_status(self, key: str, header, msg) -> None:
        if isinstance(msg, bw.NavStatus) and msg.state in ENDED and msg.goal_id // 1000 == self._goal_id // 1000:
            self._ended.set()

    def _on_event(self, key: str, header, msg) -> None:
        if isinstance(msg, bw.NodeEvent) and msg.kind in BROKEN_EVENTS and self.broken is None:
            self.broken = f"{msg.node} {BROKEN_EVENTS[msg.kind]}: {msg.detail}"
            self._ended.set()  # nothing more will come: wake the trial up

    # ----- one trial ----------------------------------------------------------------------------------
    def _call(self, node: str, service: str, request: dict | None = None) -> dict:
        from stack.runtime.client import ServiceError

        assert self.client is not None  # started
        try:
            reply = self.client.call(node, service, request or {}, timeout_s=SERVICE_TIMEOUT_S)
        except ServiceError as e:
            raise StackFailure(f"{node} {service}: {e}") from None
        if not reply.get("ok"):
            raise StackFailure(f"{node} {service}: {reply.get('error')}")
        return reply

    def run(
        self, spec: TrialSpec, wall_timeout_s: float = 300.0, on_started: Callable[[TrialStack], None] | None = None
    ) -> dict:
        """Run one trial; returns the mission's result, the trial's counters and timings.
        Raises StackFailure when the stack hung or a module died (the stack is then broken)."""
        if self.broken:
            raise StackFailure(self.broken)
        t0 = time.monotonic()
        parts: dict[str, float] = {}
        assert self.run_ is not None and self.run_.proc is not None  # started
        lines_before = len(self.run_.lines)  # this trial's launch output starts here

        def step(node: str, service: str, request: dict | None = None) -> dict:
            t = time.monotonic()
            reply = self._call(node, service, request)
            parts[f"{node}.{service}"] = time.monotonic() - t
            return reply

        step("sim", "reset", {"world": spec.world, "seed": spec.seed, "start": list(spec.start)})
        variant = variant_requests(spec.variant)
        if "estimation" in self.module_ids:
            step("estimation", "reset")
        step("mapping", "reset", variant.get("mapping"))
        step("speedmap", "reset", {**speedmap_request(spec, self.start_beta), **variant.get("speedmap", {})})
        step("control", "reset", variant.get("control"))
        self._ended.clear()
        self._goal_id = step(
            "mission", "start", {"goals": [list(spec.goal)], "timeout": spec.timeout_s, "result_file": ""}
        )["goal_id"]
        step("sim", "resume")
        overhead = time.monotonic() - t0  # reset to first tick
        if on_started is not None:
            on_started(self)
        ended = self._ended.wait(wall_timeout_s)
        if self.broken or not ended or self.run_.proc.poll() is not None:
            self.broken = self.broken or (
                f"no result within {wall_timeout_s:.0f} s (stack hung)"
                if self.run_.proc.poll() is None
                else "the launch exited"
            )
            raise StackFailure(self.broken)
        result = self._call("mission", "result")
        deadline = time.monotonic() + SERVICE_TIMEOUT_S
        while not (stats := self._call("sim", "trial_stats"))["paused"]:  # pauses at the end of that tick
            if time.monotonic() > deadline:
                self.broken = "the simulator did not pause after the mission ended"
                raise StackFailure(self.broken)
            time.sleep(0.01)
        if self.broken:  # a module died while the trial ended: its counts cannot be trusted
            raise StackFailure(self.broken)
        if stats.get("late_ticks"):  # stepped past a participant: not the reproducible trial
            raise StackFailure(f"not a clean lockstep run: {stats['late_ticks']} tick(s) stepped past a late module")
        unclean = [line for line in self.run_.lines[lines_before:] if unclean_line(line)]
        if unclean:  # e.g. a node handled a tick without an input it was told of
            raise StackFailure(f"not a clean lockstep run: {unclean[0].strip()}")
        self.trials += 1
        result.update(
            ok=True,
            wall_s=time.monotonic() - t0,
            overhead_s=overhead,
            overhead_parts_s=parts,
            stats=stats,
            stack_trial=self.trials,
        )
        return result


def reuse_order(specs: Iterable[TrialSpec]) -> list[TrialSpec]:
    """The trials in the order to hand out: those that leave a reusable stack first, the recorded ones
    (each on a stack that is closed after it) last; otherwise as given. The order changes no trial's
    result: a serving stack gives every trial the result of a fresh one."""
    return sorted(specs, key=lambda spec: spec.record is not None)


class TrialWorker:
    """Runs trials on one stack of its own, restarting it when needed and retrying a failed trial once."""

    def __init__(
        self, robot: str, log_dir: str, wall_timeout_s: float = 300.0, echo: Callable[[str], None] | None = None
    ):
        self.robot, self.log_dir, self.wall_timeout_s, self.echo = robot, log_dir, wall_timeout_s, echo
        self.stack: TrialStack | None = None
        self.starts = 0
        self.startup_s = 0.0
        self.on_started: Callable[[TrialStack], None] | None = None  # test hook: called once a trial runs

    def stack_for(self, key: StackKey) -> TrialStack:
        if self.stack is not None and (self.stack.key != key or self.stack.broken):
            self.stack.close()
            self.stack = None
        if self.stack is None:
            self.starts += 1
            Path(self.log_dir).mkdir(parents=True, exist_ok=True)
            stack = self.stack = TrialStack(key, f"{self.robot}s{self.starts}", self.log_dir, self.echo)
            try:  # (self.stack is set first: close() from another thread must stop a stack still starting)
                stack.start()
            except BaseException:
                stack.close()
                self.stack = None
                raise
            self.startup_s += stack.startup_s or 0.0
        return self.stack

    def run(self, spec: TrialSpec) -> dict:
        """The trial's record; a trial whose stack failed runs once more on a fresh stack."""
        failures: list[str] = []
        for attempt in (1, 2):
            try:
                stack = self.stack_for(stack_key(spec))
                hook, self.on_started = self.on_started, None
                res = stack.run(spec, self.wall_timeout_s, hook)
            except StackFailure as e:
                failures.append(str(e))
                if self.stack is not None:
                    self.stack.broken = self.stack.broken or str(e)
                continue
            res.update(attempts=attempt, retried_because=failures[0] if failures else None)
            record = trial_record(spec, res)
            if spec.record:  # the recorder's file is complete only once the stack has stopped
                self.close()
            return record
        return trial_record(
            spec, {"ok": False, "error": f"failed twice: {failures[-1]}", "attempts": 2, "retried_because": failures[0]}
        )

    def close(self) -> None:
        if self.stack is not None:
            self.stack.close()
            self.stack = None


class LocalExecutor:
    """`jobs` workers on this machine, each with its own stack (own namespace, own Zenoh hub)."""

    name = "local"

    def __init__(self, jobs: int = 2, wall_timeout_s: float = 300.0, robot_prefix: str = "nav", log_dir: str = "logs"):
        self.workers = [TrialWorker(f"{robot_prefix}{i}", log_dir, wall_timeout_s) for i in range(max(1, jobs))]

    def run(self, specs: Iterable[TrialSpec]) -> Iterator[dict]:
        """Yield each trial's record as it finishes (any order)."""
        todo: queue.SimpleQueue = queue.SimpleQueue()
        specs = reuse_order(specs)
        for spec in specs:
            todo.put(spec)
        done: queue.SimpleQueue = queue.SimpleQueue()

        def work(worker: TrialWorker) -> None:
            try:
                while True:
                    try:
                        spec = todo.get_nowait()
                    except queue.Empty:
                        return
                    try:
                        done.put(worker.run(spec))
                    except Exception as e:  # the stack would not even start: the trial is an error
                        done.put(trial_record(spec, {"ok": False, "error": f"stack failed to start: {e}"}))
            finally:
                worker.close()

        threads = [threading.Thread(target=work, args=(w,), daemon=True) for w in self.workers]
        for t in threads:
            t.start()
        for _ in specs:
            yield done.get()
        for t in threads:
            t.join()

    def stats(self) -> dict:
        return {
            "executor": self.name,
            "stacks_started": sum(w.starts for w in self.workers),
            "stack_startup_s": sum(w.startup_s for w in self.workers),
        }

    def close(self) -> None:
        for w in self.workers:
            w.close()
