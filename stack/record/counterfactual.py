"""Counterfactual replay: a run's inputs into freshly started modules, their outputs into a new log.

1. a recorder and the given modules start in a fresh namespace (so nothing of a live stack hears them);
2. the player replays the selected input topics of LOG remapped into that namespace, driving the clock
   (optionally in lockstep, so every tick waits for the modules, each after the one started before
   it, and replayed messages stamped t go out before tick t: deterministic); the catalog's command
   inputs (the mission's goal) go with them unless asked not to, so a fresh controller plans toward
   the goal the original one had;
3. the modules and the recorder stop; the new log is compared with the original, topic by topic.
"""

from __future__ import annotations

import os
import shlex
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from stack.msgs.catalog import command_inputs
from stack.record.compare import compare
from stack.record.patterns import key_robot
from stack.record.playback import Event, Playback, PlayOptions
from stack.record.player import Player
from stack.record.reading import LogError, open_log
from stack.runtime.client import GraphClient


def source_robot(path: str | Path) -> str:
    with open_log(path) as reader:
        summary = reader.get_summary()
    for channel in summary.channels.values() if summary else []:
        robot = key_robot(channel.topic)
        if robot:
            return robot
    raise LogError(f"'{path}' has no Bushwhack topics (bw/<robot>/...)")


def with_command_inputs(inputs: list[str]) -> list[str]:
    """The input patterns plus each catalog command input (mission/goal) they do not already cover."""
    from stack.record.patterns import matches

    extra = [path for path in command_inputs() if not any(matches(p, path) for p in inputs)]
    return [*inputs, *extra]


class TickOrdered(Playback):
    """The replay with every message stamped t before the clock tick t. In a lockstep run the
    mission's goal and the upstream modules' outputs of tick t are published while tick t is
    handled, so they were recorded after its clock; but the original downstream modules had them
    before they handled t (`after:`), and fresh ones replayed into must have them too."""

    def events(self) -> Iterator[Event]:
        clock: Event | None = None
        moved: list[Event] = []  # stamped as the held tick
        rest: list[Event] = []  # everything else after it, in order
        for event in super().events():
            if event.is_clock:
                yield from ((*moved, clock, *rest) if clock is not None else rest)
                clock, moved, rest = event, [], []
            elif clock is not None and event.stamp_ns == clock.stamp_ns:
                moved.append(event)
            else:
                rest.append(event)
        yield from ((*moved, clock, *rest) if clock is not None else rest)


def _module_cmd(spec: str, namespace: str, lockstep: bool, after: str | None = None) -> list[str]:
    module, *args = shlex.split(spec)
    cmd = [sys.executable, "-m", module, *args, "--robot", namespace]
    if lockstep and "--lockstep" not in args:
        cmd.append("--lockstep")
    if lockstep and after and "--after" not in args:
        cmd += ["--after", after]
    return cmd


def _start_modules(
    modules: list[str],
    procs: list[subprocess.Popen],
    namespace: str,
    lockstep: bool,
    recorder: subprocess.Popen,
    env: dict[str, str],
    sink: Any,
    module_log: Path,
    timeout_s: float = 60.0,
) -> None:
    """Start the modules and wait until each is alive. In lockstep they start one at a time, each
    handling a tick after the node started before it (as a launch file's `after:`), so the fresh
    pipeline sees its inputs in the original's order, whatever the machine's speed; the node names
    come from the liveliness tokens that appear. Started processes go into `procs` (the caller stops them)."""
    with GraphClient(namespace) as client:

        def wait_for(count: int) -> list[str]:
            deadline = time.monotonic() + timeout_s
            while len(names := client.alive(0.5)) < count:
                dead = [p.args for p in [recorder, *procs] if p.poll() is not None]
                if dead or time.monotonic() > deadline:
                    raise RuntimeError(f"counterfactual: modules did not start ({dead or 'timeout'}); see {module_log}")
                time.sleep(0.1)
            return names

        if not lockstep:
            procs += [
                subprocess.Popen(_module_cmd(m, namespace, False), env=env, stdout=sink, stderr=sink) for m in modules
            ]
            wait_for(1 + len(procs))
            return
        known, previous = set(wait_for(1)), None
        for spec in modules:
            procs.append(
                subprocess.Popen(_module_cmd(spec, namespace, True, previous), env=env, stdout=sink, stderr=sink)
            )
            names = set(wait_for(len(known) + 1))
            previous = min(names - known) if names - known else previous
            known = names


def _stop(proc: subprocess.Popen, timeout_s: float) -> int:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5)
    return proc.returncode


def run_counterfactual(
    log: str | Path,
    output: str | Path,
    inputs: list[str],
    modules: list[str],
    *,
    namespace: str | None = None,
    rate: float = 1.0,
    lockstep: bool = False,
    allow_actuation: bool = False,
    settle_s: float = 1.0,
    compare_topics: list[str] | None = None,
    start_s: float | None = None,
    end_s: float | None = None,
    progress: bool = True,
    replay_command_inputs: bool = True,
) -> dict[str, Any]:
    """Run it end to end; returns the comparison report (plus where the module output went)."""
    log, output = Path(log), Path(output)
    if replay_command_inputs:
        inputs = with_command_inputs(inputs)
    original = source_robot(log)
    namespace = namespace or "cf" + uuid.uuid4().hex[:8]
    output.parent.mkdir(parents=True, exist_ok=True)
    module_log = output.with_suffix(".modules.log")
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    procs: list[subprocess.Popen] = []
    with open(module_log, "w") as sink:
        recorder = subprocess.Popen(
            [sys.executable, "-m", "stack.record.recorder", "--robot", namespace, "--set", f"output={output}"],
            env=env,
            stdout=sink,
            stderr=sink,
        )
        try:
            _start_modules(modules, procs, namespace, lockstep, recorder, env, sink, module_log)
            options = PlayOptions(
                rate=rate,
                include=inputs,
                remaps=[(f"bw/{original}/", f"bw/{namespace}/")],
                allow_actuation=allow_actuation,
                lockstep=lockstep,
                delay_s=1.0,
                start_s=start_s,
                end_s=end_s,
            )
            player = Player(str(log), options, robot=namespace, progress=progress, keyboard=False)
            if lockstep:
                player.playback = TickOrdered(log, options)
            try:
                player.run()
            finally:
                player.close()
            time.sleep(settle_s)
        finally:
            codes = [_stop(p, 10) for p in procs]
            rec_code = _stop(recorder, 30)
    if rec_code != 0:
        raise RuntimeError(f"counterfactual: the recorder failed (exit {rec_code}); see {module_log}")
    report = compare(log, output, include=compare_topics)
    report.update(
        {
            "namespace": namespace,
            "inputs": inputs,
            "modules": modules,
            "module_exit_codes": codes,
            "module_log": str(module_log),
            "replayed": player.published,
        }
    )
    return report
