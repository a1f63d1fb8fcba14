"""`bushwhack launch --check` finds what would stop a module at start, with the override that fixes it."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from stack.speedmap.model import SpeedModel

REPO = Path(__file__).resolve().parents[1]


def check(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", "launch", *args, "--check"],
        capture_output=True,
        text=True,
        cwd=REPO,
        timeout=300,
    )


def test_stack_without_a_model_fails_the_check_naming_the_launch_override():
    run = check(str(REPO / "launch/stack.yaml"))
    assert run.returncode == 2, run.stdout
    assert "modules[speedmap]: no model file given: in a launch --set speedmap.model_path=logs/model.pt" in run.stderr
    assert "map.model_path" not in run.stderr.replace("speedmap.model_path", "") and "nothing was started" in run.stderr


def test_stack_with_a_missing_model_file_and_then_a_real_one(tmp_path):
    missing = check(str(REPO / "launch/stack.yaml"), "--set", f"speedmap.model_path={tmp_path / 'none.pt'}")
    assert missing.returncode == 2 and f"{tmp_path / 'none.pt'}: no such file" in missing.stderr
    model = tmp_path / "m.pt"
    SpeedModel(["dirt", "vegetation"], seed=0).save(model)
    ok = check(str(REPO / "launch/stack.yaml"), "--set", f"speedmap.model_path={model}")
    assert ok.returncode == 0, ok.stderr
    assert "speedmap" in ok.stdout
