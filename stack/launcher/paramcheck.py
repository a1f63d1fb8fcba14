"""`launch --check`: the `set:` values of each module typed against the module's own parameters.

The module is imported (so this runs for --check only, not on every launch) and its Node class
found: the only Node subclass it defines, or the one its first argument names (`demo_nodes talker`).
Its parameter dataclass is then built from the module's parameter file and the `set:` overrides,
exactly as the node will at start, so a wrong type or range is reported before anything runs,
naming the module id.
"""

from __future__ import annotations

import importlib
import inspect
from typing import TYPE_CHECKING, Any

from stack.config import ConfigError
from stack.launcher.spec import LaunchSpec, ModuleSpec

if TYPE_CHECKING:
    from stack.runtime.node import Node


def node_class(module: ModuleSpec) -> type[Node] | None:
    """The Node subclass a `module:` entry runs, or None when it cannot be told (a `command:`)."""
    if not module.module:
        return None
    from stack.runtime.node import Node  # imports zenoh: only for --check

    mod = importlib.import_module(module.module)
    classes = [
        c
        for _, c in inspect.getmembers(mod, inspect.isclass)
        if issubclass(c, Node) and c is not Node and c.__module__ == mod.__name__
    ]
    if len(classes) == 1:
        return classes[0]
    wanted = module.args[0].lower() if module.args else ""
    return next((c for c in classes if wanted and wanted in (c.__name__.lower(), c.module)), None)


def check_params(spec: LaunchSpec) -> list[str]:
    """One line per module whose parameters would not load: '<file>, modules[<id>].set: <reason>'."""
    from stack.runtime.params import ParamSet

    problems = []
    for module in spec.modules:
        try:
            cls = node_class(module)
        except Exception as e:  # the module fails to import: it would fail at start too
            problems.append(f"{spec.file}, modules[{module.id}]: cannot import {module.module}: {e}")
            continue
        if cls is None:
            continue
        try:
            params: ParamSet[Any] = ParamSet(cls.Params, module.params, dict(module.set), cls.params_section)
        except (ConfigError, ValueError) as e:
            problems.append(f"{spec.file}, modules[{module.id}].set: {e}")
            continue
        problems += [f"{spec.file}, modules[{module.id}]: {p}" for p in cls.start_problems(params.values, module.id)]
    return problems
