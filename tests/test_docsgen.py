"""The generated reference pages of the docs site are current (`python -m stack.docsgen` rewrites them)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REFERENCE = Path(__file__).resolve().parents[1] / "docs" / "reference"


def test_generated_reference_pages_are_current():
    run = subprocess.run(
        [sys.executable, "-m", "stack.docsgen", "--check"], capture_output=True, text=True, timeout=300
    )
    assert run.returncode == 0, run.stderr


def test_reference_pages_carry_the_commands_parameters_and_topics():
    cli = (REFERENCE / "cli.md").read_text()
    assert "## hz" in cli and "### log export" in cli and "`--no-compress`" in cli
    params = (REFERENCE / "parameters.md").read_text()
    assert "## speedmap" in params and "| `beta` | float | must be in [0, 1]" in params
    topics = (REFERENCE / "topics.md").read_text()
    assert "| `control/wheel_cmd` | `bushwhack.WheelCommand` |" in topics and "actuator" in topics
