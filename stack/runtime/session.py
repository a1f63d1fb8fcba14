"""Zenoh session from a Bushwhack zenoh config (configs/zenoh/*.yaml) plus environment overrides.

Safe default: peer mode, multicast scouting off, loopback only. The first process on the machine
takes the hub endpoint; the others connect to it and gossip meshes them.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

import zenoh

from stack.config import load_dataclass

DEFAULT_CONFIG = "zenoh/default.yaml"
ENV_CONFIG = "BW_ZENOH_CONFIG"   # path of a zenoh config file
ENV_HUB = "BW_ZENOH_HUB"         # hub endpoint override (tests use a private port)
ENV_CONNECT = "BW_ZENOH_CONNECT"  # comma-separated extra endpoints to connect to
ENV_LISTEN = "BW_ZENOH_LISTEN"   # comma-separated listen endpoints


@dataclass
class ZenohSettings:
    mode: Literal["peer", "client", "router"] = "peer"
    hub: str | None = "tcp/127.0.0.1:7447"
    listen: list[str] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: list[str] = field(default_factory=list)
    multicast_scouting: bool = False
    zenoh: dict[str, Any] = field(default_factory=dict)  # raw json5 key → value passthrough

    def validate(self) -> None:
        for ep in [*self.listen, *self.connect, *([self.hub] if self.hub else [])]:
            if "/" not in ep:
                raise ValueError(f"listen: endpoint '{ep}' must look like tcp/HOST:PORT")


def load_settings(path: str | Path | None = None) -> ZenohSettings:
    """Settings from a file (default configs/zenoh/default.yaml, or $BW_ZENOH_CONFIG) and env."""
    path = path or os.environ.get(ENV_CONFIG) or DEFAULT_CONFIG
    settings = load_dataclass(ZenohSettings, path)
    if os.environ.get(ENV_HUB):
        settings = replace(settings, hub=os.environ[ENV_HUB])
    if os.environ.get(ENV_CONNECT):
        settings = replace(settings, connect=[*settings.connect, *os.environ[ENV_CONNECT].split(",")])
    if os.environ.get(ENV_LISTEN):
        settings = replace(settings, listen=os.environ[ENV_LISTEN].split(","))
    return settings


def _config(settings: ZenohSettings, listen: list[str], connect: list[str]) -> zenoh.Config:
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.mode))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    for key, value in settings.zenoh.items():
        cfg.insert_json5(key, json.dumps(value))
    return cfg


def open_session(settings: ZenohSettings | None = None, *, take_hub: bool = True) -> zenoh.Session:
    """Open a session. In peer mode with a hub: listen on the hub if it is free, else connect to it."""
    settings = settings or load_settings()
    if settings.mode == "peer" and settings.hub:
        if take_hub:
            try:
                return zenoh.open(_config(settings, [settings.hub, *settings.listen], settings.connect))
            except zenoh.ZError as e:
                if "in use" not in str(e).lower():
                    raise
        return zenoh.open(_config(settings, settings.listen, [settings.hub, *settings.connect]))
    return zenoh.open(_config(settings, settings.listen, settings.connect))
