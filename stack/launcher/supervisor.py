"""The launcher node: starts modules in dependency order, watches them, restarts, swaps, stops.

Everything runs on the node's single worker (a 20 Hz supervision timer, status/event subscriptions,
liveliness, the services), so the bookkeeping needs no locks; only the output readers are threads.
Lifecycle facts are NodeEvents on launcher/node_event (node = module id, pid = its process), so a
recording of the run tells who started, died, restarted and was swapped when.
"""

from __future__ import annotations

import dataclasses
import logging
import os
import threading
import time
from dataclasses import replace
from pathlib import Path
from typing import IO, Any

import yaml

from stack.launcher.console import Console, format_table, status_header
from stack.launcher.local import LocalControl
from stack.launcher.process import Instance
from stack.launcher.spec import LaunchSpec, ModuleSpec, swap_target
from stack.launcher.swap import Swap, check_request
from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.node import Node, Received
from stack.runtime.session import Security, ZenohSettings, load_settings
from stack.runtime.unique import ENV_REPLACES
from stack.security.layout import Keystore

SUPERVISE_PERIOD_S = 0.05
STABLE_S = 10.0  # alive this long → the consecutive-restart count starts again
STOP_GRACE_S = 3.0  # `bushwhack stop` / swap: SIGTERM, then SIGKILL after this
CONFIG_ERROR = 2  # node_main's exit code for a bad configuration: not worth restarting
TERMINAL = ("stopped", "exited", "failed")


@dataclasses.dataclass
class ModuleRun:
    """Runtime state of one module of the launch."""

    spec: ModuleSpec
    log: IO[str]
    log_lock: threading.Lock = dataclasses.field(default_factory=threading.Lock)
    state: str = "pending"  # pending starting alive restarting stopping stopped exited failed
    message: str = ""
    instance: Instance | None = None
    retiring: list[Instance] = dataclasses.field(default_factory=list)
    restarts: int = 0
    streak: int = 0
    next_start: float = 0.0
    instances_started: int = 0
    first_start_order: int | None = None
    exit_code: int | None = None
    waiting_ops: list[tuple[int, str]] = dataclasses.field(default_factory=list)

    @property
    def id(self) -> str:
        return self.spec.id


def launcher_settings(spec: LaunchSpec) -> ZenohSettings:
    """The launcher's own Zenoh settings: the launch's config plus its explicit endpoints (fixed ports)."""
    settings = load_settings(spec.zenoh)
    ep = spec.endpoints
    if ep.hub:
        settings = replace(settings, hub=ep.hub)
    if ep.listen:
        settings = replace(settings, listen=list(ep.listen))
    if ep.connect:
        settings = replace(settings, connect=[*settings.connect, *ep.connect])
    if spec.security:
        settings = replace(settings, security=Security(Keystore(Path(spec.security)), spec.name))
    return settings


class _ConsoleLogHandler(logging.Handler):
    def __init__(self, console: Console, log: IO[str]):
        super().__init__(logging.INFO)
        self.console, self.file = console, log

    def emit(self, record: logging.LogRecord) -> None:
        text = record.getMessage()
        self.console.line("launcher", text)
        try:
            self.file.write(f"{time.strftime('%H:%M:%S')} {record.levelname} {text}\n")
            self.file.flush()
        except ValueError:
            pass


class Launcher(Node):
    """Supervises the modules of one launch and answers status/stop/start/swap over Zenoh."""

    module = "launcher"

    def __init__(self, spec: LaunchSpec, run_dir: Path, console: Console, status_period_s: float = 10.0):
        self.spec, self.run_dir, self.console = spec, run_dir, console
        self.status_period_s = status_period_s
        self.runs: dict[str, ModuleRun] = {m.id: ModuleRun(m, open(run_dir / f"{m.id}.log", "a")) for m in spec.modules}
        self.swaps: dict[str, Swap] = {}
        self.results: dict[int, dict[str, Any]] = {}
        self._tickets = 0
        self._start_counter = 0
        self.exit_code = 0
        self.t0 = time.monotonic()
        self.all_alive_at: float | None = None
        self.shutting_down = False
        self._own_log = open(run_dir / "launcher.log", "a")
        super().__init__(
            spec.name,
            robot=spec.robot,
            zenoh_settings=launcher_settings(spec),
            lockstep=False,
            after=[],
            # one clock per log: in a lockstep launch the launcher's logs, events and status carry sim time
            # (0 until the simulator's first clock), as every module's do; its timers stay on the wall clock
            time_source="sim" if spec.time == "lockstep" else "wall",
        )
        self.log.addHandler(_ConsoleLogHandler(console, self._own_log))
        self.log.propagate = False

    # ----- wiring --------------------------------------------------------------------------------
    def setup(self) -> None:
        self.subscribe("*/status", self._on_status, queue="fifo", depth=1024)
        self.subscribe("*/node_event", self._on_node_event, queue="fifo", depth=1024)
        self.watch_alive(self._on_token)
        for name, handler in (
            ("status", self.srv_status),
            ("stop", self.srv_stop),
            ("start", self.srv_start),
            ("swap", self.srv_swap),
            ("result", self.srv_result),
        ):
            self.service(name, handler)
        self.every(SUPERVISE_PERIOD_S, self._supervise)
        # arbitrary command lines only from this machine's user (stack/launcher/local.py)
        self.local = LocalControl(lambda request: self.srv_swap(request, local=True), self.submit)
        if self.console.show_table:
            self.every(1.0 if self.console.tty else self.status_period_s, self.show_table)

    def announce(
        self, run: ModuleRun, kind: int, detail: str, pid: int = 0, exit_code: int = 0, spec: ModuleSpec | None = None
    ) -> None:
        """A lifecycle NodeEvent on launcher/node_event, about module `run`."""
        self.event(kind, detail, about=run.id, pid=pid, spec=(spec or run.spec).describe(), exit_code=exit_code)

    def _instances(self, run: ModuleRun) -> list[Instance]:
        swap = self.swaps.get(run.id)
        return [i for i in [run.instance, swap.instance if swap else None, *run.retiring] if i is not None]

    # ----- hearing from modules --------------------------------------------------------------------
    def _on_token(self, name: str, alive: bool) -> None:
        run = self.runs.get(name)
        if not alive or run is None or run.state != "starting" or run.instance is None or name in self.swaps:
            return
        if run.spec.alive_check == "token":  # a PUT after this instance started: a fresh declaration
            self._heard(run, run.instance)

    def _on_status(self, msg: bw.NodeStatus, info: Received) -> None:
        run = self.runs.get(msg.node)
        if run is None:
            return
        for inst in self._instances(run):
            if inst.owns(msg.pid):
                inst.last_status, inst.heard_at = msg, time.monotonic()
                if run.state == "hung" and inst is run.instance:
                    self.log.info("%s: status again (pid %d): no longer hung", run.id, inst.pid)
                    self._set_state(run, "alive", "")
                if any(t.publisher and t.topic == f"{run.id}/ack" and t.count > 0 for t in msg.topics):
                    inst.acked_tick = True
                self._heard(run, inst)
                return

    def _on_node_event(self, msg: bw.NodeEvent, info: Received) -> None:
        run = self.runs.get(msg.node)
        if run is None or msg.kind != bw.NodeEvent.ALIVE or not info.key.endswith(f"/{msg.node}/node_event"):
            return
        for inst in self._instances(run):
            if inst.owns(msg.pid):
                self._heard(run, inst)

    def _heard(self, run: ModuleRun, inst: Instance) -> None:
        if inst.alive_at is None and inst.running:
            inst.alive_at = time.monotonic()
            if inst is run.instance and run.state == "starting":
                self._set_state(run, "alive", "")
                took = inst.alive_at - inst.started
                self.log.info("%s: alive (pid %d, %.2f s after start)", run.id, inst.pid, took)
                self.announce(run, bw.NodeEvent.ALIVE, f"alive {took:.2f} s after start", inst.pid)

    # ----- state -----------------------------------------------------------------------------------
    def _set_state(self, run: ModuleRun, state: str, message: str) -> None:
        run.state, run.message = state, message
        still = []
        for ticket, kind in run.waiting_ops:
            if kind == "start" and state in ("alive", *TERMINAL):
                self._finish(ticket, state == "alive", f"{run.id}: {state}" + (f" ({message})" if message else ""))
            elif kind == "stop" and state in TERMINAL:
                self._finish(ticket, True, f"{run.id}: {state}")
            else:
                still.append((ticket, kind))
        run.waiting_ops = still

    def _ticket(self) -> int:
        self._tickets += 1
        self.results[self._tickets] = {"done": False}
        return self._tickets

    def _finish(self, ticket: int, ok: bool, message: str) -> None:
        self.results[ticket] = {"done": True, "ok": ok, "message": message}

    def _spawn(self, run: ModuleRun, spec: ModuleSpec, replaces: bool = False) -> Instance | None:
        env = {**os.environ, **self.spec.child_env(spec)}
        if replaces:  # a swap's new instance starts beside the old one under the same id, on purpose
            env[ENV_REPLACES] = "1"
        run.instances_started += 1
        if run.first_start_order is None:
            self._start_counter += 1
            run.first_start_order = self._start_counter
        try:
            inst = Instance(spec, env, run.instances_started, self.console.line, run.log, run.log_lock)
        except OSError as e:
            self.log.error("%s: cannot start %s: %s", run.id, spec.describe(), e)
            return None
        self.log.info("%s: started pid %d: %s", run.id, inst.pid, spec.describe())
        self.announce(run, bw.NodeEvent.STARTED, " ".join(inst.argv), inst.pid, spec=spec)
        return inst

    def _start(self, run: ModuleRun) -> None:
        inst = self._spawn(run, run.spec)
        if inst is None:
            self._set_state(run, "failed", "could not start the process")
            self.announce(run, bw.NodeEvent.FAILED, "could not start the process")
            return
        run.instance, run.exit_code = inst, None
        self._set_state(run, "starting", "")
        if run.spec.alive_check == "process":
            self._heard(run, inst)

    def _deps_ready(self, run: ModuleRun) -> bool:
        for dep in run.spec.dependencies:
            d = self.runs[dep]
            if not (d.state == "alive" or (d.state == "exited" and d.exit_code == 0)):
                return False
        return True

    # ----- the supervision loop ----------------------------------------------------------------------
    def _supervise(self) -> None:
        if self.shutting_down:
            return
        now = time.monotonic()
        for run in self.runs.values():
            self._reap_retiring(run, now)
            inst = run.instance
            if inst is not None and inst.poll() is not None:
                self._on_exit(run, inst, now)
            elif inst is not None and run.state == "starting" and now - inst.started > run.spec.alive_timeout_s:
                inst.fail_reason = f"not alive within {run.spec.alive_timeout_s:.1f} s"
                self.log.warning("%s: %s; killing pid %d", run.id, inst.fail_reason, inst.pid)
                inst.kill()
            elif inst is not None and run.state in ("alive", "hung") and inst.heard_at is not None:
                self._check_progress(run, inst, now)
            elif (
                inst is not None
                and run.state == "stopping"
                and inst.term_sent
                and not inst.kill_sent
                and now - inst.term_sent > STOP_GRACE_S
            ):
                inst.kill()
            if run.state == "pending" and self._deps_ready(run):
                self._start(run)
            elif run.state == "restarting" and now >= run.next_start:
                self._start(run)
        for swap in list(self.swaps.values()):
            self._advance_swap(swap, now)
        self._check_launch(now)

    def _check_progress(self, run: ModuleRun, inst: Instance, now: float) -> None:
        """A live process whose status stopped coming is hung: reported, and with on_hang: restart killed
        (its exit then goes through the restart policy)."""
        silent = now - (inst.heard_at or now)
        if silent <= run.spec.hang_timeout_s or inst.kill_sent:
            return
        reason = f"hung: no status for {silent:.1f} s (hang_timeout_s {run.spec.hang_timeout_s:g})"
        if run.state != "hung":
            self.log.warning(
                "%s: %s (pid %d)%s", run.id, reason, inst.pid, "; killing it" * (run.spec.on_hang == "restart")
            )
            self._set_state(run, "hung", reason)
        if run.spec.on_hang == "restart":
            inst.fail_reason = reason
            inst.kill()

    def _reap_retiring(self, run: ModuleRun, now: float) -> None:
        for inst in list(run.retiring):
            if inst.poll() is not None:
                code = inst.reap()
                run.retiring.remove(inst)
                self.announce(
                    run,
                    bw.NodeEvent.STOPPED,
                    f"instance {inst.number} (pid {inst.pid}) stopped, exit code {code}",
                    inst.pid,
                    code,
                    spec=inst.spec,
                )
            elif inst.term_sent and now - inst.term_sent > STOP_GRACE_S and not inst.kill_sent:
                self.log.warning("%s: pid %d ignored SIGTERM for %.1f s; SIGKILL", run.id, inst.pid, STOP_GRACE_S)
                inst.kill()

    def _on_exit(self, run: ModuleRun, inst: Instance, now: float) -> None:
        code = inst.reap()
        run.exit_code = code
        run.instance = None
        words = inst.last_words()
        reason = inst.fail_reason or f"exit code {code}" + (f": {words}" if code != 0 and words else "")
        self.announce(run, bw.NodeEvent.EXITED, reason, inst.pid, code)
        if run.state == "stopping":
            self.log.info("%s: stopped (pid %d, exit code %d)", run.id, inst.pid, code)
            self._set_state(run, "stopped", "stopped on request")
            return
        if run.id in self.swaps:  # the old one died while its successor starts: the swap decides
            self.log.warning("%s: pid %d exited (%s) during a swap", run.id, inst.pid, reason)
            return
        self._after_exit(run, inst, code, reason, now)

    def _after_exit(self, run: ModuleRun, inst: Instance | None, code: int, reason: str, now: float) -> None:
        spec = run.spec
        failed = code != 0
        if inst is not None and inst.alive_at is not None and now - inst.alive_at >= STABLE_S:
            run.streak = 0
        if spec.module and code == CONFIG_ERROR and (inst is None or inst.alive_at is None):
            self._give_up(run, f"configuration error: {inst.last_words(1) if inst else reason}")
            return
        if spec.restart == "always" or (spec.restart == "on-failure" and failed):
            if run.streak >= spec.max_restarts:
                self._give_up(run, f"gave up after {spec.max_restarts} restarts ({reason})")
                return
            run.streak += 1
            run.restarts += 1
            delay = spec.delay_for(run.streak)
            run.next_start = now + delay
            self._set_state(run, "restarting", f"{reason}; restart {run.streak}/{spec.max_restarts} in {delay:.1f} s")
            self.log.warning("%s: %s", run.id, run.message)
            self.announce(run, bw.NodeEvent.RESTARTING, run.message, inst.pid if inst else 0, code)
        elif failed:
            self._give_up(run, f"{reason} (restart: {spec.restart})")
        else:
            self._set_state(run, "exited", f"finished (exit code 0, restart: {spec.restart})")
            self.log.info("%s: %s", run.id, run.message)

    def _give_up(self, run: ModuleRun, message: str) -> None:
        self._set_state(run, "failed", message)
        self.log.error("%s: failed: %s%s", run.id, message, " (required)" if run.spec.required else "")
        self.announce(run, bw.NodeEvent.FAILED, message, 0, run.exit_code or 0)

    def _check_launch(self, now: float) -> None:
        if self.all_alive_at is None and all(r.state == "alive" for r in self.runs.values()):
            self.all_alive_at = now
            self.log.info("all %d modules alive (%.2f s after launch)", len(self.runs), now - self.t0)
            self.show_table()
        failed = [r.id for r in self.runs.values() if r.state == "failed" and r.spec.required]
        if failed:
            self.log.error(
                "required module%s %s failed for good: stopping the launch", "s" * (len(failed) > 1), ", ".join(failed)
            )
            self.exit_code = 1
            self.stop()
        elif all(r.state in ("exited", "failed") for r in self.runs.values()) and not self.swaps:
            self.log.info("every module has finished: stopping the launch")
            self.stop()

    # ----- swap ------------------------------------------------------------------------------------
    def _advance_swap(self, swap: Swap, now: float) -> None:
        run = swap.run
        outcome = swap.step(now)
        if outcome is None:
            return
        del self.swaps[run.id]
        new = swap.instance
        if outcome:  # failed: the old one keeps running
            if new.running:
                new.kill()
            run.retiring.append(new)
            self.log.error(
                "%s: swap to %s failed: %s; %s",
                run.id,
                swap.target.describe(),
                outcome,
                "the old instance keeps running" if run.instance else "the old instance is gone too",
            )
            self.announce(run, bw.NodeEvent.SWAP_FAILED, outcome, new.pid, spec=swap.target)
            self._finish(swap.ticket, False, outcome)
            if run.instance is None:
                self._after_exit(run, None, run.exit_code or 1, "exited during a failed swap", now)
            return
        old = run.instance
        if old is not None:
            old.terminate()
            run.retiring.append(old)
        run.instance, run.spec = new, swap.target
        run.streak = 0
        self._set_state(run, "alive", "")
        overlap = now - new.started
        detail = f"pid {old.pid if old else '-'} → {new.pid} after {overlap:.2f} s" + (
            " (the new one acked a tick first)" if swap.target.lockstep else ""
        )
        self.log.info("%s: swapped to %s: %s", run.id, swap.target.describe(), detail)
        self.announce(run, bw.NodeEvent.SWAP_DONE, detail, new.pid, spec=swap.target)
        self._finish(swap.ticket, True, f"{run.id}: {detail}")

    # ----- services (on the worker) --------------------------------------------------------------------
    def _run_of(self, request: dict) -> ModuleRun:
        module_id = request.get("module_id") or request.get("id")
        if module_id not in self.runs:
            raise KeyError(f"no module '{module_id}' in this launch (modules: {', '.join(self.runs)})")
        return self.runs[module_id]

    def srv_status(self, request: dict) -> dict:
        return {"ok": True, **self.status()}

    def srv_result(self, request: dict) -> dict:
        result = self.results.get(int(request.get("ticket", 0)))
        if result is None:
            return {"ok": False, "error": f"unknown ticket {request.get('ticket')}"}
        return {"ok": True, **result}

    def srv_stop(self, request: dict) -> dict:
        try:
            run = self._run_of(request)
        except KeyError as e:
            return {"ok": False, "error": str(e.args[0])}
        if run.id in self.swaps:
            return {"ok": False, "error": f"{run.id}: a swap is in progress"}
        ticket = self._ticket()
        if run.state in TERMINAL:
            self._finish(ticket, True, f"{run.id}: already {run.state}")
        elif run.instance is not None and run.instance.running:
            run.waiting_ops.append((ticket, "stop"))
            self._set_state(run, "stopping", "stop requested")
            run.instance.terminate()
            self.log.info("%s: stopping pid %d on request", run.id, run.instance.pid)
        else:
            run.waiting_ops.append((ticket, "stop"))
            self._set_state(run, "stopped", "stopped on request")
        return {"ok": True, "ticket": ticket}

    def srv_start(self, request: dict) -> dict:
        try:
            run = self._run_of(request)
        except KeyError as e:
            return {"ok": False, "error": str(e.args[0])}
        ticket = self._ticket()
        if run.state == "alive":
            self._finish(ticket, True, f"{run.id}: already alive (pid {run.instance.pid if run.instance else '-'})")
        elif run.state in TERMINAL:
            run.streak = 0
            run.waiting_ops.append((ticket, "start"))
            self._start(run)
        else:
            self._finish(ticket, False, f"{run.id}: is {run.state}; start works on stopped, exited or failed modules")
        return {"ok": True, "ticket": ticket}

    def srv_swap(self, request: dict, local: bool = False) -> dict:
        """Over Zenoh only what the launch file names; through the local socket any command line."""
        try:
            run = self._run_of(request)
            if run.id in self.swaps:
                raise ValueError(f"{run.id}: a swap is already in progress")
            if run.state != "alive" or run.instance is None:
                raise ValueError(f"{run.id}: is {run.state}, a swap needs it alive (use start)")
            target = swap_target(run.spec, request)
            if not local:
                check_request(self.spec, request)  # what the network may start: only what the launch file names
        except (KeyError, ValueError) as e:
            return {"ok": False, "error": str(e.args[0]) if isinstance(e, KeyError) else str(e)}
        ticket = self._ticket()
        self.announce(
            run, bw.NodeEvent.SWAP_BEGIN, f"pid {run.instance.pid} → {target.describe()}", run.instance.pid, spec=target
        )
        self.log.info("%s: swap begins: %s → %s", run.id, run.spec.describe(), target.describe())
        new = self._spawn(run, target, replaces=True)
        if new is None:
            self._finish(ticket, False, "could not start the new process")
            self.announce(run, bw.NodeEvent.SWAP_FAILED, "could not start the new process", spec=target)
            return {"ok": True, "ticket": ticket}
        self.swaps[run.id] = Swap(ticket, run, target, new)
        return {"ok": True, "ticket": ticket}

    # ----- status ---------------------------------------------------------------------------------
    def module_status(self, run: ModuleRun) -> dict[str, Any]:
        inst = run.instance
        status: Any = inst.last_status if inst else None  # a bw.NodeStatus (process.py leaves it untyped)
        own = f"{run.id}/"
        topics = [t for t in (status.topics if status else []) if not t.topic.startswith(own)]
        swap = self.swaps.get(run.id)
        # a node that reports itself stalled (stack/runtime/node.py, STALL_S) shows so while its process lives
        state = "stalled" if run.state == "alive" and status is not None and status.state == "stalled" else run.state
        return {
            "id": run.id,
            "spec": run.spec.describe(),
            "pid": inst.pid if inst else None,
            "state": state,
            "restarts": run.restarts,
            "required": run.spec.required,
            "lockstep": run.spec.lockstep,
            "message": (f"swapping ({swap.phase}, new pid {swap.instance.pid})" if swap else run.message),
            "uptime_s": round(time.monotonic() - inst.started, 2) if inst else None,
            "exit_code": run.exit_code,
            "publishes": {t.topic: round(t.rate_hz, 2) for t in topics if t.publisher},
            "receives": {t.topic: round(t.rate_hz, 2) for t in topics if not t.publisher},
        }

    def status(self) -> dict[str, Any]:
        modules = [self.module_status(r) for r in self.runs.values()]
        return {
            "launch": str(self.spec.file),
            "name": self.name,
            "robot": self.robot,
            "time": self.spec.time,
            "run_dir": str(self.run_dir),
            "pid": os.getpid(),
            "uptime_s": round(time.monotonic() - self.t0, 2),
            "all_alive": all(m["state"] == "alive" for m in modules),
            "modules": modules,
            "local_control": str(self.local.path),
        }

    def show_table(self) -> None:
        st = self.status()
        header = status_header(st)
        self.console.table(format_table(st["modules"], header))

    # ----- shutdown -------------------------------------------------------------------------------
    def shutdown(self) -> float:
        """Stop every module in reverse start order within the launch's stop budget; returns seconds."""
        self.shutting_down = True
        t0 = time.monotonic()
        deadline = t0 + self.spec.stop_timeout_s - 0.3
        order = sorted(self.runs.values(), key=lambda r: -(r.first_start_order or 0))
        for index, run in enumerate(order):
            left = len(order) - index
            for inst in self._instances(run):
                if inst.reaped:
                    continue
                grace = max(0.1, (deadline - time.monotonic() - 0.25 * (left - 1)) / left)
                was_running = inst.running
                code = inst.stop(grace)
                if was_running:
                    how = "SIGKILL" if inst.kill_sent else "SIGTERM"
                    self.log.info("%s: stopped pid %d (%s, exit code %d)", run.id, inst.pid, how, code)
                    self.announce(run, bw.NodeEvent.STOPPED, f"launch shutdown ({how})", inst.pid, code, spec=inst.spec)
            if run.state not in TERMINAL:
                run.state = "stopped"
        for run in self.runs.values():
            for inst in self._instances(run):
                inst.signal_group(9)
                inst.join_output(0.5)
        took = time.monotonic() - t0
        self.log.info("launch stopped in %.2f s (exit code %d)", took, self.exit_code)
        return took

    def close(self) -> None:
        super().close()
        self.local.close()
        for run in self.runs.values():
            run.log.close()
        self._own_log.close()

    def write_resolved(self) -> None:
        """The effective launch (after includes and --set) next to the logs, for the record."""
        data = dataclasses.asdict(self.spec)
        data["file"], data["log_dir"] = str(self.spec.file), str(self.spec.log_dir)
        (self.run_dir / "launch.resolved.yaml").write_text(yaml.safe_dump(data, sort_keys=False))
