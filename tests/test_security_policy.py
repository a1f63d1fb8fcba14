"""Keystore, policy generation, check and compilation (no Zenoh): files, permissions, exact grants, messages."""

from __future__ import annotations

import json
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from stack.launcher.spec import load_launch
from stack.launcher.swap import check_request
from stack.runtime.session import ZenohSettings, exposed_endpoints
from stack.security import certs, keystore
from stack.security import policy as pol
from stack.security.layout import Keystore

REPO = Path(__file__).resolve().parent.parent
NAV = REPO / "launch/nav.yaml"


def mode_of(path: Path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def bushwhack(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "stack.cli", *args], capture_output=True, text=True, cwd=cwd, timeout=60
    )


@pytest.fixture(scope="module")
def nav_modules() -> list[pol.Module]:
    return pol.modules_of_launch(load_launch(NAV))


def test_init_writes_private_keys_signed_certificates_and_a_policy_that_checks(tmp_path, nav_modules):
    ks = keystore.init(tmp_path / "keys", nav_modules)
    names = ks.manifest()["identities"]
    assert sorted(names) == [
        "control",
        "estimation",
        "launcher",
        "mapping",
        "mission",
        "operator",
        "recorder",
        "sim",
        "speedmap",
    ]
    assert mode_of(ks.root) == 0o700 and mode_of(ks.ca_key) == 0o600 and mode_of(ks.ca_key.parent) == 0o700
    for name in names:
        assert mode_of(ks.key(name)) == 0o600 and mode_of(ks.identity_dir(name)) == 0o700
        assert certs.common_name(ks.cert(name)) == name and certs.signed_by(ks.cert(name), ks.ca_cert)
    policy, problems = keystore.check(ks, nav_modules)
    assert problems == []
    grants = policy.identities
    assert [n for n, g in grants.items() if "control/wheel_cmd" in g.publish] == ["control"]
    assert [n for n, g in grants.items() if "*/@param/set" in g.call] == ["operator"]
    assert [n for n, g in grants.items() if "*/@srv/*" in g.call] == ["operator"]
    assert grants["mapping"].publish == [
        "mapping/semantic_map",
        "mapping/semantic_info",
        "mapping/map_quality",
        "mapping/status",
        "mapping/log",
        "mapping/param_event",
        "mapping/node_event",
        "mapping/ack",
    ]
    assert grants["speedmap"].subscribe == [
        "mapping/semantic_map",
        "estimation/state",
        "control/wheel_cmd",
        "sim/clock",
        "mapping/ack",
        "estimation/ack",
    ]
    assert grants["control"].subscribe == [
        "sim/odom",
        "estimation/pose",
        "estimation/state",
        "speedmap/speed_map",
        "mission/goal",
        "sim/clock",
        "speedmap/ack",
        "estimation/ack",
        "mission/ack",
    ]
    assert grants["estimation"].subscribe == ["sim/imu", "sim/wheels", "sim/odom", "sim/gnss", "sim/clock"]
    assert grants["recorder"].subscribe == ["**"] and grants["sim"].serve == [
        "sim/@param",
        "sim/@param/set",
        "sim/@srv/*",
    ]
    acl = json.loads(ks.compiled_path.read_text())
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    assert {"id": "id-mapping", "cert_common_names": ["mapping"]} in acl["subjects"]
    rule = next(r for r in acl["rules"] if r["id"] == "control-publish")
    assert rule["flows"] == ["ingress"] and "bw/*/control/wheel_cmd" in rule["key_exprs"]
    others = [r for r in acl["rules"] if r["id"].endswith("-publish") and r["id"] != "control-publish"]
    assert others and not any("wheel_cmd" in k for r in others for k in r["key_exprs"])
    with pytest.raises(keystore.KeystoreError, match="already exists"):
        keystore.init(ks.root, nav_modules)


def test_check_names_each_violation_and_the_cli_exits_1(tmp_path, nav_modules):
    ks = keystore.init(tmp_path / "keys", nav_modules)
    doc = yaml.safe_load(ks.policy_path.read_text())
    doc["identities"]["mapping"]["publish"].append("control/wheel_cmd")
    doc["identities"]["mapping"]["call"].append("*/@param/set")
    doc["identities"]["mapping"]["call"].append("launcher/@srv/swap")
    doc["identities"]["sim"]["publish"] += ["mapping/semantic_map", "sim/nope"]
    doc["identities"]["sim"]["serve"].append("control/@srv/*")
    del doc["identities"]["speedmap"]
    ks.policy_path.write_text(yaml.safe_dump(doc))
    ks.key("control").chmod(0o644)
    _, problems = keystore.check(ks, nav_modules)
    assert problems == [
        "identities.mapping.publish: 'control/wheel_cmd' is an actuator: only the controller (or the player with "
        "allow_actuation) may publish it",
        "identities.mapping.call: '*/@param/set': setting parameters is for the operator only",
        "identities.mapping.call: 'launcher/@srv/swap': services other than status/result are for the operator only",
        "identities.sim.publish: 'mapping/semantic_map' belongs to the 'mapping' module (catalog), not to role 'sim'",
        "identities.sim.publish: 'sim/nope' is not in the catalog (stack/msgs/catalog.py)",
        "identities.sim.serve: 'control/@srv/*': an identity answers only its own services (sim/...)",
        "identities: launch module 'speedmap' has no identity in the policy",
        f"identities.control: {ks.key('control')}: readable by others (mode 644; chmod 600 it)",
    ]
    before = ks.compiled_path.read_text()
    run = bushwhack("security", "check", str(ks.root), "--launch", str(NAV))
    assert run.returncode == 1 and f"{ks.policy_path}: identities.mapping.publish: 'control/wheel_cmd'" in run.stderr
    assert ks.compiled_path.read_text() == before  # a failing policy is never compiled
    launch = bushwhack("launch", str(NAV), "--security", str(ks.root), "--check")
    assert launch.returncode == 2 and "nothing was started" in launch.stderr and "actuator" in launch.stderr


def test_check_judges_effective_grants_wildcards_expanded_and_roles_against_the_launch(tmp_path, nav_modules):
    """The issue's two policies that passed: a wildcard reaching every node's parameter setter, and an
    identity claiming the controller's role to publish its actuator topic."""
    ks = keystore.init(tmp_path / "keys", nav_modules)
    doc = yaml.safe_load(ks.policy_path.read_text())
    doc["identities"]["mapping"]["call"] += ["*/@param/*", "**/@param/set", "*/@srv/*", "launcher/@srv/**"]
    doc["identities"]["mapping"]["call"] += ["**", "*/@param", "*/@srv/status"]  # none reaches a setter or service
    doc["identities"]["speedmap"]["role"] = "control"
    doc["identities"]["speedmap"]["publish"] = ["control/wheel_cmd"]
    ks.policy_path.write_text(yaml.safe_dump(doc))
    _, problems = keystore.check(ks, nav_modules)
    assert problems == [
        "identities.mapping.call: '*/@param/*': setting parameters is for the operator only",
        "identities.mapping.call: '**/@param/set': setting parameters is for the operator only",
        "identities.mapping.call: '*/@srv/*': services other than status/result are for the operator only",
        "identities.mapping.call: 'launcher/@srv/**': services other than status/result are for the operator only",
        "identities.speedmap.role: 'control', but the launch's module 'speedmap' plays 'speedmap'",
    ]
    _, without_launch = keystore.check(ks)
    assert "identities.speedmap.role: 'control' for the identity of the 'speedmap' module" in without_launch


def test_key_expressions_intersect_as_zenoh_matches_them():
    cases = {
        ("*/@param/*", "*/@param/set"): True,
        ("**/@param/set", "*/@param/set"): True,
        ("**", "*/@param/set"): False,  # a wildcard never matches a verbatim chunk ('@...')
        ("*/*/*", "*/@param/set"): False,
        ("sim/@param", "*/@param/set"): False,
        ("a/**", "a"): True,
        ("a/*", "a"): False,
        ("*", "@alive"): False,
        ("**/b/**", "x/y/b"): True,
    }
    assert {pair: pol.intersects(*pair) for pair in cases} == cases
    assert {pair: pol.intersects(*reversed(pair)) for pair in cases} == cases


def test_broken_policy_file_is_one_clear_line(tmp_path, nav_modules):
    ks = keystore.init(tmp_path / "keys", nav_modules)
    ks.policy_path.write_text("version: 1\nmode: mtls\nidentities:\n  sim: {publish: [sim/odom], talk: []}\n")
    run = bushwhack("security", "check", str(ks.root))
    assert run.returncode == 2 and "Traceback" not in run.stderr
    assert run.stderr.strip().splitlines() == [
        f"bushwhack security check: {ks.policy_path}, field 'identities.sim.talk': unknown key (known: "
        "allow_actuation, allow_params, call, liveliness, publish, role, serve, subscribe)"
    ]
    ks.policy_path.write_text("version: 1\nidentities:\n  sim: {publish: ['bw/x y']}\n")
    run = bushwhack("security", "check", str(ks.root))
    assert run.returncode == 2 and "identities.sim.publish[0]" in run.stderr and "is not a topic path" in run.stderr


def test_usrpwd_keystore_has_private_passwords_and_matches_usernames(tmp_path):
    ks = keystore.init(tmp_path / "keys", [pol.Module("sim", "sim"), pol.Module("control", "control")], mode="usrpwd")
    users = dict(line.split(":", 1) for line in ks.users_path.read_text().split())
    assert sorted(users) == ["control", "operator", "sim"] and mode_of(ks.users_path) == 0o600
    for name, password in users.items():
        assert ks.password_path(name).read_text().strip() == password and len(password) >= 24
        assert mode_of(ks.password_path(name)) == 0o600
    assert len(set(users.values())) == 3 and not ks.ca_cert.exists()
    acl = json.loads(ks.compiled_path.read_text())
    assert {"id": "id-sim", "usernames": ["sim"]} in acl["subjects"] and acl["enabled"] is False
    assert keystore.check(ks)[1] == []


def test_cli_init_with_a_launch_file_and_extra_identities(tmp_path):
    run = bushwhack(
        "security",
        "init",
        str(tmp_path / "keys"),
        "--launch",
        str(REPO / "launch/demo.yaml"),
        "--identity",
        "bench",
        "--identity",
        "player",
        "--allow-actuation",
        "--host",
        "robot.local",
    )
    assert run.returncode == 0, run.stderr
    ks = Keystore(tmp_path / "keys")
    assert ks.manifest()["identities"] == ["launcher", "talker", "listener", "bench", "player", "operator"]
    policy, problems = keystore.check(ks)
    assert problems == [] and "control/wheel_cmd" in policy.identities["player"].publish
    assert "sim/odom" in policy.identities["player"].publish and policy.identities["bench"].subscribe == ["**"]
    assert "control/wheel_cmd" in policy.identities["talker"].publish  # the demo talker plays the controller
    assert ks.manifest()["hosts"] == ["robot.local"]
    from cryptography import x509

    san = (
        x509.load_pem_x509_certificate(ks.cert("talker").read_bytes())
        .extensions.get_extension_for_class(x509.SubjectAlternativeName)
        .value
    )
    assert san.get_values_for_type(x509.DNSName) == ["localhost", "robot.local"]
    assert [str(a) for a in san.get_values_for_type(x509.IPAddress)] == ["127.0.0.1", "::1"]
    again = bushwhack("security", "init", str(ks.root))
    assert again.returncode == 2 and "already exists" in again.stderr


def test_swap_requests_are_limited_to_what_the_launch_file_names(tmp_path):
    launch = tmp_path / "l.yaml"
    launch.write_text(
        'swap_allow: [stack.record.player, "python -m http.server 9"]\nmodules:\n'
        "  - {id: talker, module: stack.runtime.demo_nodes, args: [talker]}\n"
    )
    spec = load_launch(launch)
    check_request(
        spec,
        {
            "module_id": "talker",
            "module": "stack.runtime.demo_nodes",
            "args": ["talker"],
            "set": {"left": 2.0},
            "params": "mapping.yaml",
        },
    )
    check_request(spec, {"module_id": "talker", "module": "stack.record.player"})
    check_request(spec, {"module_id": "talker", "command": ["python", "-m", "http.server", "9"]})
    refusals = {
        "command lines are not accepted over the network ('sh -c 'id > /tmp/x'')": {
            "command": ["sh", "-c", "id > /tmp/x"]
        },
        "module 'stack.cli' is not named by the launch file or its swap_allow list": {
            "module": "stack.cli",
            "args": ["launch", "x.yaml"],
        },
        "params: '/etc/passwd' must be a YAML file under configs/ or next to the launch file": {
            "module": "stack.runtime.demo_nodes",
            "params": "/etc/passwd",
        },
        "set: expected a mapping of parameter names": {"module": "stack.runtime.demo_nodes", "set": {"a;b": 1}},
        "args: expected at most 32 single-line strings": {"module": "stack.runtime.demo_nodes", "args": ["a\nb"]},
        "unknown request field 'shell'": {"module": "stack.runtime.demo_nodes", "shell": True},
    }
    for reason, request in refusals.items():
        with pytest.raises(ValueError, match="^" + reason.replace("(", r"\(").replace(")", r"\)")):
            check_request(spec, {"module_id": "talker", **request})


def test_swap_arguments_obey_the_rules_of_the_fields(tmp_path):
    """The issue's request: a refused `params` smuggled in as arguments, with a zenoh config of its own."""
    launch = tmp_path / "l.yaml"
    launch.write_text(
        "swap_allow: [stack.record.player]\nmodules:\n"
        "  - {id: talker, module: stack.runtime.demo_nodes, args: [talker]}\n"
    )
    (tmp_path / "ok.yaml").write_text("left: 1.0\n")
    spec = load_launch(launch)
    base = {"module_id": "talker", "module": "stack.runtime.demo_nodes"}
    for args in (
        ["talker", "--set", "left=2.0"],
        ["talker", "--set=left=2.0", "--params", "mapping.yaml"],
        ["talker", f"--params={tmp_path / 'ok.yaml'}"],
    ):
        check_request(spec, {**base, "args": args})
    refusals = {
        "params: '/tmp/x.yaml' must be a YAML file under configs/": ["talker", "--params", "/tmp/x.yaml"],
        "params: '/tmp/x.yaml' must be a YAML file": ["talker", "--params=/tmp/x.yaml"],
        "args: option '--zenoh' is not accepted over the network": ["talker", "--zenoh", "/tmp/evil_zenoh.yaml"],
        "args: option '--zen' is not accepted": ["talker", "--zen", "/tmp/evil_zenoh.yaml"],  # argparse's prefix
        "args: option '--zenoh=/tmp/e.yaml' is not accepted": ["--zenoh=/tmp/e.yaml"],
        "args: option '--robot' is not accepted": ["talker", "--robot", "other"],
        "args: option '--name' is not accepted": ["--name", "sim"],
        "args: option '--lockstep' is not accepted": ["talker", "--lockstep"],
        "args: '--set a;b=1': expected NAME=VALUE": ["talker", "--set", "a;b=1"],
        "args: '--params' needs a value": ["talker", "--params"],
        "args: argument 'listener' is not accepted": ["listener"],  # a word the launch file does not give it
    }
    for reason, args in refusals.items():
        with pytest.raises(ValueError, match="^" + re.escape(reason)):
            check_request(spec, {**base, "args": args})
    # a swap_allow entry point gets no words of its own: only --set and --params
    with pytest.raises(ValueError, match="argument 'talker' is not accepted"):
        check_request(spec, {"module_id": "talker", "module": "stack.record.player", "args": ["talker"]})


def test_a_session_listening_beyond_loopback_says_so():
    """(open_session logs this warning; no test opens a port beyond loopback.)"""
    from stack.runtime.session import exposure_warning

    wide = ZenohSettings(hub=None, listen=["tcp/127.0.0.1:0", "tcp/0.0.0.0:17999"])
    assert exposure_warning(wide) == (
        "zenoh: listening beyond loopback on tcp/0.0.0.0:17999 without security: anyone who reaches it can "
        "drive the robot"
    )
    assert exposure_warning(ZenohSettings()) is None


def test_exposed_endpoints_are_the_ones_beyond_loopback():
    assert exposed_endpoints(ZenohSettings()) == []
    assert exposed_endpoints(ZenohSettings(listen=["tcp/[::1]:0", "tcp/localhost:0"])) == []
    assert exposed_endpoints(ZenohSettings(hub="tcp/0.0.0.0:7447", listen=["tcp/192.168.1.10:7450"])) == [
        "tcp/0.0.0.0:7447",
        "tcp/192.168.1.10:7450",
    ]


def test_launch_beyond_loopback_without_security_warns(tmp_path):
    launch = tmp_path / "wide.yaml"
    launch.write_text(
        "zenoh_endpoints: {listen: [tcp/0.0.0.0:7450]}\nmodules:\n"
        "  - {id: talker, module: stack.runtime.demo_nodes, args: [talker]}\n"
    )
    run = bushwhack("launch", str(launch), "--check")
    assert run.returncode == 0
    assert (
        "WARNING: listening on tcp/0.0.0.0:7450 without security: anyone who reaches it can drive the robot"
        in run.stderr
    )
    quiet = bushwhack("launch", str(REPO / "launch/demo.yaml"), "--check")
    assert quiet.returncode == 0 and "WARNING" not in quiet.stderr
