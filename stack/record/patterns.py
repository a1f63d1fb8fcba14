"""Topic selection shared by the recorder, the player and the log tools (pure, no middleware).

A pattern is a shell-style glob (`*`, `?`, `[...]`; `*` also crosses `/`) matched against the topic
path after the namespace (`sim/speed`, `mapping/log`) or, when it starts with `bw/`, against the
whole key expression (`bw/warthog/sim/*`). Zenoh's `**` works too (it is just a `*`).
"""

from __future__ import annotations

from collections.abc import Iterable
from fnmatch import fnmatchcase

from stack.msgs.catalog import PREFIX


def topic_path(key: str) -> str:
    """'bw/warthog/sim/speed' → 'sim/speed'; any other key is returned as it is."""
    parts = key.split("/", 2)
    if len(parts) == 3 and parts[0] == PREFIX:
        return parts[2]
    return key


def key_robot(key: str) -> str | None:
    """'bw/warthog/sim/speed' → 'warthog'."""
    parts = key.split("/", 2)
    return parts[1] if len(parts) == 3 and parts[0] == PREFIX else None


def matches(pattern: str, key: str) -> bool:
    target = key if pattern.startswith(f"{PREFIX}/") else topic_path(key)
    return fnmatchcase(target, pattern)


class TopicFilter:
    """include (empty = everything) minus exclude; answers are cached per key (hot path)."""

    def __init__(self, include: Iterable[str] = (), exclude: Iterable[str] = ()):
        self.include = [p for p in include if p]
        self.exclude = [p for p in exclude if p]
        self._cache: dict[str, bool] = {}

    def __call__(self, key: str) -> bool:
        hit = self._cache.get(key)
        if hit is None:
            hit = (not self.include or any(matches(p, key) for p in self.include)) and not any(
                matches(p, key) for p in self.exclude
            )
            self._cache[key] = hit
        return hit

    def __repr__(self) -> str:
        return f"TopicFilter(include={self.include}, exclude={self.exclude})"


def parse_remap(spec: str) -> tuple[str, str]:
    """'bw/warthog:bw/other' (or the short 'warthog:other') → key prefixes ('bw/warthog/', 'bw/other/')."""
    src, sep, dst = spec.partition(":")
    if not sep or not src or not dst:
        raise ValueError(f"remap '{spec}' is not of the form FROM:TO (e.g. bw/warthog:bw/other)")

    def prefix(p: str) -> str:
        p = p if p.startswith(f"{PREFIX}/") else f"{PREFIX}/{p}"
        return p.rstrip("/") + "/"

    return prefix(src), prefix(dst)


def remap_key(key: str, remaps: list[tuple[str, str]]) -> str:
    """Apply the first matching prefix remap."""
    for src, dst in remaps:
        if key.startswith(src):
            return dst + key[len(src) :]
    return key
