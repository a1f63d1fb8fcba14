"""The access-control policy: generated from the topic catalog and a launch file, checked, compiled to Zenoh.

The readable form (DIR/policy.yaml) lists, per identity, the topic paths (under `bw/<robot>/`) it may
`publish`, `subscribe`, `serve` (queryables it declares: its parameters and services) and `call`
(queries it may send), and the `liveliness` tokens it may declare. Generation follows the catalog: an
identity publishes its role's catalog topics and its own per-node topics; the actuator topic only
from the controller (and the player with allow_actuation); parameter `set` (`<node>/@param/set`) and
every service (`<node>/@srv/...`: swap, start, stop, reset, goal, player control) only from the
operator. Reading parameters, the launcher's status and results is open to every identity.

Compiled (DIR/access_control.json): Zenoh's `access_control` section with default deny (enforced in
mtls mode; usrpwd mode only admits password holders, see `compile_acl`). Every process
enforces it on what it receives (`ingress`): a put on `control/wheel_cmd` from a peer whose certificate
CN (or username) is `mapping` is dropped by the simulator's own session before any handler sees it.
What a process sends (`egress`) is allowed towards every identity of the policy; a peer that matches
no identity gets nothing and can send nothing.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from stack.config import ConfigError, safe_yaml
from stack.msgs.catalog import CATALOG, NODE_TOPICS

VERSION = 1
MODES = ("mtls", "usrpwd")
OPERATOR = "operator"
LAUNCHER_SERVICES = ("swap", "start", "stop")  # operator only
OPEN_LAUNCHER_SERVICES = ("status", "result")  # read-only: every identity
PARAM_READ = "@param"
PARAM_SET = "@param/set"
ROLES = sorted({s.module for s in CATALOG.values()})
ACTUATORS = sorted(p for p, s in CATALOG.items() if s.actuator)
KINDS = ("publish", "subscribe", "serve", "call", "liveliness")
PATH_PATTERN = re.compile(r"^(\*\*|\*|@?[A-Za-z0-9_\-]+)(/(\*\*|\*|@?[A-Za-z0-9_\-]+))*$")

# Which role a module entry point plays (its Node's `module`): decides the catalog topics it publishes.
ENTRY_ROLES = {
    "sim.node": "sim",
    "stack.mapping.node": "mapping",
    "stack.speedmap.node": "speedmap",
    "stack.control.node": "control",
    "stack.estimation.node": "estimation",
    "stack.control.mission_node": "mission",
    "stack.record.recorder": "recorder",
    "stack.foxglove.bridge": "viewer",
    "stack.record.player": "player",
}
# What each role reads (its subscriptions); roles not listed (recorder, viewer, player, operator, and
# modules the catalog does not know) may subscribe to the whole namespace.
READS: dict[str, list[str]] = {
    "sim": ["control/wheel_cmd"],
    "estimation": ["sim/imu", "sim/wheels", "sim/odom", "sim/gnss"],
    "mapping": [
        "sim/odom",
        "estimation/pose",
        "estimation/state",
        "sim/segmentation",
        "sim/patch",
        "sim/lidar",
        "sim/truth_map",
        "sim/ground_truth",
    ],
    "speedmap": ["mapping/semantic_map", "estimation/state", "control/wheel_cmd"],
    "control": ["sim/odom", "estimation/pose", "estimation/state", "speedmap/speed_map", "mission/goal"],
    "mission": ["sim/ground_truth", "sim/left_world", "mapping/map_quality"],
    "launcher": ["*/status", "*/node_event"],
}
EVERYTHING = ["**"]
ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
]
# `**` never matches a chunk starting with '@' (Zenoh's verbatim chunks): name those keys explicitly.
VERBATIM_KEYS = ["@alive/*", "@lockstep/*", f"*/{PARAM_READ}", f"*/{PARAM_SET}", "*/@srv/*"]


@dataclass
class Module:
    """What the policy needs to know about one module of a launch."""

    id: str
    role: str | None = None
    lockstep: bool = False
    after: list[str] = field(default_factory=list)
    allow_actuation: bool = False  # the player may publish actuator topics
    allow_params: bool = False  # the Foxglove bridge may set parameters


@dataclass
class Grant:
    role: str | None = None
    publish: list[str] = field(default_factory=list)
    subscribe: list[str] = field(default_factory=list)
    serve: list[str] = field(default_factory=list)
    call: list[str] = field(default_factory=list)
    liveliness: list[str] = field(default_factory=list)
    allow_actuation: bool = False
    allow_params: bool = False


@dataclass
class Policy:
    mode: str = "mtls"
    identities: dict[str, Grant] = field(default_factory=dict)


# ----- generation ------------------------------------------------------------------------------------
def role_of(entry_point: str | None, args: list[str], module_id: str) -> str | None:
    """The role a launch module plays: from its entry point, else its id when that is a catalog role."""
    if entry_point == "stack.runtime.demo_nodes" and args:
        return {"talker": "control"}.get(args[0])
    if entry_point in ENTRY_ROLES:
        return ENTRY_ROLES[entry_point]
    return module_id if module_id in ROLES or module_id in ENTRY_ROLES.values() else None


def modules_of_launch(spec: Any) -> list[Module]:
    """Policy modules from a validated LaunchSpec (stack.launcher.spec), plus the launcher itself."""
    out = [Module(spec.name, "launcher")]
    for m in spec.modules:
        flags = [str(a) for a in m.args]
        out.append(
            Module(
                m.id,
                role_of(m.module, flags, m.id),
                m.lockstep,
                list(m.after),
                allow_actuation="--allow-actuation" in flags or bool(m.set.get("allow_actuation")),
                allow_params="--allow-params" in flags or bool(m.set.get("allow_params")),
            )
        )
    return out


def _per_node(node: str) -> list[str]:
    return [f"{node}/{t}" for t in NODE_TOPICS]


def grant_for(module: Module, time_sim: bool = True) -> Grant:
    """The generated rights of one module (see the module docstring)."""
    role, node = module.role, module.id
    publish = [p for p, s in CATALOG.items() if s.module == role and not s.actuator]
    if role in ("control",) or (role == "player" and module.allow_actuation):
        publish += ACTUATORS
    if role == "player":  # replays the simulator's topics in its place
        publish += [p for p, s in CATALOG.items() if s.module == "sim" and p not in publish]
    publish += _per_node(node)
    if role == "viewer":
        publish.append(f"{node}/goal_marker")
    reads = READS.get(role or "")
    if reads is None:
        subscribe = list(EVERYTHING)
    else:
        subscribe = list(reads)
        if time_sim or module.lockstep:
            subscribe.append("sim/clock")
        subscribe += [f"{dep}/ack" for dep in module.after]
        if role in ("sim", "player"):
            subscribe.append("*/ack")  # the lockstep coordinator hears every participant
    call = [f"*/{PARAM_READ}", *(f"*/@srv/{s}" for s in OPEN_LAUNCHER_SERVICES)]
    if role == "viewer" and module.allow_params:
        call.append(f"*/{PARAM_SET}")
    liveliness = [f"@alive/{node}", *([f"@lockstep/{node}"] if module.lockstep or role in ("sim", "player") else [])]
    return Grant(
        role=role,
        publish=_unique(publish),
        subscribe=_unique(subscribe),
        serve=[f"{node}/{PARAM_READ}", f"{node}/{PARAM_SET}", f"{node}/@srv/*"],
        call=call,
        liveliness=liveliness,
        allow_actuation=module.allow_actuation,
        allow_params=module.allow_params,
    )


def operator_grant() -> Grant:
    """The command-line tools: read everything, set parameters, call every service."""
    return Grant(
        role=OPERATOR,
        publish=_per_node(OPERATOR),
        subscribe=list(EVERYTHING),
        serve=[],
        call=[f"*/{PARAM_READ}", f"*/{PARAM_SET}", "*/@srv/*"],
        liveliness=[],
    )


def generate(modules: list[Module], mode: str = "mtls", time_sim: bool = True) -> Policy:
    identities = {m.id: grant_for(m, time_sim) for m in modules}
    identities[OPERATOR] = operator_grant()
    return Policy(mode=mode, identities=identities)


def _unique(items: list[str]) -> list[str]:
    return list(dict.fromkeys(items))


# ----- the YAML file ----------------------------------------------------------------------------------
HEADER = """\
# Bushwhack access-control policy (bushwhack security policy). Edit it, then `bushwhack security check DIR`.
# Paths are under bw/<robot>/ (any robot). publish: put; subscribe: declare_subscriber; serve: parameters
# and services it answers; call: queries it may send (<node>/@param = read, <node>/@param/set = set,
# <node>/@srv/<name> = services); liveliness: tokens it declares. Everything not granted is denied.
"""


def dump(policy: Policy) -> str:
    body: dict[str, Any] = {"version": VERSION, "mode": policy.mode, "identities": {}}
    for name, g in policy.identities.items():
        entry: dict[str, Any] = {"role": g.role}
        for kind in KINDS:
            entry[kind] = getattr(g, kind)
        if g.allow_actuation:
            entry["allow_actuation"] = True
        if g.allow_params:
            entry["allow_params"] = True
        body["identities"][name] = entry
    return HEADER + yaml.safe_dump(body, sort_keys=False, default_flow_style=None, width=110)


def load(path: Path) -> Policy:
    """Parse policy.yaml; shape errors are ConfigErrors naming the file and field."""
    try:
        data = safe_yaml(path.read_text(), path)
    except OSError as e:
        raise ConfigError(f"cannot read ({e.strerror or e})", file=path) from None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        raise ConfigError(
            f"invalid YAML: {getattr(e, 'problem', None) or e}", file=path, line=mark.line + 1 if mark else None
        ) from None
    if not isinstance(data, dict):
        raise ConfigError("top level must be a mapping (version, mode, identities)", file=path)
    unknown = set(data) - {"version", "mode", "identities"}
    if unknown:
        raise ConfigError("unknown key (known: version, mode, identities)", file=path, field=sorted(unknown)[0])
    if data.get("version") != VERSION:
        raise ConfigError(f"must be {VERSION}, got {data.get('version')!r}", file=path, field="version")
    mode = data.get("mode", "mtls")
    if mode not in MODES:
        raise ConfigError(f"must be one of {', '.join(MODES)}, got {mode!r}", file=path, field="mode")
    identities = data.get("identities")
    if not isinstance(identities, dict) or not identities:
        raise ConfigError("expected a mapping of identity → grants", file=path, field="identities")
    policy = Policy(mode=mode)
    for name, entry in identities.items():
        where = f"identities.{name}"
        if not isinstance(entry, dict):
            raise ConfigError(
                "expected a mapping (role, publish, subscribe, serve, call, liveliness)", file=path, field=where
            )
        known = {"role", *KINDS, "allow_actuation", "allow_params"}
        extra = set(entry) - known
        if extra:
            raise ConfigError(
                f"unknown key (known: {', '.join(sorted(known))})", file=path, field=f"{where}.{sorted(extra)[0]}"
            )
        grant = Grant(
            role=entry.get("role"),
            allow_actuation=bool(entry.get("allow_actuation", False)),
            allow_params=bool(entry.get("allow_params", False)),
        )
        for kind in KINDS:
            values = entry.get(kind) or []
            if not isinstance(values, list) or not all(isinstance(v, str) for v in values):
                raise ConfigError("expected a list of topic paths", file=path, field=f"{where}.{kind}")
            for i, v in enumerate(values):
                if not PATH_PATTERN.match(v):
                    raise ConfigError(
                        f"{v!r} is not a topic path like 'sim/odom', '*/status' or 'sim/@srv/*'",
                        file=path,
                        field=f"{where}.{kind}[{i}]",
                    )
            setattr(grant, kind, list(values))
        policy.identities[str(name)] = grant
    return policy


# ----- checking ----------------------------------------------------------------------------------------
CLOSED_SERVICE = "~closed~"  # a service name no grant spells out: a wildcard that matches it reaches every service


def intersects(a: str, b: str) -> bool:
    """Do two policy paths (Zenoh key expressions of literal chunks, `*` and `**`) share a key? As in
    Zenoh, a wildcard never matches a verbatim chunk (one starting with '@')."""
    return _meet(tuple(a.split("/")), tuple(b.split("/")))


def _meet(a: tuple[str, ...], b: tuple[str, ...]) -> bool:
    if not a or not b:
        return all(c == "**" for c in a + b)
    if a[0] == "**":
        return _meet(a[1:], b) or (not b[0].startswith("@") and _meet(a, b[1:]))
    if b[0] == "**":
        return _meet(b, a)
    x, y = a[0], b[0]
    same = x == y or (x == "*" and not y.startswith("@")) or (y == "*" and not x.startswith("@"))
    return same and _meet(a[1:], b[1:])


def check(policy: Policy, modules: list[Module] | None = None) -> list[str]:
    """Problems of a policy against the catalog (and a launch's modules): one line each, empty if none."""
    problems: list[str] = []
    owner = {p: s.module for p, s in CATALOG.items()}
    for name, g in policy.identities.items():
        where = f"identities.{name}"
        for path in g.publish:
            if "*" in path:
                problems.append(f"{where}.publish: '{path}': wildcards are not allowed in publish")
                continue
            head, _, topic = path.partition("/")
            if path in owner:
                spec = CATALOG[path]
                if spec.actuator and not (g.role == "control" or (g.role == "player" and g.allow_actuation)):
                    problems.append(
                        f"{where}.publish: '{path}' is an actuator: only the controller (or the player "
                        f"with allow_actuation) may publish it"
                    )
                elif not spec.actuator and spec.module != g.role and not (g.role == "player" and spec.module == "sim"):
                    problems.append(
                        f"{where}.publish: '{path}' belongs to the '{spec.module}' module "
                        f"(catalog), not to role '{g.role}'"
                    )
            elif head == name and (topic in NODE_TOPICS or head not in ROLES):
                continue  # its own per-node topics (status, log, ...) and, outside the catalog roles, extras
            elif head in ROLES:
                problems.append(f"{where}.publish: '{path}' is not in the catalog (stack/msgs/catalog.py)")
            else:
                problems.append(f"{where}.publish: '{path}' is outside this identity's own topics ({name}/...)")
        for path in g.serve:
            if path.partition("/")[0] != name:
                problems.append(f"{where}.serve: '{path}': an identity answers only its own services ({name}/...)")
        for path in g.call:  # judged by what the path reaches, wildcards expanded
            if name == OPERATOR:
                continue
            if intersects(path, f"*/{PARAM_SET}") and not (g.role == "viewer" and g.allow_params):
                problems.append(f"{where}.call: '{path}': setting parameters is for the operator only")
            elif intersects(path, f"*/@srv/{CLOSED_SERVICE}") or (
                intersects(path, "*/@srv/*") and path.rpartition("/")[2] not in OPEN_LAUNCHER_SERVICES
            ):
                problems.append(
                    f"{where}.call: '{path}': services other than "
                    f"{'/'.join(OPEN_LAUNCHER_SERVICES)} are for the operator only"
                )
        for path in g.liveliness:
            if path.partition("/")[2] != name:
                problems.append(f"{where}.liveliness: '{path}': an identity declares only its own tokens")
    if OPERATOR not in policy.identities:
        problems.append(f"identities: no '{OPERATOR}' identity (the command-line tools would be shut out)")
    for m in modules or []:
        if m.id not in policy.identities:
            problems.append(f"identities: launch module '{m.id}' has no identity in the policy")
        elif policy.identities[m.id].role != m.role:
            problems.append(
                f"identities.{m.id}.role: '{policy.identities[m.id].role}', but the launch's module '{m.id}' "
                f"plays {repr(m.role) if m.role else 'no catalog role'}"
            )
    for name, g in policy.identities.items():
        if modules is None and name in ROLES and g.role not in (None, name):
            problems.append(f"identities.{name}.role: '{g.role}' for the identity of the '{name}' module")
    return problems


# ----- compiling to Zenoh --------------------------------------------------------------------------------
def _keys(paths: list[str]) -> list[str]:
    return [f"bw/*/{p}" for p in paths]


def compile_acl(policy: Policy) -> dict[str, Any]:
    """Zenoh's access_control section: default deny, one subject per identity, ingress rules per grant."""
    subject_key = "cert_common_names" if policy.mode == "mtls" else "usernames"
    names = list(policy.identities)
    rules: list[dict[str, Any]] = [
        {
            "id": "to-members",
            "messages": ALL_MESSAGES,
            "flows": ["egress"],
            "permission": "allow",
            "key_exprs": _keys(["**", *VERBATIM_KEYS]),
        },
        {
            "id": "watch-liveliness",
            "messages": ["liveliness_query", "declare_liveliness_subscriber"],
            "flows": ["ingress"],
            "permission": "allow",
            "key_exprs": _keys(["@alive/*", "@lockstep/*"]),
        },
    ]
    policies: list[dict[str, Any]] = [
        {"id": "members", "rules": ["to-members", "watch-liveliness"], "subjects": [f"id-{n}" for n in names]}
    ]
    messages = {
        "publish": ["put", "delete"],
        "subscribe": ["declare_subscriber"],
        "serve": ["declare_queryable", "reply"],
        "call": ["query"],
        "liveliness": ["liveliness_token"],
    }
    for n, g in policy.identities.items():
        own = []
        for kind in KINDS:
            paths = getattr(g, kind)
            if not paths:
                continue
            rule_id = f"{n}-{kind}"
            rules.append(
                {
                    "id": rule_id,
                    "messages": messages[kind],
                    "flows": ["ingress"],
                    "permission": "allow",
                    "key_exprs": _keys(paths),
                }
            )
            own.append(rule_id)
        if own:
            policies.append({"id": f"grants-{n}", "rules": own, "subjects": [f"id-{n}"]})
    # Zenoh's user/password authentication is one-way (the listener checks the connector), so in usrpwd
    # mode a process cannot tell which user the peer it connected to is: per-identity rules would drop
    # every message from a listener. There the keystore only admits password holders; rules need mtls.
    return {
        "enabled": policy.mode == "mtls",
        "default_permission": "deny",
        "rules": rules,
        "subjects": [{"id": f"id-{n}", subject_key: [n]} for n in names],
        "policies": policies,
    }


def write_compiled(policy: Policy, path: Path) -> None:
    path.write_text(json.dumps(compile_acl(policy), indent=1) + "\n")
