"""One running instance of a module: its OS process (own process group) and its captured output."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import IO

from stack.launcher.spec import ModuleSpec

LineSink = Callable[[str, str], None]  # (module id, line)

# Linux: the module gets SIGTERM if the launcher dies (even by SIGKILL), so no orphan outlives it.
# Done by a tiny exec wrapper rather than preexec_fn, which is unsafe in a process with threads; exec
# keeps the pid, so the launcher still sees the module's own pid.
_DIE_WITH_PARENT = (
    "import ctypes, os, signal, sys\n"
    "ctypes.CDLL(None).prctl(1, signal.SIGTERM)\n"  # PR_SET_PDEATHSIG
    "if os.getppid() != int(sys.argv[1]): sys.exit(70)\n"  # the launcher died meanwhile
    "os.execvp(sys.argv[2], sys.argv[2:])"
)


def _with_parent_watch(argv: list[str]) -> list[str]:
    if not sys.platform.startswith("linux"):
        return argv
    return [sys.executable, "-S", "-c", _DIE_WITH_PARENT, str(os.getpid()), *argv]


class Instance:
    """A module's process. It leads its own process group, so signals reach everything it forks."""

    def __init__(
        self, spec: ModuleSpec, env: dict[str, str], number: int, sink: LineSink, log: IO[str], log_lock: threading.Lock
    ):
        self.spec, self.number = spec, number
        self.argv = spec.argv()
        self._sink, self._log, self._log_lock = sink, log, log_lock
        self.tail: deque[str] = deque(maxlen=20)
        self._write_log(f"===== {time.strftime('%Y-%m-%d %H:%M:%S')} instance {number}: {' '.join(self.argv)}")
        self.proc = subprocess.Popen(
            _with_parent_watch(self.argv),
            env=env,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            start_new_session=True,
        )
        self.pid = self.proc.pid
        self.started = time.monotonic()
        self.alive_at: float | None = None
        self.acked_tick = False  # lockstep: its status showed at least one tick acknowledgement
        self.last_status = None
        self.heard_at: float | None = None  # monotonic time of its last status (progress: see on_hang)
        self.reaped = False
        self.fail_reason = ""  # set when the launcher kills it for a reason (alive timeout)
        self.term_sent: float | None = None
        self.kill_sent = False
        self._readers = [
            threading.Thread(target=self._pump, args=(stream,), daemon=True, name=f"out-{spec.id}-{number}")
            for stream in (self.proc.stdout, self.proc.stderr)
        ]
        for reader in self._readers:
            reader.start()

    # ----- output --------------------------------------------------------------------------------
    def _pump(self, stream: IO[bytes]) -> None:
        for raw in iter(stream.readline, b""):
            line = raw.decode("utf-8", errors="replace").rstrip("\r\n")
            self.tail.append(line)
            self._write_log(line)
            self._sink(self.spec.id, line)
        stream.close()

    def _write_log(self, line: str) -> None:
        with self._log_lock:
            try:
                self._log.write(line + "\n")
                self._log.flush()
            except ValueError:  # log closed at shutdown
                pass

    def join_output(self, timeout_s: float) -> None:
        deadline = time.monotonic() + timeout_s
        for reader in self._readers:
            reader.join(max(0.0, deadline - time.monotonic()))

    def last_words(self, n: int = 3) -> str:
        """The last non-empty output lines (why it died), joined."""
        lines = [ln.strip() for ln in list(self.tail) if ln.strip()]
        return " | ".join(lines[-n:])

    # ----- process -------------------------------------------------------------------------------
    def poll(self) -> int | None:
        return self.proc.poll()

    @property
    def running(self) -> bool:
        return self.proc.poll() is None

    @property
    def returncode(self) -> int | None:
        return self.proc.returncode

    def owns(self, pid: int) -> bool:
        """True if `pid` is this instance's process or one in its process group (a wrapped command)."""
        if pid == self.pid:
            return True
        try:
            return pid > 0 and os.getpgid(pid) == self.pid
        except OSError:
            return False

    def signal_group(self, sig: int) -> None:
        try:
            os.killpg(self.pid, sig)
        except (ProcessLookupError, PermissionError):
            pass

    def terminate(self) -> None:
        """SIGTERM to the whole group (the node stops after its current handler: between ticks)."""
        if self.term_sent is None:
            self.term_sent = time.monotonic()
        self.signal_group(signal.SIGTERM)

    def kill(self) -> None:
        self.kill_sent = True
        self.signal_group(signal.SIGKILL)

    def reap(self) -> int:
        """After the leader exited: kill what is left of its group, and return the exit code."""
        code = self.proc.wait()
        self.signal_group(signal.SIGKILL)
        self.reaped = True
        return code

    def stop(self, grace_s: float) -> int:
        """SIGTERM, wait up to grace_s, then SIGKILL; returns the exit code."""
        if self.running:
            self.terminate()
            try:
                self.proc.wait(max(0.0, grace_s))
            except subprocess.TimeoutExpired:
                self.kill()
                try:
                    self.proc.wait(2.0)
                except subprocess.TimeoutExpired:
                    pass
        return self.reap() if self.proc.returncode is not None else -9
