"""YAML with locations: every mapping and list remembers the file and line of each entry.

Launch-file errors must name the file and line of the offending key, also after includes have merged
several files, so values are read from the composed YAML node tree (yaml's node marks), not from
`yaml.safe_load`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from stack.config import ConfigError, check_yaml_bounds

Location = tuple[str, int]


class LocDict(dict):
    """A mapping that knows where it and each of its keys were written."""

    def __init__(self, *args: Any, where: Location = ("?", 0), **kwargs: Any):
        super().__init__(*args, **kwargs)
        self.where = where
        self.key_where: dict[str, Location] = {}

    def loc(self, key: str | None = None) -> Location:
        return self.key_where.get(key, self.where) if key is not None else self.where

    def copy(self) -> LocDict:
        out = LocDict(self, where=self.where)
        out.key_where = dict(self.key_where)
        return out


class LocList(list):
    """A list that knows where it and each of its items were written."""

    def __init__(self, *args: Any, where: Location = ("?", 0)):
        super().__init__(*args)
        self.where = where
        self.item_where: list[Location] = []

    def loc(self, index: int | None = None) -> Location:
        if index is not None and 0 <= index < len(self.item_where):
            return self.item_where[index]
        return self.where


def error(reason: str, where: Location, field: str | None = None) -> ConfigError:
    """A ConfigError located at `where` (file, line)."""
    file, line = where
    return ConfigError(reason, file=file, field=field, line=line or None)


def load_located(path: Path) -> Any:
    """Parse one YAML document into LocDict/LocList/scalars; syntax errors carry file and line."""
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"cannot read launch file ({e.strerror or e})", file=path) from None
    loader = yaml.SafeLoader(text)
    try:
        check_yaml_bounds(text, path)  # before composing: no alias bomb, no nesting beyond the composer's stack
        node = loader.get_single_node()
        return _convert(node, loader, str(path)) if node is not None else None
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None) or getattr(e, "context_mark", None)
        reason = getattr(e, "problem", None) or str(e)
        raise ConfigError(f"invalid YAML: {reason}", file=path, line=mark.line + 1 if mark else None) from None
    finally:
        loader.dispose()


def _convert(node: yaml.Node, loader: yaml.SafeLoader, file: str) -> Any:
    where = (file, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        out = LocDict(where=where)
        for key_node, value_node in node.value:
            key = loader.construct_object(key_node, deep=True)
            key_where = (file, key_node.start_mark.line + 1)
            if not isinstance(key, str):
                raise error(f"keys must be strings, got {key!r}", key_where)
            if key in out:
                raise error(f"duplicate key '{key}' (first at line {out.key_where[key][1]})", key_where)
            out[key] = _convert(value_node, loader, file)
            out.key_where[key] = key_where
        return out
    if isinstance(node, yaml.SequenceNode):
        out_list = LocList(where=where)
        for item in node.value:
            out_list.append(_convert(item, loader, file))
            out_list.item_where.append((file, item.start_mark.line + 1))
        return out_list
    return loader.construct_object(node, deep=True)


def plain(value: Any) -> Any:
    """LocDict/LocList → dict/list (for values handed to other code, e.g. parameter overrides)."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list):
        return [plain(v) for v in value]
    return value
