"""Where a keystore keeps what (the one place both `bushwhack security` and the runtime read it).

No zenoh and nothing above stack.config, so the runtime's session code can use it.

    DIR/keystore.json              mode (mtls | usrpwd), identities, TLS name check
    DIR/ca/ca.pem                  the root certificate every process trusts
    DIR/ca/ca-key.pem              the CA's private key (0600; only `security init/add` need it)
    DIR/identities/<id>/cert.pem   an identity's certificate (CN = id), signed by the CA
    DIR/identities/<id>/key.pem    its private key (0600, folder 0700)
    DIR/identities/<id>/password   usrpwd mode: its password (0600)
    DIR/users.txt                  usrpwd mode: user:password lines every listening process checks (0600)
    DIR/policy.yaml                the readable, editable policy (identity → publish/subscribe/serve/call)
    DIR/access_control.json        the policy compiled to Zenoh's `access_control` section
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from stack.config import ConfigError

ENV_DIR = "BW_SECURITY_DIR"  # keystore folder: set → every session is secured
ENV_IDENTITY = "BW_IDENTITY"  # which identity this process presents (default: the node id)
OPERATOR = "operator"  # the identity of the command-line tools (param set, swap, goal, ...)
MANIFEST = "keystore.json"
POLICY = "policy.yaml"
COMPILED = "access_control.json"
USERS = "users.txt"


class KeystoreError(ConfigError):
    """A keystore problem, naming the file and the reason."""


@dataclass(frozen=True)
class Keystore:
    root: Path

    @property
    def ca_cert(self) -> Path:
        return self.root / "ca" / "ca.pem"

    @property
    def ca_key(self) -> Path:
        return self.root / "ca" / "ca-key.pem"

    @property
    def manifest_path(self) -> Path:
        return self.root / MANIFEST

    @property
    def policy_path(self) -> Path:
        return self.root / POLICY

    @property
    def compiled_path(self) -> Path:
        return self.root / COMPILED

    @property
    def users_path(self) -> Path:
        return self.root / USERS

    def identity_dir(self, identity: str) -> Path:
        return self.root / "identities" / identity

    def cert(self, identity: str) -> Path:
        return self.identity_dir(identity) / "cert.pem"

    def key(self, identity: str) -> Path:
        return self.identity_dir(identity) / "key.pem"

    def password_path(self, identity: str) -> Path:
        return self.identity_dir(identity) / "password"

    def manifest(self) -> dict[str, Any]:
        """keystore.json; a missing or broken one is a KeystoreError naming the file."""
        try:
            data = json.loads(self.manifest_path.read_text())
        except FileNotFoundError:
            raise KeystoreError(
                f"{self.manifest_path}: not a keystore (run `bushwhack security init {self.root}`)"
            ) from None
        except (OSError, ValueError) as e:
            raise KeystoreError(f"{self.manifest_path}: unreadable ({e})") from None
        if data.get("mode") not in ("mtls", "usrpwd"):
            raise KeystoreError(f"{self.manifest_path}: mode must be mtls or usrpwd, got {data.get('mode')!r}")
        return data

    def compiled(self) -> dict[str, Any]:
        try:
            return json.loads(self.compiled_path.read_text())
        except FileNotFoundError:
            raise KeystoreError(
                f"{self.compiled_path}: no compiled policy (run `bushwhack security policy {self.root}`)"
            ) from None
        except (OSError, ValueError) as e:
            raise KeystoreError(f"{self.compiled_path}: unreadable ({e})") from None


def keystore_from_env() -> Keystore | None:
    path = os.environ.get(ENV_DIR)
    return Keystore(Path(path)) if path else None
