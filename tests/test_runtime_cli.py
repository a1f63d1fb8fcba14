"""`bushwhack echo|hz|nodes|param|topic|node` against real nodes over Zenoh on loopback, in-process."""

from __future__ import annotations

import pytest

from stack.cli import main
from stack.runtime.demo_nodes import Talker
from tests.conftest import Spinning


def test_echo_typo_names_what_it_waited_for_and_what_it_heard_and_fails(robot, capsys):
    with Spinning(Talker(robot=robot, overrides={"rate_hz": 50.0})):
        rc = main(["echo", "control/wheel_cm", "--robot", robot, "--timeout", "2"])
    err = capsys.readouterr().err
    assert rc == 1
    assert f"bw/{robot}/control/wheel_cm" in err  # what it waited for
    assert "heard in namespace" in err and "control/wheel_cmd" in err  # what it did see
    assert "did you mean control/wheel_cmd?" in err
    assert len(err.strip().splitlines()) == 1


def test_echo_in_an_empty_namespace_says_so(robot, capsys):
    assert main(["echo", "control/wheel_cmd", "--robot", robot, "--timeout", "0.5"]) == 1
    assert "nothing heard in namespace" in capsys.readouterr().err


@pytest.mark.parametrize("form", ["/{robot}/control/wheel_cmd", "/control/wheel_cmd", "bw/{robot}/control/wheel_cmd"])
def test_echo_accepts_ros_style_and_full_names(robot, capsys, form):
    with Spinning(Talker(robot=robot, overrides={"rate_hz": 50.0})):
        rc = main(["echo", form.format(robot=robot), "--robot", robot, "-n", "1", "--timeout", "20", "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    assert f'"key": "bw/{robot}/control/wheel_cmd"' in out.out


def test_echo_refuses_a_bad_key_in_one_line(robot, capsys):
    assert main(["echo", "control//wheel_cmd", "--robot", robot, "--timeout", "1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("bushwhack echo: 'control//wheel_cmd' is not a valid topic") and len(err.splitlines()) == 1


def test_ros_style_aliases_run_the_command(robot, capsys):
    with Spinning(Talker("talker", robot=robot, overrides={"rate_hz": 50.0})):
        assert main(["topic", "list", "--robot", robot, "--duration", "1.5"]) == 0
        assert "control/wheel_cmd" in capsys.readouterr().out
        assert main(["node", "list", "--robot", robot]) == 0
        assert "talker" in capsys.readouterr().out


def test_unknown_command_suggests_the_nearest(capsys):
    assert main(["tpoics"]) == 2
    assert "did you mean 'topics'" in capsys.readouterr().err
    assert main(["topic", "lst"]) == 2
    assert "known: echo, hz, list" in capsys.readouterr().err


def test_version(capsys):
    assert main(["--version"]) == 0
    assert capsys.readouterr().out.strip().startswith("bushwhack 0.")


def test_shell_completion_completes_commands_and_options(tmp_path):
    import os
    import subprocess
    import sys

    out = tmp_path / "completions"
    line = "bushwhack ec"
    env = {**os.environ, "_ARGCOMPLETE": "1", "COMP_LINE": line, "COMP_POINT": str(len(line))}
    env |= {"_ARGCOMPLETE_STDOUT_FILENAME": str(out), "_ARGCOMPLETE_IFS": "\n"}
    subprocess.run([sys.executable, "-c", "from stack.cli import main; main()"], env=env, check=True, timeout=120)
    assert out.read_text().split() == ["echo"]
    line = "bushwhack param dump --ro"
    env |= {"COMP_LINE": line, "COMP_POINT": str(len(line))}
    subprocess.run([sys.executable, "-c", "from stack.cli import main; main()"], env=env, check=True, timeout=120)
    assert out.read_text().split() == ["--robot"]


def test_nodes_says_alive_as_status_does(robot, capsys):
    with Spinning(Talker("talker", robot=robot)):
        assert main(["nodes", "--robot", robot]) == 0
    out = capsys.readouterr().out
    row = next(line for line in out.splitlines() if line.startswith("talker"))
    assert " alive " in row and "running" not in out


def test_param_dump_is_a_parameter_file(robot, capsys):
    import yaml

    with Spinning(Talker("talker", robot=robot, overrides={"rate_hz": 20.0})):
        assert main(["param", "dump", "talker", "--robot", robot]) == 0
    dumped = yaml.safe_load(capsys.readouterr().out)
    assert dumped["rate_hz"] == 20.0


def test_param_get_on_a_typo_lists_the_live_nodes(robot, capsys):
    with Spinning(Talker("talker", robot=robot)):
        assert main(["param", "get", "talkr", "rate_hz", "--robot", robot]) == 1
    err = capsys.readouterr().err
    assert f"alive in namespace '{robot}': talker" in err and "did you mean 'talker'?" in err


def test_hz_measures_the_rate_from_stamps(robot, capsys):
    import json

    with Spinning(Talker(robot=robot, overrides={"rate_hz": 50.0})):
        assert main(["hz", "control/wheel_cmd", "--robot", robot, "--duration", "2", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["messages"] >= 10 and r["stamps"]["rate_hz"] == pytest.approx(50.0, rel=0.2)


def test_hz_on_a_typo_fails_naming_the_topics_heard(robot, capsys):
    with Spinning(Talker(robot=robot, overrides={"rate_hz": 50.0})):
        assert main(["hz", "control/wheel", "--robot", robot, "--duration", "1"]) == 1
    assert "control/wheel_cmd" in capsys.readouterr().err
