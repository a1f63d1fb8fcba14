"""Node parameters ⇄ Foxglove parameters, for the Foxglove bridge.

Foxglove's parameter panel shows a flat list of named values. Each running node's parameter set
(the runtime's parameter service) is flattened to `<node>.<name>` leaves — `speedmap.beta`,
`mapping.grid.resolution` — and a value set in the panel goes back through the same service, so it
is validated by the node and recorded as a ParamEvent like any other change.

ParamRelay keeps a cache the server's callbacks answer from at once, and does every Zenoh query
on a thread of its own: neither the SDK's callback threads nor the bridge's worker wait on a node.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
from collections.abc import Callable
from typing import Any

from stack.runtime.client import GraphClient, ServiceError

Publish = Callable[[dict[str, Any]], None]  # {full name: value} → push to the Foxglove clients
Report = Callable[[str], None]  # a refused or failed change, for the user to see


def flatten(params: dict[str, Any], prefix: str = "") -> dict[str, Any]:
    """{'grid': {'resolution': 0.4}, 'beta': 0.5} → {'grid.resolution': 0.4, 'beta': 0.5}."""
    out: dict[str, Any] = {}
    for name, value in params.items():
        full = f"{prefix}{name}"
        if isinstance(value, dict) and value:
            out.update(flatten(value, full + "."))
        else:
            out[full] = value
    return out


def _leaves(name: str, value: Any) -> dict[str, Any]:
    """One parameter's value as flat leaves (a parameter group becomes one entry per member)."""
    return flatten({name: value}) if isinstance(value, dict) and value else {name: value}


def split_name(full_name: str) -> tuple[str, str]:
    """'speedmap.beta' → ('speedmap', 'beta'); 'mapping.grid.resolution' → ('mapping', 'grid.resolution')."""
    node, dot, name = full_name.partition(".")
    if not node or not dot or not name:
        raise ValueError(f"parameter '{full_name}' is not of the form <node>.<name> (e.g. speedmap.beta)")
    return node, name


def coerce_like(current: Any, value: Any) -> Any:
    """A value from the panel in the type the node has now: 1 → 1.0 for a float parameter, '0.3' → 0.3.

    Foxglove sends a whole number typed as a float without a fraction, and text fields as strings;
    the node's parameter set checks types strictly, so match them here. Anything else passes as is.
    """
    if isinstance(value, str) and not isinstance(current, str):
        try:
            value = json.loads(value)
        except ValueError:
            return value
    if isinstance(current, bool) or isinstance(value, bool):
        return value
    if isinstance(current, float) and isinstance(value, int):
        return float(value)
    if isinstance(current, int) and isinstance(value, float) and value.is_integer():
        return int(value)
    return value


class ParamRelay:
    """Cache of every node's parameters plus a thread that lists and sets them over Zenoh."""

    def __init__(
        self,
        robot: str,
        own_node: str,
        zenoh_config: str | None,
        publish: Publish,
        report: Report,
        refresh_s: float = 3.0,
        timeout_s: float = 2.0,
        log: logging.Logger | None = None,
    ):
        self.robot, self.own_node = robot, own_node
        self.zenoh_config = zenoh_config
        self.publish, self.report = publish, report
        self.refresh_s, self.timeout_s = refresh_s, timeout_s
        self.log = log or logging.getLogger("bw.foxglove.params")
        self._values: dict[str, Any] = {}
        self._lock = threading.Lock()
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._refresh_queued = threading.Event()  # one pending refresh is enough (nodes start in bursts)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="foxglove-params", daemon=True)

    # ----- called from any thread (SDK callbacks, the node's worker) ----------------------------
    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        self._jobs.put(("stop", None))
        self._thread.join(self.timeout_s + 1.0)

    def values(self, names: list[str] | None = None) -> dict[str, Any]:
        """Cached values: all of them, or those of `names` that are known."""
        with self._lock:
            if not names:
                return dict(self._values)
            return {n: self._values[n] for n in names if n in self._values}

    def request_set(self, full_name: str, value: Any) -> Any:
        """Queue a change; returns the value as it will be sent (coerced to the parameter's type)."""
        with self._lock:
            current = self._values.get(full_name)
        coerced = coerce_like(current, value)
        self._jobs.put(("set", (full_name, coerced)))
        return coerced

    def request_refresh(self) -> None:
        if not self._refresh_queued.is_set():
            self._refresh_queued.set()
            self._jobs.put(("refresh", None))

    def on_param_event(self, node: str, name: str, new_value_json: str) -> None:
        """A node announced an accepted change (its param_event topic): update and push it."""
        try:
            value = json.loads(new_value_json)
        except ValueError:
            return
        changed = self._merge(node, _leaves(name, value))
        if changed:
            self.publish(changed)

    # ----- the relay thread -----------------------------------------------------------------------
    def _run(self) -> None:
        try:
            client = GraphClient(self.robot, self.zenoh_config, identity=self.own_node)  # the bridge's identity
        except Exception as e:  # no session: parameters are unavailable, the relay of topics goes on
            self.log.error("parameters unavailable: cannot open a Zenoh session (%s)", e)
            return
        try:
            self._refresh(client)
            while not self._stop.is_set():
                try:
                    kind, arg = self._jobs.get(timeout=self.refresh_s)
                except queue.Empty:
                    kind, arg = "refresh", None
                if kind == "stop":
                    break
                if kind == "set":
                    self._set(client, *arg)
                else:
                    self._refresh(client)
        finally:
            client.close()

    def _merge(self, node: str, params: dict[str, Any], replace: bool = False) -> dict[str, Any]:
        """Store `params` of `node`; returns the entries that changed."""
        prefix = f"{node}."
        fresh = {prefix + k: v for k, v in params.items()}
        with self._lock:
            changed = {k: v for k, v in fresh.items() if k not in self._values or self._values[k] != v}
            if replace:
                for k in [k for k in self._values if k.startswith(prefix) and k not in fresh]:
                    del self._values[k]
            self._values.update(fresh)
        return changed

    def _refresh(self, client: GraphClient) -> None:
        self._refresh_queued.clear()
        try:
            nodes = [n for n in client.alive(0.5) if n != self.own_node]
        except Exception as e:
            self.log.warning("parameters: cannot list nodes (%s)", e)
            return
        changed: dict[str, Any] = {}
        for node in nodes:
            try:
                reply = client.param_list(node, timeout_s=self.timeout_s)
            except ServiceError:
                continue  # gone or busy: try again next round
            if reply.get("ok"):
                changed.update(self._merge(node, flatten(reply.get("params", {})), replace=True))
        with self._lock:
            for k in [k for k in self._values if k.split(".", 1)[0] not in nodes]:
                del self._values[k]  # a node that left takes its parameters with it
        if changed:
            self.publish(changed)

    def _set(self, client: GraphClient, full_name: str, value: Any) -> None:
        try:
            node, name = split_name(full_name)
            reply = client.param_set(node, name, value, timeout_s=self.timeout_s, source="foxglove")
        except (ValueError, ServiceError) as e:
            reply = {"ok": False, "error": str(e)}
        if reply.get("ok"):
            accepted = _leaves(name, reply.get("value", value))
            self._merge(node, accepted)
            self.publish({f"{node}.{k}": v for k, v in accepted.items()})
            return
        self.report(f"{full_name} = {json.dumps(value)} refused: {reply.get('error', 'no reason given')}")
        with self._lock:  # the panel shows what the node really has
            current = {full_name: self._values[full_name]} if full_name in self._values else {}
        if current:
            self.publish(current)
