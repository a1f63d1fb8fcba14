"""A subcommand whose sub-subcommands are modules with `add_arguments(parser)` and `run(args) -> int`,
imported when the command is built (bench, experiment)."""

from __future__ import annotations

import argparse
import importlib


def add_module_commands(
    parent: argparse.ArgumentParser, dest: str, commands: dict[str, tuple[str, str]], what: str
) -> None:
    """commands: name → (module, help). A module that is missing gives a clear message, not a crash."""
    names = parent.add_subparsers(dest=dest, required=True)
    for name, (module_name, help_) in commands.items():
        sub = names.add_parser(name, help=help_, description=help_)
        try:
            module = importlib.import_module(module_name)
        except ModuleNotFoundError as e:
            sub.set_defaults(func=lambda _args, n=name, err=e: _missing(what, n, err))
            continue
        module.add_arguments(sub)
        sub.set_defaults(func=module.run)


def _missing(what: str, name: str, error: Exception) -> int:
    print(f"bushwhack {what} {name}: not available in this build ({error})")
    return 2
