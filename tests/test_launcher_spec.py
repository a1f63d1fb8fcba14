"""Launch files: parsing, includes/overlays and located errors (pure, no processes)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from stack.config import ConfigError
from stack.launcher.spec import LAUNCH_DIR, any_port, load_launch, swap_target


def write(tmp_path: Path, name: str, text: str) -> Path:
    path = tmp_path / name
    path.write_text(text)
    return path


def error_of(path: Path, **kwargs) -> ConfigError:
    with pytest.raises(ConfigError) as info:
        load_launch(path, **kwargs)
    return info.value


GOOD = """\
robot: r1
modules:
  - id: talker
    module: stack.runtime.demo_nodes
    args: [talker]
    set: {rate_hz: 50, left: "2"}
    env: {FOO: 1}
  - id: listener
    module: stack.runtime.demo_nodes
    args: [listener]
    depends_on: [talker]
    restart: never
    required: false
"""


def test_shipped_demo_launch_files_validate():
    demo = load_launch("demo.yaml")
    assert [m.id for m in demo.modules] == ["talker", "listener"]
    fast = load_launch(LAUNCH_DIR / "demo_fast.yaml")
    assert fast.module("talker").set == {"rate_hz": 100, "left": 0.5}
    assert fast.module("listener2").restart == "always" and fast.module("listener").depends_on == ["talker"]


def test_stack_launch_file_is_well_formed_even_before_its_modules_exist():
    stack = load_launch("stack.yaml", check_modules=False)
    assert stack.time == "lockstep"
    ids = [m.id for m in stack.modules]
    assert ids.index("sim") < ids.index("mapping") < ids.index("speedmap") < ids.index("control") < ids.index("mission")
    assert stack.module("control").after == ["speedmap", "estimation"] and stack.module("control").lockstep
    assert stack.module("mapping").after == ["estimation"] and stack.module("estimation").lockstep
    assert all(Path(m.params).is_file() for m in stack.modules if m.params)
    realtime = load_launch("stack_realtime.yaml", check_modules=False)
    assert realtime.time == "realtime" and "recorder" not in [m.id for m in realtime.modules]


def test_module_command_line_and_environment(tmp_path):
    spec = load_launch(write(tmp_path, "a.yaml", GOOD), ["listener.verbose=true"])
    talker = spec.module("talker")
    assert talker.argv() == [
        sys.executable,
        "-m",
        "stack.runtime.demo_nodes",
        "talker",
        "--name",
        "talker",
        "--set",
        "rate_hz=50",
        "--set",
        'left="2"',
    ]
    assert spec.module("listener").argv()[-2:] == ["--set", "verbose=true"]
    env = spec.child_env(talker)
    assert env["BW_NODE"] == "talker" and env["BW_ROBOT"] == "r1" and env["BW_LOCKSTEP"] == "0"
    assert env["FOO"] == "1" and "BW_TIME" not in env


def test_lockstep_endpoints_and_restart_delay(tmp_path):
    path = write(
        tmp_path,
        "l.yaml",
        """\
time: lockstep
zenoh_endpoints: {hub: tcp/127.0.0.1:7500, listen: [tcp/10.0.0.5:7450], connect: [tcp/10.0.0.6:7450]}
modules:
  - {id: clock, module: stack.launcher.testing_nodes, args: [ticker]}
  - {id: a, module: stack.launcher.testing_nodes, lockstep: true, depends_on: [clock]}
  - {id: b, module: stack.launcher.testing_nodes, lockstep: true, after: [a], restart_delay_s: 0.5,
     restart_max_delay_s: 3}
""",
    )
    spec = load_launch(path)
    b = spec.module("b")
    env = spec.child_env(b)
    assert env["BW_TIME"] == "sim" and env["BW_LOCKSTEP"] == "1" and env["BW_AFTER"] == "a"
    assert env["BW_ZENOH_HUB"] == "tcp/127.0.0.1:7500" and env["BW_ZENOH_LISTEN"] == "tcp/10.0.0.5:0"
    assert env["BW_ZENOH_CONNECT"].endswith("tcp/10.0.0.6:7450")
    assert [b.delay_for(n) for n in (1, 2, 3, 4)] == [0.5, 1.0, 2.0, 3.0]
    assert any_port("tcp/[::1]:7447") == "tcp/[::1]:0"


def test_include_overrides_one_module_by_id_and_removes_another(tmp_path):
    write(tmp_path, "base.yaml", GOOD)
    variant = write(
        tmp_path,
        "variant.yaml",
        """\
include: base.yaml
robot: r2
remove: [listener]
modules:
  - id: talker
    command: [python, -c, "print(1)"]
  - id: extra
    module: stack.runtime.demo_nodes
    args: [listener]
""",
    )
    spec = load_launch(variant)
    assert spec.robot == "r2" and [m.id for m in spec.modules] == ["talker", "extra"]
    talker = spec.module("talker")
    assert talker.module is None and talker.command == [sys.executable, "-c", "print(1)"] and talker.args == []
    assert talker.set == {"rate_hz": 50, "left": "2"}  # the rest of the base entry is kept


def test_error_in_an_overriding_file_names_that_file_and_line(tmp_path):
    write(tmp_path, "base.yaml", GOOD)
    variant = write(tmp_path, "variant.yaml", "include: base.yaml\nmodules:\n  - id: talker\n    restart: sometimes\n")
    e = error_of(variant)
    assert e.file == str(variant) and e.line == 4 and "restart" in e.reason and "on-failure" in e.reason


@pytest.mark.parametrize(
    "text, line, words",
    [
        (
            "modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n    restrat: always\n",
            4,
            ["unknown key 'restrat'", "restart"],
        ),
        (
            "robot: r\nmodules:\n  - id: a\n    module: stack.nope.missing\n",
            4,
            ["module 'stack.nope.missing' not found"],
        ),
        (
            "modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n    params: nowhere/none.yaml\n",
            4,
            ["parameter file 'nowhere/none.yaml' not found"],
        ),
        ("modules:\n  - id: a\n    module: [oops\n", 4, ["invalid YAML"]),
        (
            "modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n    depends_on: [ghost]\n",
            4,
            ["no module 'ghost'"],
        ),
        (
            "modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n"
            "  - id: a\n    module: stack.runtime.demo_nodes\n",
            4,
            ["duplicate module id 'a'"],
        ),
        ("modules:\n  - id: a\n    command: [no-such-program-xyz]\n", 3, ["command 'no-such-program-xyz' not found"]),
        (
            "modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n    required: maybe\n",
            4,
            ["expected true/false"],
        ),
        (
            "modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n    depends_on: [b]\n"
            "  - id: b\n    module: stack.runtime.demo_nodes\n    depends_on: [a]\n",
            2,
            ["dependency cycle"],
        ),
        (
            "modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n"
            "  - id: b\n    module: stack.runtime.demo_nodes\n    lockstep: true\n    after: [a]\n",
            7,
            ["'a' does not take part in lockstep"],
        ),
        ("time: sometimes\nmodules: []\n", 1, ["time: must be one of ['realtime', 'lockstep'], got 'sometimes'"]),
        ("zenoh_endpoints:\n  listen: [tcp/127.0.0.1:7000]\n  conect: []\nmodules: []\n", 3, ["unknown key 'conect'"]),
        ("modules:\n  - id: a\n    module: stack.runtime.demo_nodes\n    command: [ls]\n", 2, ["exactly one of"]),
        ("robot: r\nrobot: s\n", 2, ["duplicate key 'robot'"]),
    ],
)
def test_bad_launch_files_fail_with_file_line_and_reason(tmp_path, text, line, words):
    path = write(tmp_path, "bad.yaml", text)
    e = error_of(path)
    assert e.file is not None and Path(e.file).name == "bad.yaml", e
    assert e.line == line, e
    for word in words:
        assert word in str(e), e
    assert f"bad.yaml:{line}" in str(e)


def test_bad_override_and_missing_include(tmp_path):
    path = write(tmp_path, "a.yaml", GOOD)
    assert "no module 'nobody'" in str(error_of(path, overrides=["nobody.rate_hz=3"]))
    assert "module_id.param=value" in str(error_of(path, overrides=["rate_hz=3"]))
    e = error_of(write(tmp_path, "v.yaml", "robot: x\ninclude: nothere.yaml\n"))
    assert e.line == 2 and "included file 'nothere.yaml' not found" in e.reason
    assert "empty" in str(error_of(write(tmp_path, "empty.yaml", "")))


def test_swap_target_keeps_identity_and_validates(tmp_path):
    spec = load_launch(write(tmp_path, "a.yaml", GOOD))
    old = spec.module("talker")
    new = swap_target(old, {"module": "stack.runtime.demo_nodes", "args": ["talker"], "set": {"left": 3}})
    assert new.id == "talker" and new.env == old.env and new.set == {"rate_hz": 50, "left": 3}
    clean = swap_target(old, {"command": "python -c pass", "clean": True})
    assert clean.command == [sys.executable, "-c", "pass"] and clean.set == {} and clean.module is None
    with pytest.raises(ConfigError, match="not found"):
        swap_target(old, {"module": "stack.nope"})


@pytest.mark.parametrize("path", sorted(LAUNCH_DIR.glob("*.yaml")), ids=lambda p: p.name)
def test_every_shipped_launch_file_validates(path):
    try:
        spec = load_launch(path)
    except ConfigError as e:
        if "python cannot import it" in str(e):
            pytest.skip(f"module not built yet: {e}")
        raise
    assert spec.modules
