"""No code in stack/ or sim/ reaches into another module's private state.

An AST walk: `x._name` (any object, `self` included) is allowed only where `_name` is defined in
the same module (assigned, a def, a class attribute, a slot, an import alias). So a class may use
its own privates and those of its module's helpers, but a subclass may not use its base's privates
(`self._warn` in a module node), nor one object another's (`node._wakeups`). The exceptions below are
explicit, with the reason; a new one needs a reason too.
"""

from __future__ import annotations

import ast
import functools
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SCANNED = ("stack", "sim")

# (file relative to the repository, expression as written) → why it is allowed
EXCEPTIONS: dict[tuple[str, str], str] = {
    ("*", "os._exit"): "the documented way to end a process without joining zenoh's non-daemon threads",
    ("*", "argparse._SubParsersAction"): "argparse's subparsers type has no public name (annotations only)",
    (
        "stack/experiments/bench_mppi.py",
        "solver._compute_rollout_costs",
    ): "the benchmark scores pytorch_mppi's own rollouts with its private cost function, the only "
    "way to compare the two controllers on one cost",
    (
        "stack/experiments/gridworld.py",
        "parser._option_string_actions",
    ): "argparse has no public query for an option already added (the CLI may add --json globally)",
    ("stack/experiments/bench_speedmap.py", "parser._option_string_actions"): "as for gridworld.py",
    ("stack/experiments/bench_mapping.py", "parser._option_string_actions"): "as for gridworld.py",
    ("stack/speedmap/cli.py", "parser._option_string_actions"): "as for gridworld.py",
    ("stack/docsgen.py", "parser._actions"): "argparse has no public walk of a parser's arguments (the CLI reference)",
}


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def privates(tree: ast.AST) -> tuple[set[str], list[ast.Attribute]]:
    """(every private name the module defines itself, every private attribute it reads or writes)."""
    names: set[str] = set()
    used: list[ast.Attribute] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Attribute):
            if _private(node.attr):
                used.append(node)
                if isinstance(node.ctx, ast.Store):
                    names.add(node.attr)
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            names.add(node.name)
        elif isinstance(node, ast.Name) and isinstance(node.ctx, ast.Store):
            names.add(node.id)
        elif isinstance(node, ast.alias):
            names.add(node.asname or node.name.split(".")[-1])
        elif isinstance(node, ast.Assign) and any(
            isinstance(t, ast.Name) and t.id == "__slots__" for t in node.targets
        ):
            names |= {c.value for c in ast.walk(node.value) if isinstance(c, ast.Constant) and isinstance(c.value, str)}
    return {n for n in names if _private(n)}, used


@functools.cache
def parsed(path: Path) -> ast.AST:
    return ast.parse(path.read_text(), filename=str(path))


def violations(path: Path, root: Path = ROOT) -> list[str]:
    """`file:line: expr` for each access to a private attribute the module does not define."""
    rel = path.relative_to(root).as_posix()
    own, used = privates(parsed(path))
    found = []
    for node in used:
        if node.attr not in own:
            expr = ast.unparse(node)
            if (rel, expr) not in EXCEPTIONS and ("*", expr) not in EXCEPTIONS:
                found.append(f"{rel}:{node.lineno}: {expr}")
    return found


def scanned_files() -> list[Path]:
    return sorted(p for d in SCANNED for p in (ROOT / d).rglob("*.py") if not p.name.endswith("_pb2.py"))


def test_no_access_to_another_modules_private_attributes():
    found = [v for p in scanned_files() for v in violations(p)]
    assert found == [], "private attributes used outside the module that defines them:\n" + "\n".join(found)


def test_every_exception_still_matches_code():
    """An exception that no longer matches anything is stale: remove it."""
    seen = set()
    attrs = {expr.rsplit(".", 1)[-1] for _, expr in EXCEPTIONS}
    for p in scanned_files():
        rel = p.relative_to(ROOT).as_posix()
        for node in privates(parsed(p))[1]:
            if node.attr in attrs:
                seen |= {(rel, ast.unparse(node)), ("*", ast.unparse(node))}
    assert sorted(set(EXCEPTIONS) - seen) == []


def test_the_check_flags_a_base_class_private_and_another_objects(tmp_path):
    pkg = tmp_path / "stack"
    pkg.mkdir()
    (pkg / "base.py").write_text("class Base:\n    def __init__(self):\n        self._warn = print\n")
    (pkg / "child.py").write_text(
        "from stack.base import Base\n\n"
        "class Child(Base):\n"
        "    __slots__ = ('_slot',)\n\n"
        "    def f(self, other):\n"
        "        self._own = 1\n"
        "        self._warn('x')\n"  # the base's private: flagged
        "        other._queue.put(1)\n"  # another object's: flagged
        "        return self._own, other._own, self._slot, self.__class__\n"
    )  # defined here: fine
    found = [v for p in sorted(pkg.glob("*.py")) for v in violations(p, tmp_path)]
    assert found == ["stack/child.py:8: self._warn", "stack/child.py:9: other._queue"]
