"""The launcher's local control socket: swap requests from this machine's user, never from the network.

The Zenoh `swap` service starts only what the launch file names (stack/launcher/swap.py). An arbitrary
command line may come only from a terminal on the launcher's machine: `bushwhack swap` finds this
socket through the launcher's status and sends the request here. The socket lives in a fresh 0700
folder and is 0600, and the launcher also checks the peer's user id (SO_PEERCRED), so only the user
the launcher runs as (or root) gets in. One JSON object per line each way.
"""

from __future__ import annotations

import json
import os
import queue
import shutil
import socket
import struct
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

MAX_REQUEST = 64 * 1024
REPLY_TIMEOUT_S = 30.0


class LocalControl:
    """Serves `handle(request) -> reply` on a Unix socket; `handle` runs on the launcher's worker
    (through `submit`), so it may touch the launcher's state like any service."""

    def __init__(self, handle: Callable[[dict], dict], submit: Callable[[Callable[[], None]], None]):
        self.handle, self.submit = handle, submit
        self.folder = Path(tempfile.mkdtemp(prefix="bw-launch-"))  # 0700
        self.path = self.folder / "control.sock"
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.sock.bind(str(self.path))
        os.chmod(self.path, 0o600)
        self.sock.listen(4)
        self.thread = threading.Thread(target=self._serve, daemon=True, name="launcher-local-control")
        self.thread.start()

    def _serve(self) -> None:
        while True:
            try:
                conn, _ = self.sock.accept()
            except OSError:
                return  # closed
            with conn:
                try:
                    conn.settimeout(REPLY_TIMEOUT_S)
                    reply = self._answer(conn)
                    conn.sendall(json.dumps(reply, default=str).encode() + b"\n")
                except OSError:
                    continue

    def _answer(self, conn: socket.socket) -> dict:
        uid = struct.unpack("3i", conn.getsockopt(socket.SOL_SOCKET, socket.SO_PEERCRED, struct.calcsize("3i")))[1]
        if uid not in (os.getuid(), 0):
            return {"ok": False, "error": f"user {uid} may not control this launch"}
        data = b""
        while not data.endswith(b"\n") and len(data) <= MAX_REQUEST:
            chunk = conn.recv(4096)
            if not chunk:
                break
            data += chunk
        try:
            request = json.loads(data)
        except ValueError as e:
            return {"ok": False, "error": f"request is not JSON: {e}"}
        if not isinstance(request, dict):
            return {"ok": False, "error": "request must be a JSON object"}
        done: queue.Queue = queue.Queue(1)

        def job() -> None:
            try:
                done.put(self.handle(request))
            except Exception as e:  # a bad request must not take the launcher down
                done.put({"ok": False, "error": f"{type(e).__name__}: {e}"})

        self.submit(job)
        try:
            return done.get(timeout=REPLY_TIMEOUT_S)
        except queue.Empty:
            return {"ok": False, "error": "the launcher did not answer in time"}

    def close(self) -> None:
        try:
            self.sock.close()
        finally:
            shutil.rmtree(self.folder, ignore_errors=True)


def local_call(path: str, request: dict, timeout_s: float = REPLY_TIMEOUT_S) -> dict:
    """Send one request to a launcher's local control socket and return its reply."""
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout_s)
        sock.connect(path)
        sock.sendall(json.dumps(request).encode() + b"\n")
        data = b""
        while not data.endswith(b"\n"):
            chunk = sock.recv(4096)
            if not chunk:
                break
            data += chunk
    return json.loads(data)
