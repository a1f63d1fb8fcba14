"""Typed configuration: YAML files → dataclasses, with errors that name the file, field and reason.

Pure (no middleware). Node parameters, world and vehicle files and launch files all load through
here, so a bad file or value fails the same clear way everywhere: `file[:line], field 'a.b': reason`.

A field declares its constraints in its type, checked by the one loader (`from_dict`):

    num_rollouts: Annotated[int, ge(1)] = 500        # or the aliases: PosInt, PosFloat, NonNegFloat, …
    tail: Annotated[float, in_range(0, 1, open_lo=True, open_hi=True)] = 0.1

Only relations between fields (beta_min <= beta_max) are left to a dataclass's `validate()`, which
raises ValueError("<field>: reason").
"""

from __future__ import annotations

import dataclasses
import math
import types
import typing
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar

import yaml

T = TypeVar("T")

REPO_ROOT = Path(__file__).resolve().parent.parent
CONFIG_DIR = REPO_ROOT / "configs"


class ConfigError(ValueError):
    """A configuration problem, located by file, field (dotted path) and line when known."""

    def __init__(self, reason: str, file: str | Path | None = None, field: str | None = None, line: int | None = None):
        self.reason, self.file, self.field, self.line = reason, file, field, line
        where = []
        if file is not None:
            where.append(f"{file}" + (f":{line}" if line is not None else ""))
        if field:
            where.append(f"field '{field}'")
        super().__init__((": ".join([", ".join(where), reason])) if where else reason)


@dataclasses.dataclass(frozen=True)
class Check:
    """A declared constraint on a configuration field (`Annotated[T, Check]`); None values pass."""

    ok: Callable[[Any], bool]
    reason: str  # what a value must be: "must be > 0"

    def problem(self, value: Any) -> str | None:
        """None if `value` passes, else the reason with the value."""
        return None if value is None or self.ok(value) else f"{self.reason}, got {value!r}"


def gt(bound: float) -> Check:
    return Check(lambda v: v > bound, f"must be > {bound}")


def ge(bound: float) -> Check:
    return Check(lambda v: v >= bound, f"must be >= {bound}")


def le(bound: float) -> Check:
    return Check(lambda v: v <= bound, f"must be <= {bound}")


def in_range(lo: float, hi: float, *, open_lo: bool = False, open_hi: bool = False) -> Check:
    """lo <= v <= hi (a bound is excluded when open): "must be in (0, 1]"."""
    return Check(
        lambda v: (lo < v if open_lo else lo <= v) and (v < hi if open_hi else v <= hi),
        f"must be in {'(' if open_lo else '['}{lo}, {hi}{')' if open_hi else ']'}",
    )


def each(check: Check) -> Check:
    """`check` on every item of a list/tuple (and on every value of a mapping)."""

    def ok(v: Any) -> bool:
        items = v.values() if isinstance(v, dict) else v
        return all(x is None or check.ok(x) for x in items)

    return Check(ok, f"every item {check.reason}")


def non_empty() -> Check:
    return Check(lambda v: len(v) > 0, "must not be empty")


def matches(predicate: Callable[[Any], bool], reason: str) -> Check:
    """Any other single-field rule, with the reason it states."""
    return Check(predicate, reason)


PosFloat = Annotated[float, gt(0)]
NonNegFloat = Annotated[float, ge(0)]
PosInt = Annotated[int, ge(1)]
NonNegInt = Annotated[int, ge(0)]
Fraction = Annotated[float, in_range(0, 1)]  # a probability or share, [0, 1]


def field_checks(cls: type) -> dict[str, list[Check]]:
    """{field name: its declared Checks} of dataclass `cls` (cached on the class)."""
    cached = cls.__dict__.get("_bw_field_checks")
    if cached is None:
        hints = typing.get_type_hints(cls, include_extras=True)
        cached = {
            name: [m for m in getattr(hint, "__metadata__", ()) if isinstance(m, Check)] for name, hint in hints.items()
        }
        cached = {name: checks for name, checks in cached.items() if checks}
        try:
            cls._bw_field_checks = cached  # type: ignore[attr-defined]
        except (AttributeError, TypeError):
            pass
    return cached


def check_config(obj: Any, file: Any = None, prefix: str = "") -> None:
    """The declared field constraints of dataclass `obj` (and of the dataclasses inside it), then its
    cross-field `validate()`; the first problem is a ConfigError naming file, field and reason."""
    fields = {f.name for f in dataclasses.fields(obj)}
    for name, checks in field_checks(type(obj)).items():
        value = getattr(obj, name)
        for check in checks:
            problem = check.problem(value)
            if problem is not None:
                raise ConfigError(problem, file=file, field=prefix + name)
    for name in fields:
        value = getattr(obj, name)
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            check_config(value, file, f"{prefix}{name}.")
    cross_check = getattr(obj, "validate", None)
    if callable(cross_check):
        try:
            cross_check()
        except ValueError as e:
            msg = str(e)
            name, sep, reason = msg.partition(":")
            if sep and name.strip() in fields:
                raise ConfigError(reason.strip(), file=file, field=prefix + name.strip()) from None
            raise ConfigError(msg, file=file, field=prefix[:-1] or None) from None


def resolve_config_path(path: str | Path) -> Path:
    """A path as given, else relative to the repository's configs/ folder."""
    p = Path(path)
    if p.exists() or p.is_absolute():
        return p
    candidate = CONFIG_DIR / p
    return candidate if candidate.exists() else p


MAX_YAML_DEPTH = 64  # nested mappings/lists; the deepest shipped file nests 5
MAX_YAML_NODES = 1_000_000  # values with every alias expanded (a billion-laughs file expands to 10^9)


def check_yaml_bounds(text: str, file: str | Path | None = None) -> None:
    """Refuse (ConfigError with the line) YAML nested deeper than MAX_YAML_DEPTH or holding more than
    MAX_YAML_NODES values once its aliases are expanded, before anything is built from it: the event
    stream is read iteratively, so neither deep nesting (a RecursionError in the composer) nor an alias
    bomb (exponential copies in whatever walks the result) gets that far. YAML syntax errors propagate."""
    sizes: dict[str, int] = {}
    stack: list[list[Any]] = []  # open collections: [anchor, expanded values so far]
    total = 0

    def add(n: int, event: Any) -> None:
        nonlocal total
        if stack:
            stack[-1][1] += n
            n = stack[-1][1]
        else:
            total += n
            n = total
        if n > MAX_YAML_NODES:
            raise ConfigError(
                f"YAML too large: over {MAX_YAML_NODES} values with its aliases expanded",
                file=file,
                line=event.start_mark.line + 1,
            )

    for event in yaml.parse(text, Loader=yaml.SafeLoader):
        if isinstance(event, (yaml.MappingStartEvent, yaml.SequenceStartEvent)):
            if len(stack) >= MAX_YAML_DEPTH:
                raise ConfigError(
                    f"YAML nested deeper than {MAX_YAML_DEPTH} levels", file=file, line=event.start_mark.line + 1
                )
            stack.append([event.anchor, 1])
        elif isinstance(event, (yaml.MappingEndEvent, yaml.SequenceEndEvent)):
            anchor, n = stack.pop()
            if anchor is not None:
                sizes[anchor] = n
            add(n, event)
        elif isinstance(event, yaml.ScalarEvent):
            if event.anchor is not None:
                sizes[event.anchor] = 1
            add(1, event)
        elif isinstance(event, yaml.AliasEvent):
            add(sizes.get(event.anchor, 1), event)  # (an undefined alias: the composer reports it)


def safe_yaml(text: str, file: str | Path | None = None) -> Any:
    """yaml.safe_load within the bounds of `check_yaml_bounds`."""
    check_yaml_bounds(text, file)
    return yaml.safe_load(text)


def load_yaml(path: str | Path) -> Any:
    """Parse a YAML file (within the bounds of `check_yaml_bounds`); syntax errors become ConfigError
    with the line."""
    p = resolve_config_path(path)
    try:
        text = p.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read file ({e.strerror or e})", file=p) from None
    try:
        return safe_yaml(text, p)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        line = mark.line + 1 if mark is not None else None
        raise ConfigError(f"invalid YAML: {getattr(e, 'problem', None) or e}", file=p, line=line) from None


def parse_override(text: str) -> tuple[str, Any]:
    """'a.b=value' → ('a.b', yaml-parsed value)."""
    if "=" not in text:
        raise ConfigError(f"override '{text}' is not of the form name=value")
    key, _, value = text.partition("=")
    return key.strip(), safe_yaml(value) if value.strip() else ""


def _coerce(tp: Any, value: Any, field: str, file: Any) -> Any:
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin is Annotated:  # constraints are checked on the built dataclass (check_config)
        return _coerce(args[0], value, field, file)
    if tp is Any:
        return value
    if origin in (typing.Union, types.UnionType):
        if value is None and type(None) in args:
            return None
        errors = []
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(a, value, field, file)
            except ConfigError as e:
                errors.append(e.reason)
        raise ConfigError("; ".join(errors) or "no matching type", file=file, field=field)
    if origin is typing.Literal:
        if value not in args:
            raise ConfigError(f"must be one of {list(args)}, got {value!r}", file=file, field=field)
        return value
    if dataclasses.is_dataclass(tp):
        if not isinstance(value, dict):
            raise ConfigError(f"expected a mapping, got {type(value).__name__}", file=file, field=field)
        return from_dict(typing.cast(type, tp), value, file=file, prefix=field + ".")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise ConfigError(f"expected a list, got {type(value).__name__}", file=file, field=field)
        inner = args[0] if args else Any
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise ConfigError(f"expected {len(args)} items, got {len(value)}", file=file, field=field)
            return tuple(_coerce(a, v, f"{field}[{i}]", file) for i, (a, v) in enumerate(zip(args, value)))
        items = [_coerce(inner, v, f"{field}[{i}]", file) for i, v in enumerate(value)]
        return items if origin is list else tuple(items)
    if origin is dict:
        if not isinstance(value, dict):
            raise ConfigError(f"expected a mapping, got {type(value).__name__}", file=file, field=field)
        vt = args[1] if len(args) == 2 else Any
        return {k: _coerce(vt, v, f"{field}.{k}", file) for k, v in value.items()}
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise ConfigError(f"expected true/false, got {value!r}", file=file, field=field)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            if isinstance(value, float) and value.is_integer():
                return int(value)
            raise ConfigError(f"expected an integer, got {value!r}", file=file, field=field)
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ConfigError(f"expected a number, got {value!r}", file=file, field=field)
        if not math.isfinite(value):
            raise ConfigError(f"must be finite, got {value!r}", file=file, field=field)
        return float(value)
    if tp is str:
        if not isinstance(value, str):
            raise ConfigError(f"expected a string, got {value!r}", file=file, field=field)
        return value
    return value


def from_dict(cls: type[T], data: dict | None, file: Any = None, prefix: str = "") -> T:
    """Build dataclass `cls` from a mapping: unknown keys, wrong types and values that break a
    declared constraint raise ConfigError; so does a ValueError from the dataclass's cross-field
    `validate(self)` (naming the field if its message starts with '<field>:').
    """
    data = data or {}
    if not isinstance(data, dict):
        raise ConfigError(f"expected a mapping, got {type(data).__name__}", file=file, field=prefix[:-1] or None)
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(typing.cast(Any, cls))}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(
            f"unknown key (known: {', '.join(sorted(fields))})", file=file, field=prefix + str(unknown[0])
        )
    kwargs = {name: _coerce(hints[name], value, prefix + name, file) for name, value in data.items()}
    try:
        obj = cls(**kwargs)
    except TypeError as e:
        raise ConfigError(str(e), file=file, field=prefix[:-1] or None) from None
    check_config(obj, file, prefix)
    return obj


def set_dotted(data: dict, key: str, value: Any) -> None:
    """data['a']['b'] = value for key 'a.b', creating mappings on the way."""
    parts = key.split(".")
    cur = data
    for part in parts[:-1]:
        nxt = cur.get(part)
        if not isinstance(nxt, dict):
            nxt = {}
            cur[part] = nxt
        cur = nxt
    cur[parts[-1]] = value


def load_dataclass(
    cls: type[T], path: str | Path | None = None, overrides: dict[str, Any] | None = None, section: str | None = None
) -> T:
    """Load `cls` from a YAML file (optionally one top-level `section` of it) plus dotted overrides."""
    data: dict = {}
    file = None
    if path is not None:
        file = resolve_config_path(path)
        loaded = load_yaml(file)
        if loaded is None:
            loaded = {}
        if not isinstance(loaded, dict):
            raise ConfigError("top level must be a mapping", file=file)
        if section is not None:
            loaded = loaded.get(section, {}) or {}
        data = dict(loaded)
    for key, value in (overrides or {}).items():
        set_dotted(data, key, value)
    return from_dict(cls, data, file=file)


def to_dict(obj: Any) -> dict:
    """Dataclass → plain dict (for metadata records and parameter listings)."""
    return dataclasses.asdict(obj)


@dataclasses.dataclass(frozen=True)
class VehicleGeometry:
    """The vehicle facts the simulator and the controller's motion model share (configs/vehicle/*.yaml)."""

    wheel_radius: float
    track_width: float
    max_wheel_speed: float

    @property
    def max_speed(self) -> float:
        return self.wheel_radius * self.max_wheel_speed


def load_vehicle_geometry(path: str | Path = "vehicle/warthog.yaml") -> VehicleGeometry:
    """Read just the shared geometry keys from a vehicle config (the rest is the simulator's)."""
    file = resolve_config_path(path)
    data = load_yaml(file)
    if not isinstance(data, dict):
        raise ConfigError("top level must be a mapping", file=file)
    out = {}
    for key in ("wheel_radius", "track_width", "max_wheel_speed"):
        if key not in data:
            raise ConfigError("missing", file=file, field=key)
        value = data[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0:
            raise ConfigError(f"must be a positive number, got {value!r}", file=file, field=key)
        out[key] = float(value)
    return VehicleGeometry(**out)
