"""A node's typed parameter set: a dataclass loaded from YAML + overrides, changed at runtime.

Pure (no zenoh): the Node exposes it through a queryable. A change is validated by rebuilding the
dataclass (types, ranges via `validate()`), so an invalid value is rejected with the reason and the
running values stay untouched.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Any, Generic, TypeVar, cast

from stack.config import ConfigError, from_dict, load_dataclass, set_dotted, to_dict

P = TypeVar("P")


@dataclasses.dataclass
class NoParams:
    """For nodes without parameters."""


class ParamSet(Generic[P]):
    def __init__(
        self,
        cls: type[P],
        path: str | Path | None = None,
        overrides: dict[str, Any] | None = None,
        section: str | None = None,
    ):
        self.cls = cls
        self.path = path
        self.values: P = load_dataclass(cls, path, overrides, section)

    def as_dict(self) -> dict[str, Any]:
        return to_dict(self.values)

    def names(self) -> list[str]:
        return [f.name for f in dataclasses.fields(cast(Any, self.cls))]

    def get(self, name: str) -> Any:
        """A parameter by name; nested parameter groups by dotted name ('grid.resolution')."""
        value: Any = self.as_dict()
        for part in name.split("."):
            if not isinstance(value, dict) or part not in value:
                raise KeyError(f"no parameter '{name}' (known: {', '.join(self.names())})")
            value = value[part]
        return value

    def propose(self, name: str, value: Any) -> tuple[P, Any]:
        """Validate a change; return (new values, old value). Raises ConfigError/KeyError with the reason."""
        old = self.get(name)
        data = self.as_dict()
        set_dotted(data, name, value)
        new = from_dict(self.cls, data, file=f"parameter set of {self.cls.__name__}")
        return new, old

    def commit(self, values: P) -> None:
        self.values = values


def to_json(value: Any) -> str:
    return json.dumps(value, default=str)


__all__ = ["ConfigError", "NoParams", "ParamSet", "to_json"]
