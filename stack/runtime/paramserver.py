"""A node's parameter service: read at <node>/@param, set at <node>/@param/set, every change an event.

Reading is answered on the transport's thread (it only reads the current values); setting runs on
the node's worker, like every handler, so a change never races the node's own work. A change is
validated by the ParamSet, then the node's hook may still refuse it (rolled back); an accepted change
is published as bushwhack.ParamEvent.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

from stack.msgs import bushwhack_pb2 as bw
from stack.runtime.keys import PARAM, PARAM_SET
from stack.runtime.params import ParamSet, to_json
from stack.runtime.transport import Handle, Query, Transport, reply_json

if TYPE_CHECKING:
    from stack.runtime.node import Node


def reason_of(e: Exception) -> str:
    """The text of an error; a KeyError's str() is the repr of its message (quotes added), so take the
    message itself rather than stripping quotes (that ate the closing quote of "got 'NaN'")."""
    return str(e.args[0]) if isinstance(e, KeyError) and e.args else str(e)


class ParamServer:
    def __init__(
        self,
        params: ParamSet,
        node: str,
        *,
        publish_event: Callable[[bw.ParamEvent], Any],
        now_ns: Callable[[], int],
        on_change: Callable[[str, Any, Any], None],
        log: logging.Logger,
    ):
        """`on_change(name, old, new)` may raise ValueError to refuse a change."""
        self.params, self.node, self.publish_event = params, node, publish_event
        self.now_ns, self.on_change, self.log = now_ns, on_change, log

    @classmethod
    def for_node(cls, node: Node) -> ParamServer:
        """`node`'s parameter server: its ParamSet and on_param_change hook, served on its transport."""
        server = cls(
            node.params,
            node.name,
            publish_event=node.publisher(f"{node.name}/param_event").publish,
            now_ns=node.now_ns,
            on_change=node.on_param_change,
            log=node.log,
        )
        for handle in server.serve(node.transport, node.key, node.submit):
            node.own(handle)
        return server

    def serve(
        self, transport: Transport, key: Callable[[str], str], submit: Callable[[Callable[[], None]], None]
    ) -> list[Handle]:
        """Declare the two queryables; `submit` runs a set on the node's worker."""
        return [
            transport.queryable(key(f"{self.node}/{PARAM}"), self.on_query),
            transport.queryable(key(f"{self.node}/{PARAM_SET}"), lambda q: submit(lambda: self.on_set_query(q))),
        ]

    def set(self, name: str, value: Any, source: str = "local") -> tuple[bool, str]:
        """Validate, apply, run the hook and publish the event. Returns (ok, reason)."""
        try:
            new, old = self.params.propose(name, value)
        except (KeyError, ValueError) as e:
            return False, reason_of(e)
        previous = self.params.values
        self.params.commit(new)
        new_value = self.params.get(name)
        try:
            self.on_change(name, old, new_value)
        except ValueError as e:
            self.params.commit(previous)
            return False, str(e)
        self.publish_event(
            bw.ParamEvent(
                stamp_ns=self.now_ns(),
                node=self.node,
                name=name,
                old_value_json=to_json(old),
                new_value_json=to_json(new_value),
                source=source,
            )
        )
        self.log.info("parameter %s: %s -> %s (%s)", name, to_json(old), to_json(new_value), source)
        return True, ""

    def on_query(self, query: Query) -> None:  # transport thread: reads only
        params = query.parameters
        op = params.get("op", "list")
        if op in ("list", "get"):
            try:
                body = (
                    {"ok": True, "node": self.node, "params": self.params.as_dict()}
                    if op == "list"
                    else {
                        "ok": True,
                        "node": self.node,
                        "name": params.get("name", ""),
                        "value": self.params.get(params.get("name", "")),
                    }
                )
            except KeyError as e:
                body = {"ok": False, "error": reason_of(e)}
            reply_json(query, body)
            return
        reply_json(
            query,
            {"ok": False, "error": f"op '{op}': {PARAM} lists and gets; set through {self.node}/{PARAM_SET}?name=NAME"},
        )

    def on_set_query(self, query: Query) -> None:  # worker
        params = query.parameters
        name = params.get("name", "")
        try:
            value = json.loads(query.payload if query.payload is not None else b"null")
        except ValueError as e:
            reply_json(query, {"ok": False, "error": f"value is not JSON: {e}"})
            return
        ok, reason = self.set(name, value, source=params.get("source", "service"))
        reply_json(
            query,
            {
                "ok": ok,
                "node": self.node,
                "name": name,
                **({"value": self.params.get(name)} if ok else {"error": reason}),
            },
        )


def answer_json(query: Query, handler: Callable[[dict], dict]) -> None:
    """A JSON service call: the request body to `handler`, its dict (or the error it raised) back."""
    try:
        request = json.loads(query.payload) if query.payload is not None else {}
        reply = handler(request)
    except Exception as e:
        reply = {"ok": False, "error": f"{type(e).__name__}: {e}"}
    reply_json(query, reply)
