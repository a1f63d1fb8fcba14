"""Zenoh session from a Bushwhack zenoh config (configs/zenoh/*.yaml) plus environment overrides.

Safe default: peer mode, multicast scouting off, loopback only. The first process on the machine
takes the hub endpoint; the others connect to it and gossip meshes them.

Secured (a keystore in $BW_SECURITY_DIR, see stack/security): the session presents one identity.
mTLS mode: every endpoint becomes `tls/`, no other link protocol is accepted, every link (also those
gossip opens between peers) checks the peer's certificate against the keystore's CA both ways, and the
keystore's compiled policy is the session's `access_control`. usrpwd mode: TCP links that open only
with a known user and password (admission; the per-identity rules need mTLS, see stack/security/policy.py).
"""

from __future__ import annotations

import ipaddress
import json
import logging
import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Annotated, Any, Literal

import zenoh

from stack.config import ConfigError, each, load_dataclass, matches
from stack.security.layout import ENV_IDENTITY, OPERATOR, Keystore, keystore_from_env

DEFAULT_CONFIG = "zenoh/default.yaml"
log = logging.getLogger(__name__)
ENV_CONFIG = "BW_ZENOH_CONFIG"  # path of a zenoh config file
ENV_HUB = "BW_ZENOH_HUB"  # hub endpoint override (tests use a private port)
ENV_CONNECT = "BW_ZENOH_CONNECT"  # comma-separated extra endpoints to connect to
ENV_LISTEN = "BW_ZENOH_LISTEN"  # comma-separated listen endpoints


ENDPOINT = matches(lambda ep: "/" in ep, "must look like tcp/HOST:PORT")


@dataclass
class ZenohSettings:
    mode: Literal["peer", "client", "router"] = "peer"
    hub: Annotated[str | None, ENDPOINT] = "tcp/127.0.0.1:7447"
    listen: Annotated[list[str], each(ENDPOINT)] = field(default_factory=lambda: ["tcp/127.0.0.1:0"])
    connect: Annotated[list[str], each(ENDPOINT)] = field(default_factory=list)
    multicast_scouting: bool = False
    zenoh: dict[str, Any] = field(default_factory=dict)  # raw json5 key → value passthrough
    security: Security | None = None  # from $BW_SECURITY_DIR / $BW_IDENTITY, never from the file

    def validate(self) -> None:
        if self.security is not None:
            raise ValueError("security: comes from $BW_SECURITY_DIR or a launch file's `security:`, not a zenoh file")


@dataclass(frozen=True)
class Security:
    """Which keystore secures the session and which of its identities this process presents."""

    keystore: Keystore
    identity: str


def load_settings(path: str | Path | None = None, identity: str | None = None) -> ZenohSettings:
    """Settings from a file (default configs/zenoh/default.yaml, or $BW_ZENOH_CONFIG) and env.
    With $BW_SECURITY_DIR the session is secured as `identity` ($BW_IDENTITY wins, then the argument,
    then the operator)."""
    path = path or os.environ.get(ENV_CONFIG) or DEFAULT_CONFIG
    settings = load_dataclass(ZenohSettings, path)
    if os.environ.get(ENV_HUB):
        settings = replace(settings, hub=os.environ[ENV_HUB])
    if os.environ.get(ENV_CONNECT):
        settings = replace(settings, connect=[*settings.connect, *os.environ[ENV_CONNECT].split(",")])
    if os.environ.get(ENV_LISTEN):
        settings = replace(settings, listen=os.environ[ENV_LISTEN].split(","))
    keystore = keystore_from_env()
    if keystore is not None:
        settings = replace(settings, security=Security(keystore, os.environ.get(ENV_IDENTITY) or identity or OPERATOR))
    return settings


def _tls(endpoint: str) -> str:
    return "tls/" + endpoint[4:] if endpoint.startswith("tcp/") else endpoint


def _secure(cfg: zenoh.Config, security: Security) -> None:
    """mTLS or usrpwd links plus the compiled access control; a missing file is a ConfigError."""
    ks, ident = security.keystore, security.identity
    mode, acl = ks.manifest()["mode"], ks.compiled()
    names = {n for s in acl.get("subjects", []) for n in [*s.get("cert_common_names", []), *s.get("usernames", [])]}
    if ident not in names:
        raise ConfigError(
            f"identity '{ident}' is not in the policy of {ks.root} (add it with `bushwhack security "
            f"add {ks.root} {ident}`)",
            file=ks.compiled_path,
        )
    if mode == "mtls":
        for f in (ks.ca_cert, ks.cert(ident), ks.key(ident)):
            if not f.is_file():
                raise ConfigError(
                    f"identity '{ident}': missing {f.name} (`bushwhack security add {ks.root} {ident}`)", file=f
                )
        cert, key = str(ks.cert(ident)), str(ks.key(ident))
        tls = {
            "root_ca_certificate": str(ks.ca_cert),
            "enable_mtls": True,
            "listen_certificate": cert,
            "listen_private_key": key,
            "connect_certificate": cert,
            "connect_private_key": key,
            "verify_name_on_connect": bool(ks.manifest().get("verify_name_on_connect", True)),
        }
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
        cfg.insert_json5("transport/link/protocols", json.dumps(["tls"]))
    else:
        password_file = ks.password_path(ident)
        try:
            password = password_file.read_text().strip()
        except OSError as e:
            raise ConfigError(
                f"identity '{ident}': cannot read its password ({e.strerror or e})", file=password_file
            ) from None
        cfg.insert_json5(
            "transport/auth/usrpwd",
            json.dumps({"user": ident, "password": password, "dictionary_file": str(ks.users_path)}),
        )
    cfg.insert_json5("access_control", json.dumps(acl))


def _config(settings: ZenohSettings, listen: list[str], connect: list[str]) -> zenoh.Config:
    security = settings.security
    if security is not None and security.keystore.manifest()["mode"] == "mtls":
        listen, connect = [_tls(e) for e in listen], [_tls(e) for e in connect]
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(settings.mode))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(settings.multicast_scouting))
    cfg.insert_json5("listen/endpoints", json.dumps(listen))
    cfg.insert_json5("connect/endpoints", json.dumps(connect))
    for key, value in settings.zenoh.items():
        cfg.insert_json5(key, json.dumps(value))
    if security is not None:
        _secure(cfg, security)
    return cfg


def exposed_endpoints(settings: ZenohSettings) -> list[str]:
    """The endpoints a session listens on beyond loopback (hub and listen)."""
    hub = [settings.hub] if settings.hub and settings.mode == "peer" else []
    return [e for e in [*hub, *settings.listen] if not _loopback(e)]


def exposure_warning(settings: ZenohSettings) -> str | None:
    """What a session says when its settings listen beyond loopback (None when they do not)."""
    exposed = exposed_endpoints(settings)
    if not exposed:
        return None
    unsecured = "" if settings.security else " without security: anyone who reaches it can drive the robot"
    return f"zenoh: listening beyond loopback on {', '.join(exposed)}{unsecured}"


def _loopback(endpoint: str) -> bool:
    host = endpoint.partition("/")[2].rpartition(":")[0].strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def open_session(settings: ZenohSettings | None = None, *, take_hub: bool = True) -> zenoh.Session:
    """Open a session. In peer mode with a hub: listen on the hub if it is free, else connect to it.
    Listening beyond loopback (a config that says so) is logged as a warning, naming the endpoints."""
    settings = settings or load_settings()
    warning = exposure_warning(settings)
    if warning:
        log.warning("%s", warning)
    if settings.mode == "peer" and settings.hub:
        if take_hub:
            try:
                return zenoh.open(_config(settings, [settings.hub, *settings.listen], settings.connect))
            except zenoh.ZError as e:
                if "in use" not in str(e).lower():
                    raise
        return zenoh.open(_config(settings, settings.listen, [settings.hub, *settings.connect]))
    return zenoh.open(_config(settings, settings.listen, settings.connect))
