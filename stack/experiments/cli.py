"""`bushwhack experiment NAME`: the paper's experiments. Each is a module in stack/experiments with
`add_arguments(parser)` and `run(args) -> int`."""

from __future__ import annotations

import argparse
import importlib

EXPERIMENTS = {
    "gridworld": ("stack.experiments.gridworld", "grid world: best-first search over speed PMFs, beta sweep"),
    "nav": ("stack.experiments.nav", "navigation benchmark in the simulator: success rate and speed per beta"),
}


def add_experiment(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("experiment", help="paper experiments")
    names = p.add_subparsers(dest="experiment", required=True)
    for name, (module_name, help_) in EXPERIMENTS.items():
        ep = names.add_parser(name, help=help_, description=help_)
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError:
            ep.set_defaults(func=lambda a, n=name: _missing(n))
            continue
        module.add_arguments(ep)
        ep.set_defaults(func=module.run)


def _missing(name: str) -> int:
    print(f"bushwhack experiment {name}: not available in this build")
    return 2
