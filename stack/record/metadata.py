"""The "bushwhack" metadata record: what produced a log (launch file, configs, seeds, git revision).

The launcher passes them through the recorder's parameters or the environment:
BW_LAUNCH_FILE (path), BW_CONFIGS (JSON: {module: effective config}), BW_SEEDS (JSON: {name: seed}),
BW_CLASS_NAMES (JSON list or comma-separated).
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from typing import Any

from stack.config import REPO_ROOT

METADATA_NAME = "bushwhack"


def git_revision() -> dict[str, str]:
    """HEAD of the project's checkout and whether the tree has local changes ('' when unknown)."""

    def git(*args: str) -> str:
        try:
            out = subprocess.run(["git", "-C", str(REPO_ROOT), *args], capture_output=True, text=True, timeout=3)
        except (OSError, subprocess.SubprocessError):
            return ""
        return out.stdout.strip() if out.returncode == 0 else ""

    rev = git("rev-parse", "HEAD")
    dirty = git("status", "--porcelain", "--untracked-files=no") if rev else ""
    return {"git_revision": rev, "git_dirty": "true" if dirty else ("false" if rev else "")}


def _env_json(name: str) -> Any:
    text = os.environ.get(name, "").strip()
    if not text:
        return None
    try:
        return json.loads(text)
    except ValueError:
        return [s.strip() for s in text.split(",") if s.strip()]


def build_metadata(
    robot: str,
    launch_file: str = "",
    configs: dict | None = None,
    seeds: dict | None = None,
    class_names: list | None = None,
    recorder: dict | None = None,
) -> dict[str, str]:
    """String-valued fields (MCAP metadata is str → str); structured values are JSON."""
    configs = configs or _env_json("BW_CONFIGS") or {}
    seeds = seeds or _env_json("BW_SEEDS") or {}
    class_names = class_names or _env_json("BW_CLASS_NAMES") or []
    return {
        "robot": robot,
        "launch_file": launch_file or os.environ.get("BW_LAUNCH_FILE", ""),
        "configs": json.dumps(configs, sort_keys=True, default=str),
        "seeds": json.dumps(seeds, sort_keys=True, default=str),
        "class_names": json.dumps(class_names, default=str),
        **git_revision(),
        "recorder": json.dumps(recorder or {}, sort_keys=True, default=str),
        "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "host": socket.gethostname(),
        "command": " ".join(sys.argv),
    }
