"""Create and maintain a keystore: the CA, one identity per module (+ the operator), the policy.

Like SROS2's keystore: `init` makes everything a launch needs in one go, `add` issues one more
identity, `policy` regenerates the policy from the catalog and a launch file, `check` validates it.
Private material (CA key, identity keys, passwords, the user dictionary) is 0600 in 0700 folders
from the moment it is written.
"""

from __future__ import annotations

import json
import os
import secrets
import stat
import time
from pathlib import Path

from stack.config import ConfigError
from stack.security import certs
from stack.security import policy as pol
from stack.security.layout import OPERATOR, Keystore, KeystoreError

PRIVATE_MODE = 0o600


def init(
    root: Path,
    modules: list[pol.Module],
    mode: str = "mtls",
    hosts: list[str] | None = None,
    launch_file: str = "",
    time_sim: bool = True,
) -> Keystore:
    """A new keystore at `root` for these modules (+ operator). Refuses to overwrite an existing one."""
    ks = Keystore(root)
    if ks.manifest_path.exists():
        raise KeystoreError(
            f"{ks.manifest_path}: a keystore already exists here (use `bushwhack security add` "
            f"or `policy`, or choose another folder)"
        )
    if mode not in pol.MODES:
        raise KeystoreError(f"mode must be one of {', '.join(pol.MODES)}, got {mode!r}")
    root.mkdir(parents=True, exist_ok=True)
    os.chmod(root, 0o700)
    names = [m.id for m in modules] + [OPERATOR]
    if mode == "mtls":
        certs.create_ca(ks.ca_cert, ks.ca_key)
    manifest = {
        "mode": mode,
        "hosts": list(hosts or []),
        "verify_name_on_connect": True,
        "identities": [],
        "launch_file": launch_file,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    _write_manifest(ks, manifest)
    for name in names:
        add_identity(ks, name)
    write_policy(ks, pol.generate(modules, mode, time_sim))
    return ks


def _write_manifest(ks: Keystore, manifest: dict) -> None:
    ks.manifest_path.write_text(json.dumps(manifest, indent=1) + "\n")


def add_identity(ks: Keystore, name: str) -> None:
    """Issue a certificate (mtls) or a password (usrpwd) for `name`; an existing identity is replaced."""
    if not pol.PATH_PATTERN.match(name) or "/" in name or name.startswith(("@", "*")):
        raise KeystoreError(f"identity {name!r}: use letters, digits, '_' or '-'")
    manifest = ks.manifest()
    if manifest["mode"] == "mtls":
        certs.issue(name, ks.ca_cert, ks.ca_key, ks.cert(name), ks.key(name), manifest.get("hosts", []))
    else:
        certs.write_private(ks.password_path(name), secrets.token_urlsafe(24).encode() + b"\n")
    if name not in manifest["identities"]:
        manifest["identities"].append(name)
        _write_manifest(ks, manifest)
    if manifest["mode"] == "usrpwd":
        _write_users(ks, manifest["identities"])


def _write_users(ks: Keystore, names: list[str]) -> None:
    lines = [f"{n}:{ks.password_path(n).read_text().strip()}" for n in names if ks.password_path(n).is_file()]
    certs.write_private(ks.users_path, ("\n".join(lines) + "\n").encode())
    os.chmod(ks.root, 0o700)


def write_policy(ks: Keystore, policy: pol.Policy) -> None:
    ks.policy_path.write_text(pol.dump(policy))
    pol.write_compiled(policy, ks.compiled_path)


def check(ks: Keystore, modules: list[pol.Module] | None = None) -> tuple[pol.Policy, list[str]]:
    """The policy and its problems: against the catalog, the launch's modules and the keystore's files."""
    manifest = ks.manifest()
    policy = pol.load(ks.policy_path)
    problems = pol.check(policy, modules)
    if policy.mode != manifest["mode"]:
        problems.append(f"mode: the policy says {policy.mode}, the keystore is {manifest['mode']}")
    for name in policy.identities:
        needed = [ks.cert(name), ks.key(name)] if manifest["mode"] == "mtls" else [ks.password_path(name)]
        for f in needed:
            if not f.is_file():
                problems.append(
                    f"identities.{name}: no {f.name} in {f.parent} (`bushwhack security add {ks.root} {name}`)"
                )
            elif f.suffix != ".pem" or f.name == "key.pem":
                problems += [f"identities.{name}: {p}" for p in _private(f)]
        if manifest["mode"] == "mtls" and ks.cert(name).is_file():
            if not certs.signed_by(ks.cert(name), ks.ca_cert):
                problems.append(f"identities.{name}: {ks.cert(name)} is not signed by {ks.ca_cert}")
            elif certs.common_name(ks.cert(name)) != name:
                problems.append(f"identities.{name}: {ks.cert(name)} has CN '{certs.common_name(ks.cert(name))}'")
    if manifest["mode"] == "mtls" and ks.ca_key.is_file():
        problems += _private(ks.ca_key)
    if manifest["mode"] == "usrpwd" and ks.users_path.is_file():
        problems += _private(ks.users_path)
    return policy, problems


def _private(path: Path) -> list[str]:
    mode = stat.S_IMODE(path.stat().st_mode)
    if mode & 0o077:
        return [f"{path}: readable by others (mode {mode:o}; chmod 600 it)"]
    return []


def prepare(ks: Keystore, modules: list[pol.Module]) -> list[str]:
    """Before a secured launch: check, and compile the (possibly edited) policy for the processes.
    Returns the problems (nothing is compiled when there are any)."""
    try:
        policy, problems = check(ks, modules)
    except ConfigError as e:
        return [str(e)]
    if not problems:
        pol.write_compiled(policy, ks.compiled_path)
    return problems
