"""Launch files: parse, merge includes, validate everything before anything starts.

A launch file is YAML (docs/reference/launch-format.md describes the format). Every error names the
file and line of the offending key and the reason, as a `stack.config.ConfigError`. The plain
settings of a launch and of each module are dataclasses with declared constraints, built by the one
configuration loader (`stack.config.from_dict`); this module adds what only a launch file has:
includes, defaults, line numbers, entry points, and the relations between modules.
"""

from __future__ import annotations

import difflib
import importlib.util
import json
import os
import re
import shlex
import shutil
import sys
import uuid
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal, cast

import yaml

from stack.config import (
    REPO_ROOT,
    ConfigError,
    NonNegFloat,
    NonNegInt,
    PosFloat,
    from_dict,
    load_yaml,
    matches,
    parse_override,
    resolve_config_path,
    set_dotted,
)
from stack.launcher.source import Location, LocDict, LocList, error, load_located, plain

LAUNCH_DIR = REPO_ROOT / "launch"
ID_PATTERN = re.compile(r"^[A-Za-z][A-Za-z0-9_\-]*$")
NAME = matches(lambda v: bool(ID_PATTERN.match(v)), "must be letters, digits, '_' or '-' starting with a letter")
ROBOT = matches(lambda v: bool(re.match(r"^[A-Za-z0-9_\-]+$", v)), "must be letters, digits, '_' or '-'")
RESERVED_IDS = {"launcher", "sim_clock"}

LAUNCH_KEYS = {
    "include",
    "remove",
    "name",
    "description",
    "robot",
    "zenoh",
    "zenoh_endpoints",
    "time",
    "log_dir",
    "env",
    "defaults",
    "stop_timeout_s",
    "modules",
    "security",
    "swap_allow",
}
ENDPOINT_KEYS = {"hub", "listen", "connect"}
MODULE_KEYS = {
    "id",
    "description",
    "module",
    "command",
    "args",
    "params",
    "set",
    "env",
    "restart",
    "max_restarts",
    "restart_delay_s",
    "restart_max_delay_s",
    "lockstep",
    "after",
    "depends_on",
    "required",
    "alive_timeout_s",
    "alive_check",
    "on_hang",
    "hang_timeout_s",
}
DEFAULTABLE_KEYS = MODULE_KEYS - {
    "id",
    "description",
    "module",
    "command",
    "args",
    "params",
    "set",
    "after",
    "depends_on",
}


@dataclass
class Endpoints:
    """Explicit Zenoh endpoints of a launch (multi-machine): see `child_env` for how children use them."""

    hub: str | None = None
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)


@dataclass
class ModuleSpec:
    """One supervised process."""

    id: str
    module: str | None = None
    command: list[str] | None = None
    args: list[str] = field(default_factory=list)
    params: str | None = None
    set: dict[str, Any] = field(default_factory=dict)
    env: dict[str, str] = field(default_factory=dict)
    restart: Literal["never", "on-failure", "always"] = "on-failure"
    max_restarts: NonNegInt = 5
    restart_delay_s: NonNegFloat = 0.5
    restart_max_delay_s: NonNegFloat = 8.0
    lockstep: bool = False
    after: list[str] = field(default_factory=list)
    depends_on: list[str] = field(default_factory=list)
    required: bool = True
    alive_timeout_s: PosFloat = 10.0
    alive_check: Literal["token", "process"] = "token"
    # progress, not only liveliness: a module whose status (every 1 s) has not come for hang_timeout_s
    # while its process lives is "hung" (SIGSTOPped, deadlocked, stuck in a handler); on_hang: restart
    # kills it then, and its restart policy starts it again
    on_hang: Literal["report", "restart"] = "report"
    hang_timeout_s: PosFloat = 30.0
    description: str = ""

    @property
    def dependencies(self) -> list[str]:
        """Modules that must be alive before this one starts (`after` implies it)."""
        return list(dict.fromkeys([*self.after, *self.depends_on]))

    def argv(self) -> list[str]:
        """The command line: `python -m module args --name id [--params F] [--set k=v ...]`."""
        if self.module:
            cmd = [sys.executable, "-m", self.module, *self.args, "--name", self.id]
        else:
            cmd = [*(self.command or []), *self.args]
        if self.params:
            cmd += ["--params", self.params]
        for key, value in self.set.items():
            cmd += ["--set", f"{key}={format_value(value)}"]
        return cmd

    def describe(self) -> str:
        """Short human form of what runs (for events and the status table)."""
        what = self.module if self.module else shlex.join(self.command or [])
        return " ".join([what, *self.args]).strip()

    def delay_for(self, streak: int) -> float:
        """Growing restart delay: restart_delay_s doubling per consecutive restart, capped."""
        return min(self.restart_delay_s * 2 ** max(0, streak - 1), self.restart_max_delay_s)


@dataclass
class LaunchSettings:
    """The plain launch-level keys of a launch file, as declared constraints."""

    name: Annotated[str, NAME] = "launcher"
    description: str = ""
    robot: Annotated[str, ROBOT] = "warthog"
    time: Literal["realtime", "lockstep"] = "realtime"
    log_dir: str = "logs"
    stop_timeout_s: PosFloat = 5.0
    zenoh: str | None = None
    security: str | None = None


@dataclass
class LaunchSpec:
    """A validated launch: launch-level settings plus modules in start (dependency) order."""

    file: Path
    name: str = "launcher"
    description: str = ""
    robot: str = "warthog"
    zenoh: str | None = None
    endpoints: Endpoints = field(default_factory=Endpoints)
    time: str = "realtime"
    log_dir: Path = field(default_factory=lambda: Path("logs"))
    env: dict[str, str] = field(default_factory=dict)
    stop_timeout_s: float = 5.0
    modules: list[ModuleSpec] = field(default_factory=list)
    security: str | None = None  # keystore folder (stack/security): every module runs with its identity
    swap_allow: list[str] = field(default_factory=list)  # extra entry points the swap service may start
    _provenance: dict[str, Any] | None = field(default=None, repr=False, compare=False)
    # one id per launch, the same for every (re)start of its modules: a restarted recorder continues its set
    launch_id: str = field(default_factory=lambda: uuid.uuid4().hex[:16], repr=False, compare=False)

    def module(self, module_id: str) -> ModuleSpec:
        for m in self.modules:
            if m.id == module_id:
                return m
        raise KeyError(module_id)

    def provenance(self) -> dict[str, Any]:
        """What a recording should say about this launch: each module's effective parameters (its
        parameter file with the launch's overrides applied), the seeds among them, the class names."""
        configs: dict[str, Any] = {}
        for m in self.modules:
            params: dict[str, Any] = {}
            if m.params:
                try:
                    loaded = load_yaml(m.params)
                    params = dict(loaded) if isinstance(loaded, dict) else {}
                except ConfigError:
                    params = {}
            for key, value in m.set.items():
                set_dotted(params, key, value)
            configs[m.id] = {"run": m.describe(), "params_file": m.params or "", "params": params}
        seeds = {mid: c["params"]["seed"] for mid, c in configs.items() if "seed" in c["params"]}
        class_names = next(
            (
                c["params"]["node"]["class_names"]
                for c in configs.values()
                if isinstance(c["params"].get("node"), dict) and "class_names" in c["params"]["node"]
            ),
            None,
        )
        return {"launch_file": str(self.file), "configs": configs, "seeds": seeds, "class_names": class_names}

    def child_env(self, module: ModuleSpec) -> dict[str, str]:
        """Environment additions for a module's process (on top of the launcher's own environment)."""
        env = {
            **self.env,
            **module.env,
            "BW_NODE": module.id,
            "BW_ROBOT": self.robot,
            "BW_LOCKSTEP": "1" if module.lockstep else "0",
            "BW_AFTER": ",".join(module.after),
            "PYTHONUNBUFFERED": "1",
        }
        if self._provenance is None:
            self._provenance = self.provenance()
        prov = self._provenance  # read by the recorder for its metadata record (stack/record/metadata.py)
        env["BW_LAUNCH_ID"] = self.launch_id
        env["BW_LAUNCH_FILE"] = prov["launch_file"]
        env["BW_CONFIGS"] = json.dumps(prov["configs"], default=str)
        env["BW_SEEDS"] = json.dumps(prov["seeds"], default=str)
        if prov["class_names"]:
            env["BW_CLASS_NAMES"] = json.dumps(prov["class_names"])
        if self.time == "lockstep":
            env["BW_TIME"] = "sim"
            # the participants a clock driver waits for: these, not whoever declares a lockstep token
            env["BW_LOCKSTEP_NAMES"] = ",".join(m.id for m in self.modules if m.lockstep)
        if self.zenoh:
            env["BW_ZENOH_CONFIG"] = self.zenoh
        if self.security:
            env["BW_SECURITY_DIR"], env["BW_IDENTITY"] = self.security, module.id
        ep = self.endpoints
        if ep.hub:
            env["BW_ZENOH_HUB"] = ep.hub
        if ep.listen:  # children listen on the same interfaces, on ephemeral ports (the fixed ones are ours)
            env["BW_ZENOH_LISTEN"] = ",".join(dict.fromkeys(any_port(e) for e in ep.listen))
        if ep.connect:
            inherited = [e for e in os.environ.get("BW_ZENOH_CONNECT", "").split(",") if e]
            env["BW_ZENOH_CONNECT"] = ",".join(dict.fromkeys([*inherited, *ep.connect]))
        return env


def any_port(endpoint: str) -> str:
    """'tcp/10.0.0.5:7450' → 'tcp/10.0.0.5:0' (same interface, ephemeral port)."""
    head, sep, port = endpoint.rpartition(":")
    return f"{head}:0" if sep and port.isdigit() else endpoint


def format_value(value: Any) -> str:
    """A value as `--set` text that parses back (YAML) to the same value."""
    if isinstance(value, str):
        try:
            if yaml.safe_load(value) == value:
                return value
        except yaml.YAMLError:
            pass
    return json.dumps(value)


# ----- loading -----------------------------------------------------------------------------------------
def resolve_launch_path(path: str | Path, relative_to: Path | None = None) -> Path:
    """A launch file as given, else next to the including file, else under launch/."""
    p = Path(path)
    candidates = [p] if p.is_absolute() else [*([relative_to.parent / p] if relative_to else []), p, LAUNCH_DIR / p]
    return next((c for c in candidates if c.exists()), p)


def load_launch(
    path: str | Path,
    overrides: list[str] | None = None,
    *,
    robot: str | None = None,
    log_dir: str | None = None,
    check_modules: bool = True,
    security: str | None = None,
) -> LaunchSpec:
    """Read, merge and validate a launch file. `overrides` are 'module_id.param=value' strings.

    With check_modules=False the module entry points are not looked up (for files naming modules
    that are not built yet)."""
    file = resolve_launch_path(path)
    if not file.exists():
        raise ConfigError("launch file not found", file=path)
    doc = _load_with_includes(file, [])
    spec = _build(doc, file, check_modules)
    if robot:
        spec.robot = robot
    if log_dir:
        spec.log_dir = Path(log_dir)
    if security:
        spec.security = str(Path(security).resolve())
    for text in overrides or []:
        key, value = parse_override(text)
        module_id, dot, param = key.partition(".")
        if not dot or not param:
            raise ConfigError(f"override '{text}' must look like module_id.param=value")
        try:
            module = spec.module(module_id)
        except KeyError:
            raise ConfigError(
                f"override '{text}': no module '{module_id}' (modules: {', '.join(m.id for m in spec.modules)})"
            ) from None
        module.set = {**module.set, param: value}
    return spec


def _load_with_includes(file: Path, chain: list[Path]) -> LocDict:
    doc = load_located(file)
    if doc is None:
        raise error("the launch file is empty", (str(file), 1))
    if not isinstance(doc, LocDict):
        raise error("the top level must be a mapping (robot, modules, ...)", _where(doc, file))
    _check_keys(doc, LAUNCH_KEYS, "launch file")
    if "include" not in doc:
        if "remove" in doc:
            raise error(
                "remove: only makes sense with include (it removes modules of the included files)", doc.loc("remove")
            )
        return doc
    includes = doc["include"]
    names = [includes] if isinstance(includes, str) else includes
    if not isinstance(names, list) or not all(isinstance(n, str) for n in names):
        raise error("include: expected a file name or a list of file names", doc.loc("include"))
    merged: LocDict | None = None
    for name in names:
        base_file = resolve_launch_path(name, relative_to=file)
        if not base_file.exists():
            raise error(f"included file '{name}' not found", doc.loc("include"))
        if base_file.resolve() in [c.resolve() for c in [*chain, file]]:
            raise error(f"include cycle through '{name}'", doc.loc("include"))
        base = _load_with_includes(base_file, [*chain, file])
        merged = base if merged is None else _overlay(merged, base)
    if merged is None:
        raise error("include: expected a file name or a list of file names", doc.loc("include"))
    return _overlay(merged, doc)


def _where(value: Any, file: Path) -> Location:
    return value.where if isinstance(value, (LocDict, LocList)) else (str(file), 1)


def _overlay(base: LocDict, over: LocDict) -> LocDict:
    """`over` on top of `base`: launch-level keys replace (env and defaults merge); modules with the
    id of a base module override its keys (module/command replace each other); `remove` drops ids."""
    out = base.copy()
    for key, value in over.items():
        if key in ("include", "remove", "modules"):
            continue
        if key in ("env", "defaults") and isinstance(value, dict) and isinstance(out.get(key), dict):
            merged = out[key].copy()
            merged.update(value)
            merged.key_where.update(cast(LocDict, value).key_where)
            value = merged
        out[key] = value
        out.key_where[key] = over.loc(key)
    modules = base.get("modules", LocList())
    if not isinstance(modules, LocList):
        raise error("modules: expected a list", base.loc("modules"))
    by_id = {m.get("id"): i for i, m in enumerate(modules) if isinstance(m, LocDict)}
    removed = over.get("remove", [])
    if not isinstance(removed, list) or not all(isinstance(r, str) for r in removed):
        raise error("remove: expected a list of module ids", over.loc("remove"))
    for index, module_id in enumerate(removed):
        if module_id not in by_id:
            raise error(f"remove: no module '{module_id}' in the included files", cast(LocList, removed).loc(index))
    keep = [i for i, m in enumerate(modules) if not (isinstance(m, LocDict) and m.get("id") in removed)]
    result = LocList([modules[i] for i in keep], where=modules.where)
    result.item_where = [modules.loc(i) for i in keep]
    by_id = {m.get("id"): i for i, m in enumerate(result) if isinstance(m, LocDict)}
    extra = over.get("modules", LocList())
    if not isinstance(extra, LocList):
        raise error("modules: expected a list", over.loc("modules"))
    for index, entry in enumerate(extra):
        if isinstance(entry, LocDict) and entry.get("id") in by_id:
            target = result[by_id[entry["id"]]].copy()
            if "module" in entry or "command" in entry:
                for k in ("module", "command", "args"):
                    if k not in entry:
                        target.pop(k, None)
            target.update(entry)
            target.key_where.update(entry.key_where)
            result[by_id[entry["id"]]] = target
        else:
            result.append(entry)
            result.item_where.append(extra.loc(index))
    out["modules"] = result
    out.key_where["modules"] = over.loc("modules") if "modules" in over else base.loc("modules")
    return out


# ----- validation --------------------------------------------------------------------------------------
def _check_keys(d: LocDict, known: set[str], what: str) -> None:
    for key in d:
        if key not in known:
            hint = _close(key, known)
            raise error(
                f"unknown key '{key}' in {what}"
                + (f" (did you mean '{hint}'?)" if hint else f" (known: {', '.join(sorted(known))})"),
                d.loc(key),
            )


def _close(key: str, known: set[str]) -> str | None:
    match = difflib.get_close_matches(key, sorted(known), n=1, cutoff=0.75)
    return match[0] if match else None


def _typed(cls: type, data: dict[str, Any], d: LocDict, what: str | None) -> Any:
    """`cls` from `data` through the one config loader; its error gets the line of the key in `d`."""
    try:
        return from_dict(cls, data)
    except ConfigError as e:
        key = (e.field or "").split(".")[0].split("[")[0]
        raise error(
            f"{e.field}: {e.reason}" if e.field else e.reason, d.loc(key) if key in d else d.where, what
        ) from None


def _plain_keys(d: LocDict, keys: set[str]) -> dict[str, Any]:
    return {k: plain(d[k]) for k in d if k in keys and d[k] is not None}


MODULE_PLAIN_KEYS = {
    "module",
    "params",
    "description",
    "restart",
    "max_restarts",
    "restart_delay_s",
    "restart_max_delay_s",
    "lockstep",
    "required",
    "alive_timeout_s",
    "alive_check",
    "on_hang",
    "hang_timeout_s",
}


def _get(d: LocDict, key: str, kind: type | tuple[type, ...], default: Any, what: str | None) -> Any:
    if key not in d or d[key] is None:
        return default
    value = d[key]
    kinds = kind if isinstance(kind, tuple) else (kind,)
    ok = isinstance(value, kinds) and not (isinstance(value, bool) and bool not in kinds)
    if not ok:
        names = "/".join(
            "true/false"
            if k is bool
            else {"int": "an integer", "float": "a number", "str": "a string", "list": "a list", "dict": "a mapping"}[
                k.__name__
            ]
            for k in kinds
        )
        raise error(f"{key}: expected {names}, got {value!r}", d.loc(key), what)
    return float(value) if float in kinds and not isinstance(value, bool) and isinstance(value, int) else value


def _str_list(d: LocDict, key: str, what: str | None) -> list[str]:
    value = _get(d, key, list, [], what)
    for i, item in enumerate(value):
        if not isinstance(item, (str, int, float)) or isinstance(item, bool):
            raise error(f"{key}[{i}]: expected a string, got {item!r}", value.loc(i), what)
    return [str(v) for v in value]


def _str_map(d: LocDict, key: str, what: str | None) -> dict[str, str]:
    value = _get(d, key, dict, {}, what)
    out = {}
    for k, v in value.items():
        if isinstance(v, (dict, list)) or v is None:
            raise error(f"{key}.{k}: expected a scalar, got {v!r}", value.loc(k), what)
        out[str(k)] = ("true" if v else "false") if isinstance(v, bool) else str(v)
    return out


def check_module_target(module: ModuleSpec, where: Location) -> None:
    """The entry point exists: `module` importable-findable, or `command`'s program on PATH."""
    if module.module:
        try:
            found = importlib.util.find_spec(module.module) is not None
        except (ImportError, ValueError):
            found = False
        if not found:
            raise error(f"module '{module.module}' not found (python cannot import it)", where, f"modules[{module.id}]")
    elif module.command:
        program = module.command[0]
        if not (shutil.which(program) or (os.sep in program and os.access(program, os.X_OK))):
            raise error(
                f"command '{program}' not found (not on PATH, not an executable file)", where, f"modules[{module.id}]"
            )


def check_params_file(module: ModuleSpec, where: Location) -> str:
    """The parameter file exists (as given or under configs/); returns its resolved path."""
    assert module.params is not None
    resolved = resolve_config_path(module.params)
    if not resolved.is_file():
        raise error(
            f"parameter file '{module.params}' not found (also looked in configs/)",
            where,
            f"modules[{module.id}].params",
        )
    return str(resolved)


def parse_command(value: Any) -> list[str]:
    """A command as a list, or a string split like a shell would; 'python' means this interpreter."""
    cmd = shlex.split(value) if isinstance(value, str) else [str(v) for v in value]
    if cmd and cmd[0] in ("python", "python3"):
        cmd[0] = sys.executable
    return cmd


def _module(entry: Any, where: Location, defaults: LocDict, check_modules: bool) -> ModuleSpec:
    if not isinstance(entry, LocDict):
        raise error(f"each module must be a mapping with an id, got {entry!r}", where)
    _check_keys(entry, MODULE_KEYS, "module")
    if "id" not in entry:
        raise error("module without an 'id'", entry.where)
    module_id = entry["id"]
    if not isinstance(module_id, str) or not ID_PATTERN.match(module_id):
        raise error(
            f"id: {module_id!r} must be a name of letters, digits, '_' or '-' starting with a letter", entry.loc("id")
        )
    if module_id in RESERVED_IDS:
        raise error(f"id: '{module_id}' is reserved", entry.loc("id"))
    what = f"modules[{module_id}]"
    merged = defaults.copy()
    merged.update(entry)
    merged.key_where.update(entry.key_where)
    merged.where = entry.where
    has_module, has_command = merged.get("module") is not None, merged.get("command") is not None
    if has_module == has_command:
        raise error("give exactly one of 'module' (a python module of this project) or 'command'", entry.where, what)
    command = None
    if has_command:
        raw = _get(merged, "command", (list, str), None, what)
        command = parse_command(raw)
        if not command:
            raise error("command: must not be empty", merged.loc("command"), what)
    data = {
        **_plain_keys(merged, MODULE_PLAIN_KEYS),
        "id": module_id,
        "command": command,
        "args": _str_list(merged, "args", what),
        "set": plain(_get(merged, "set", dict, {}, what)),
        "env": _str_map(merged, "env", what),
        "after": _str_list(merged, "after", what),
        "depends_on": _str_list(merged, "depends_on", what),
    }
    spec: ModuleSpec = _typed(ModuleSpec, data, merged, what)
    if check_modules:
        check_module_target(spec, merged.loc("module" if has_module else "command"))
    if spec.params is not None:
        spec.params = check_params_file(spec, merged.loc("params"))
    return spec


def _build(doc: LocDict, file: Path, check_modules: bool) -> LaunchSpec:
    what = None
    defaults = _get(doc, "defaults", dict, LocDict(where=doc.where), what)
    for key in defaults:
        if key not in DEFAULTABLE_KEYS:
            raise error(
                f"defaults: '{key}' cannot have a launch-wide default (allowed: {', '.join(sorted(DEFAULTABLE_KEYS))})",
                defaults.loc(key),
            )
    settings: LaunchSettings = _typed(
        LaunchSettings, _plain_keys(doc, set(LaunchSettings.__dataclass_fields__)), doc, what
    )
    spec = LaunchSpec(
        file=file,
        name=settings.name,
        description=settings.description,
        robot=settings.robot,
        time=settings.time,
        log_dir=Path(settings.log_dir),
        env=_str_map(doc, "env", what),
        stop_timeout_s=settings.stop_timeout_s,
    )
    if settings.zenoh is not None:
        zenoh_file = resolve_config_path(settings.zenoh)
        if not zenoh_file.is_file():
            raise error(f"zenoh: config file '{doc['zenoh']}' not found (also looked in configs/)", doc.loc("zenoh"))
        spec.zenoh = str(zenoh_file)
    if doc.get("zenoh_endpoints") is not None:
        ep = _get(doc, "zenoh_endpoints", dict, None, what)
        _check_keys(ep, ENDPOINT_KEYS, "zenoh_endpoints")
        spec.endpoints = Endpoints(
            hub=_get(ep, "hub", str, None, "zenoh_endpoints"),
            listen=_str_list(ep, "listen", "zenoh_endpoints"),
            connect=_str_list(ep, "connect", "zenoh_endpoints"),
        )
        for key in ("listen", "connect"):
            for i, endpoint in enumerate(getattr(spec.endpoints, key)):
                if not re.match(r"^[a-z\-]+/.+", endpoint):
                    raise error(
                        f"{key}[{i}]: endpoint {endpoint!r} must look like tcp/HOST:PORT",
                        ep[key].loc(i),
                        "zenoh_endpoints",
                    )
    if settings.security is not None:
        # As given (absolute or from the working directory), else next to the launch file. Whether it
        # holds a keystore is checked when launching (`bushwhack security init` reads this file first).
        folder = Path(settings.security)
        candidates = [folder] if folder.is_absolute() else [folder, file.parent / folder]
        spec.security = str(next((c for c in candidates if c.exists()), file.parent / folder).resolve())
    spec.swap_allow = _str_list(doc, "swap_allow", what)
    entries = doc.get("modules")
    if not isinstance(entries, LocList) or not entries:
        raise error(
            "modules: expected a non-empty list of modules", doc.loc("modules") if "modules" in doc else doc.where
        )
    modules: list[ModuleSpec] = []
    where_of: dict[str, tuple[LocDict, Location]] = {}
    for index, entry in enumerate(entries):
        module = _module(entry, entries.loc(index), defaults, check_modules)
        if module.id in where_of:
            raise error(
                f"duplicate module id '{module.id}' (first at line {where_of[module.id][1][1]})", entry.loc("id")
            )
        modules.append(module)
        where_of[module.id] = (entry, entry.loc("id"))
    ids = {m.id for m in modules}
    for m in modules:
        entry = where_of[m.id][0]
        for key in ("after", "depends_on"):
            for dep in getattr(m, key):
                if dep not in ids:
                    raise error(f"{key}: no module '{dep}' in this launch", entry.loc(key), f"modules[{m.id}]")
                if dep == m.id:
                    raise error(f"{key}: a module cannot depend on itself", entry.loc(key), f"modules[{m.id}]")
        for dep in m.after:
            if not next(x for x in modules if x.id == dep).lockstep:
                raise error(
                    f"after: '{dep}' does not take part in lockstep (set lockstep: true on it, or use "
                    f"depends_on for start order only)",
                    entry.loc("after"),
                    f"modules[{m.id}]",
                )
        if m.after and not m.lockstep:
            raise error(
                "after: only lockstep modules wait for other modules' ticks (set lockstep: true, or use "
                "depends_on for start order only)",
                entry.loc("after"),
                f"modules[{m.id}]",
            )
    spec.modules = _start_order(modules, where_of)
    return spec


def _start_order(modules: list[ModuleSpec], where_of: dict[str, tuple[LocDict, Location]]) -> list[ModuleSpec]:
    """Dependencies first, file order otherwise; a cycle is an error."""
    done: list[ModuleSpec] = []
    placed: set[str] = set()
    remaining = list(modules)
    while remaining:
        ready = [m for m in remaining if all(d in placed for d in m.dependencies)]
        if not ready:
            cycle = remaining[0]
            raise error(
                f"dependency cycle among modules {', '.join(m.id for m in remaining)}",
                where_of[cycle.id][1],
                f"modules[{cycle.id}]",
            )
        done += ready
        placed |= {m.id for m in ready}
        remaining = [m for m in remaining if m.id not in placed]
    return done


def swap_target(old: ModuleSpec, request: dict[str, Any]) -> ModuleSpec:
    """The module a swap request asks for: the old one's id, environment and policies with a new entry
    point. It inherits the old parameter file and overrides unless `clean`; `params` replaces the file,
    `set` adds overrides on top."""
    what = f"swap {old.id}"
    where: Location = ("swap request", 0)
    module, command = request.get("module"), request.get("command")
    if (module is None) == (command is None):
        raise error("give exactly one of a module or a command", where, what)
    new = replace(
        old,
        module=module,
        command=parse_command(command) if command is not None else None,
        args=[str(a) for a in request.get("args", [])],
    )
    if request.get("clean"):
        new = replace(new, params=None, set={})
    if request.get("params"):
        new = replace(new, params=str(request["params"]))
    new = replace(new, set={**new.set, **dict(request.get("set") or {})})
    if request.get("alive_timeout_s"):
        new = replace(new, alive_timeout_s=float(request["alive_timeout_s"]))
    check_module_target(new, where)
    if new.params:
        new.params = check_params_file(new, where)
    return new
