"""A lockstep navigation run (the whole multi-process stack) with one forged clock and forged acks
ends exactly as the clean run does: the forgeries are rejected, counted and logged, nothing waits."""

from __future__ import annotations

import json
import textwrap

import pytest

from stack.experiments.trial import LaunchRun, yaml_value
from stack.speedmap.model import SpeedModel


def _run(tmp_path, name: str, launch_file: str, model, robot: str) -> tuple[dict, list[str]]:
    result = tmp_path / f"{name}.json"
    sets = [
        f"speedmap.model_path={model}",
        "speedmap.beta=0.5",
        f"sim.start={yaml_value([66.0, 8.0, 0.679])}",
        "sim.seed=3",
        f"mission.goals={yaml_value([[74.0, 14.0]])}",
        "mission.timeout=12",
        f"mission.result_file={result}",
    ]
    run = LaunchRun(launch_file, sets, robot, str(tmp_path / f"logs-{name}")).start()
    finished = run.wait_until(result.exists, 400)
    run.stop()
    assert finished, "\n".join(run.lines[-20:])
    return json.loads(result.read_text()), run.lines


@pytest.mark.slow
def test_forged_clock_and_acks_leave_a_lockstep_run_unchanged(tmp_path, robot):
    model = tmp_path / "model.pt"
    SpeedModel(["dirt", "vegetation"], seed=1).save(model)
    forged_launch = tmp_path / "nav_forged.yaml"
    forged_launch.write_text(
        textwrap.dedent("""\
        include: nav_bench.yaml
        modules:
          - id: forger
            module: tests.forger_node
            depends_on: [sim]
            set: {after_ticks: 30}
        """)
    )
    clean, _ = _run(tmp_path, "clean", "nav_bench.yaml", model, robot)
    forged, lines = _run(tmp_path, "forged", str(forged_launch), model, robot + "f")
    assert any("forged a clock" in line for line in lines), "\n".join(lines[-30:])
    text = "\n".join(lines)
    assert "rejected message on" in text and "sim/clock" in text  # rejected and logged by the nodes
    assert "lockstep: rejected ack" in text  # the ack named control, on forger/ack
    assert forged["results"] == clean["results"] and forged["final_position"] == clean["final_position"]
    assert forged["state"] == clean["state"]
