"""`bushwhack security init|add|policy|check`: keystore, identities and the access-control policy."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from stack.config import ConfigError
from stack.security import keystore
from stack.security import policy as pol
from stack.security.layout import Keystore


def add_security(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("security", help="identities, certificates and the access-control policy")
    ops = p.add_subparsers(dest="op", required=True)
    init = ops.add_parser(
        "init", help="create a CA, one identity per module of a launch file (+ operator), and the policy"
    )
    init.add_argument("dir", help="keystore folder (created; must not hold a keystore yet)")
    init.add_argument(
        "--launch",
        action="append",
        default=[],
        metavar="FILE",
        help="launch file whose modules get identities (repeatable)",
    )
    init.add_argument(
        "--identity",
        action="append",
        default=[],
        metavar="ID",
        help="an extra identity (repeatable); 'player' (bushwhack replay) and 'viewer' (bushwhack "
        "view) get those roles",
    )
    init.add_argument(
        "--allow-actuation",
        action="store_true",
        help="let the player identity publish control/wheel_cmd (bushwhack replay --allow-actuation)",
    )
    init.add_argument(
        "--mode",
        choices=pol.MODES,
        default="mtls",
        help="mtls (default): certificates, every link TLS; usrpwd: user/password, plain TCP",
    )
    init.add_argument(
        "--host",
        action="append",
        default=[],
        help="host name or address the peers are reached at besides loopback (repeatable)",
    )
    init.set_defaults(func=cmd_init)
    add = ops.add_parser("add", help="issue (or re-issue) one identity")
    add.add_argument("dir")
    add.add_argument("identity")
    add.set_defaults(func=cmd_add)
    gen = ops.add_parser("policy", help="regenerate policy.yaml from the catalog and launch files")
    gen.add_argument("dir")
    gen.add_argument("--launch", action="append", default=[], metavar="FILE", required=True)
    gen.add_argument("--force", action="store_true", help="overwrite an existing policy.yaml (edits are lost)")
    gen.set_defaults(func=cmd_policy)
    chk = ops.add_parser("check", help="validate policy.yaml against the catalog, a launch file and the keystore")
    chk.add_argument("dir")
    chk.add_argument("--launch", action="append", default=[], metavar="FILE")
    chk.add_argument("--json", action="store_true", help="print JSON")
    chk.set_defaults(func=cmd_check)


def launch_modules(files: list[str]) -> list[pol.Module]:
    """Policy modules of launch files (validated as `bushwhack launch --check` does)."""
    from stack.launcher.spec import load_launch

    out: dict[str, pol.Module] = {}
    for f in files:
        for m in pol.modules_of_launch(load_launch(f)):
            out.setdefault(m.id, m)
    return list(out.values())


def _time_sim(files: list[str]) -> bool:
    from stack.launcher.spec import load_launch

    return any(load_launch(f).time == "lockstep" for f in files) or not files


def _fail(what: str, e: Exception) -> int:
    print(f"bushwhack security {what}: {e}", file=sys.stderr)
    return 2


def cmd_init(args: argparse.Namespace) -> int:
    try:
        modules = launch_modules(args.launch) + [
            pol.Module(i, pol.role_of(None, [], i), allow_actuation=args.allow_actuation and i == "player")
            for i in args.identity
        ]
        ks = keystore.init(Path(args.dir), modules, args.mode, args.host, ",".join(args.launch), _time_sim(args.launch))
    except ConfigError as e:
        return _fail("init", e)
    names = ks.manifest()["identities"]
    print(f"keystore {ks.root} ({args.mode}): {len(names)} identities ({', '.join(names)}); policy {ks.policy_path}")
    if args.mode == "mtls":
        print(f"keep {ks.ca_key} offline once the identities are issued; `bushwhack security add` needs it")
    return 0


def cmd_add(args: argparse.Namespace) -> int:
    ks = Keystore(Path(args.dir))
    try:
        keystore.add_identity(ks, args.identity)
    except (ConfigError, OSError) as e:
        return _fail("add", e)
    print(f"identity {args.identity} issued in {ks.identity_dir(args.identity)}; give it rights in {ks.policy_path}")
    return 0


def cmd_policy(args: argparse.Namespace) -> int:
    ks = Keystore(Path(args.dir))
    try:
        mode = ks.manifest()["mode"]
        if ks.policy_path.exists() and not args.force:
            raise ConfigError(f"{ks.policy_path} exists (--force overwrites it and loses its edits)")
        modules = launch_modules(args.launch)
        policy = pol.generate(modules, mode, _time_sim(args.launch))
        missing = [n for n in policy.identities if n not in ks.manifest()["identities"]]
        for name in missing:
            keystore.add_identity(ks, name)
        keystore.write_policy(ks, policy)
    except ConfigError as e:
        return _fail("policy", e)
    print(
        f"policy {ks.policy_path}: {len(policy.identities)} identities"
        + (f" (issued {', '.join(missing)})" if missing else "")
    )
    return 0


def cmd_check(args: argparse.Namespace) -> int:
    ks = Keystore(Path(args.dir))
    try:
        modules = launch_modules(args.launch) if args.launch else None
        policy, problems = keystore.check(ks, modules)
    except ConfigError as e:
        return _fail("check", e)
    if not problems:
        pol.write_compiled(policy, ks.compiled_path)
    if args.json:
        print(json.dumps({"ok": not problems, "identities": list(policy.identities), "problems": problems}, indent=1))
    else:
        for line in problems:
            print(f"{ks.policy_path}: {line}", file=sys.stderr)
        if not problems:
            print(f"{ks.policy_path}: ok ({len(policy.identities)} identities); compiled to {ks.compiled_path}")
    return 1 if problems else 0
