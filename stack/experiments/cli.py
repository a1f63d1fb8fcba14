"""`bushwhack experiment NAME`: the paper's experiments. Each is a module in stack/experiments with
`add_arguments(parser)` and `run(args) -> int`."""

from __future__ import annotations

import argparse

from stack.experiments.dispatch import add_module_commands

EXPERIMENTS = {
    "gridworld": ("stack.experiments.gridworld", "grid world: best-first search over speed PMFs, beta sweep"),
    "nav": ("stack.experiments.nav", "navigation benchmark in the simulator: success rate and speed per beta"),
    "patrol": ("stack.experiments.patrol", "long patrol: goals reached and position error with and without fixes"),
    "drift": ("stack.experiments.drift", "state estimator vs wheel odometry on scripted drives: drift, stalls"),
}


def add_experiment(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="paper experiments")
    add_module_commands(p, "experiment", EXPERIMENTS, "experiment")
