"""Dependencies point one way (docs/concepts/design.md): read by AST from the sources, so a new import that breaks a
rule fails here instead of in review.

- No module imports another package's node (`sim.node`, `stack.<pkg>.node`, `stack.control.mission_node`):
  consumers depend on the message contracts in stack/msgs, not on the producer's node.
- Only stack/runtime imports zenoh.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCES = sorted(p for d in ("stack", "sim") for p in (ROOT / d).rglob("*.py") if not p.name.endswith("_pb2.py"))


def module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(source: str, importer: str) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in `source`; `from pkg import name` also yields
    pkg.name (it may be a submodule) and relative imports are resolved against `importer`."""
    found: list[tuple[int, str]] = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                package = importer.split(".")[: -node.level]
                base = ".".join([*package, base] if base else package)
            found.append((node.lineno, base))
            found += [(node.lineno, f"{base}.{alias.name}") for alias in node.names]
    return found


def is_node_module(name: str) -> bool:
    """A module's node (a process entry point), as opposed to the runtime's Node base class."""
    parts = name.split(".")
    return (
        len(parts) >= 2
        and parts[-1] in ("node", "mission_node")
        and parts[:2] != ["stack", "runtime"]
        and parts[0] in ("stack", "sim")
    )


def package_of(name: str) -> str:
    parts = name.split(".")
    return parts[0] if parts[0] == "sim" else ".".join(parts[:2])


def node_import_violations(source: str, importer: str) -> list[str]:
    return [
        f"{importer}:{line} imports {name}"
        for line, name in imported_modules(source, importer)
        if is_node_module(name) and package_of(name) != package_of(importer)
    ]


def zenoh_import_violations(source: str, importer: str) -> list[str]:
    if importer.startswith("stack.runtime"):
        return []
    return [
        f"{importer}:{line} imports {name}"
        for line, name in imported_modules(source, importer)
        if name == "zenoh" or name.startswith("zenoh.")
    ]


def test_the_checks_see_what_they_must_refuse():
    source = "import zenoh\nfrom stack.speedmap.node import x\nfrom stack.speedmap import node\n"
    assert node_import_violations(source, "stack.control.costs") == [
        "stack.control.costs:2 imports stack.speedmap.node",
        "stack.control.costs:3 imports stack.speedmap.node",
    ]
    assert node_import_violations(source, "stack.speedmap.cli") == []  # its own package's node
    assert node_import_violations("from ..node import y\n", "stack.control.sub.thing") == []  # same package
    assert node_import_violations("from ..control.node import y\n", "stack.record.cli") == [
        "stack.record.cli:1 imports stack.control.node"
    ]
    assert node_import_violations("from stack.runtime.node import Node\n", "stack.record.player") == []
    assert zenoh_import_violations(source, "stack.control.node") == ["stack.control.node:1 imports zenoh"]
    assert zenoh_import_violations(source, "stack.runtime.session") == []


def test_no_module_imports_another_packages_node():
    assert len(SOURCES) > 50
    violations = [v for p in SOURCES for v in node_import_violations(p.read_text(), module_name(p))]
    assert violations == []


def test_only_the_runtime_imports_zenoh():
    violations = [v for p in SOURCES for v in zenoh_import_violations(p.read_text(), module_name(p))]
    assert violations == []


def test_tests_share_helpers_through_fakes_not_through_each_other():
    tests_dir = ROOT / "tests"
    found = set()
    for path in sorted(tests_dir.glob("*.py")):
        importer = module_name(path)
        for _, name in imported_modules(path.read_text(), importer):
            if name.startswith("tests.test_") and name.count(".") == 1:
                found.add((importer, name))
    assert found == set()
