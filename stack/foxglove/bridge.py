"""Foxglove bridge: the live stack in Foxglove, over the Foxglove WebSocket protocol (foxglove-sdk).

Relays every message of the robot's namespace (`bw/<robot>/**`) as it is — the protobuf payload with
its FileDescriptorSet schema — on a channel named by the full key, the same topic name the MCAP
recorder writes, so one layout opens a live run and a recorded log alike. A channel is created the
first time its key is heard, one per topic: in the type the topic catalog gives it (else the first
type heard); a message in another encoding is not relayed (reported once per key and encoding), so
a stray publisher can neither multiply the channels nor flip a topic's type under the viewer.
Every Foxglove-family viewer connects: the public port negotiates `foxglove.websocket.v1` as well
as the SDK's own `foxglove.sdk.v1`/`v1.1` (stack.foxglove.protocols.ProtocolFront). The sim clock is
broadcast as the server time (Foxglove's timeline follows sim time in lockstep); every node's
parameters are listed and settable from Foxglove's parameter panel through the runtime's parameter
service; the mission goal is added as a scene entity (`bw/<robot>/<bridge>/goal_marker`, published
on Zenoh too, so the recorder keeps it).

    bushwhack view [--robot R] [--host 127.0.0.1] [--port 8765]
    python -m stack.foxglove.bridge [--robot R] [--host H] [--port P] [--set name=value ...]

The SDK serves clients on threads of its own; parameter queries run on the ParamRelay thread, so
the node's worker only hands bytes to the SDK and never waits on the network.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from typing import Annotated, Any

import foxglove
from foxglove import Parameter, Schema, StatusLevel
from foxglove.websocket import Capability, ChannelView, Client, ServerListener
from google.protobuf.message import DecodeError, Message

from stack.config import ConfigError, PosFloat, PosInt, ge, in_range, non_empty
from stack.foxglove.markers import goal_marker
from stack.foxglove.params import ParamRelay
from stack.foxglove.protocols import PREFERENCE, ProtocolFront
from stack.msgs import bushwhack_pb2 as bw
from stack.msgs import encoding_for, file_descriptor_set, message_class, type_from_encoding
from stack.msgs.catalog import lookup_topic, split_key
from stack.record.patterns import TopicFilter
from stack.runtime.main import node_main
from stack.runtime.node import Node, Received
from stack.security.layout import keystore_from_env

DEFAULT_PARAMS = "foxglove/bridge.yaml"
GOAL_MARKER_TOPIC = "goal_marker"
SUBPROTOCOLS = PREFERENCE  # foxglove.sdk.v1, foxglove.websocket.v1, foxglove.sdk.v1.1, on the one port
OTHER_TIME_BASE_NS = 10 * 10**9  # a stamp this far from the sim clock is wall time, not sim time


@dataclasses.dataclass
class BridgeParams:
    host: Annotated[str, non_empty()] = "127.0.0.1"  # listen address; loopback unless a config says otherwise
    port: Annotated[int, in_range(0, 65535)] = 8765  # 0 = any free port (logged)
    exclude: list[str] = dataclasses.field(default_factory=list)  # topic patterns not relayed
    goal_marker: bool = True  # add mission/goal as a SceneUpdate (bw/<robot>/<bridge>/goal_marker)
    param_refresh_s: PosFloat = 3.0  # how often the parameter list of every node is re-read
    param_timeout_s: PosFloat = 2.0  # one parameter query to a node
    message_backlog: PosInt = 1024  # per Foxglove client: oldest messages dropped past this
    queue_depth: Annotated[int, ge(16)] = 8192  # messages the subscription may hold for the worker
    progress_period_s: float = 10.0  # a progress line in the log this often; 0 = never
    allow_params: bool = False  # secured stack: Foxglove may set parameters only with this (--allow-params)


def to_parameter(name: str, value: Any) -> Parameter:
    """A Foxglove parameter from a plain value (None = unset)."""
    return Parameter(name) if value is None else Parameter(name, value=value)


class _Listener(ServerListener):
    """The SDK's callbacks (its threads): answered from the cache, changes queued to the relay."""

    def __init__(self, bridge: FoxgloveBridge):
        self.bridge = bridge

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.subscriptions += 1

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        self.bridge.subscriptions = max(0, self.bridge.subscriptions - 1)

    def on_get_parameters(
        self, client: Client, param_names: list[str], request_id: str | None = None
    ) -> list[Parameter]:
        return _parameters(self.bridge.params_relay.values(param_names))

    def on_set_parameters(
        self, client: Client, parameters: list[Parameter], request_id: str | None = None
    ) -> list[Parameter]:
        # The reply goes out at once with the requested values (as Foxglove itself assumes); the
        # node's answer follows as a parameter update: the accepted value, or the old one + a status.
        if not self.bridge.may_set_params:
            self.bridge._report(
                "parameter changes from Foxglove are off (the bridge is read-only under security; "
                "start it with --allow-params)"
            )
            return _parameters(self.bridge.params_relay.values([p.name for p in parameters]))
        sent = {}
        for p in parameters:
            value = p.get_value()
            if value is not None:
                sent[p.name] = self.bridge.params_relay.request_set(p.name, value)
        return _parameters(sent)


def _parameters(values: dict[str, Any]) -> list[Parameter]:
    out = []
    for name, value in sorted(values.items()):
        try:
            out.append(to_parameter(name, value))
        except (TypeError, ValueError):
            continue  # a value Foxglove cannot carry (none of ours so far) is left out, not fatal
    return out


class FoxgloveBridge(Node):
    """Serves the namespace to Foxglove: topics, sim time, parameters, goal marker."""

    module = "viewer"
    Params = BridgeParams

    def __init__(
        self, name: str | None = None, *, params_file: str | None = None, lockstep: bool | None = None, **kwargs: Any
    ):
        self.zenoh_config_path = kwargs.get("zenoh_config")
        # A viewer never takes part in lockstep: it must not hold the simulator back.
        try:
            super().__init__(name, params_file=params_file or DEFAULT_PARAMS, lockstep=False, **kwargs)
        except ConfigError:
            session = getattr(self, "session", None)
            if session is not None:  # the port was refused after the session opened
                session.close()
            raise

    def setup(self) -> None:
        p = self.p
        self.context = foxglove.Context()
        self.channels: dict[str, tuple[str, foxglove.Channel]] = {}  # key → (encoding, channel)
        self.not_relayed: set[tuple[str, str]] = set()
        self.dropped = 0  # messages not relayed: an encoding Foxglove cannot decode, or not the topic's
        self.schemas: dict[str, Schema] = {}
        self.filter = TopicFilter([], p.exclude)
        self.relayed = 0
        self.subscriptions = 0
        self.clock_ns: int | None = None
        self.clock_key = self.key("sim/clock")
        # Under security the bridge is read-only unless allow_params: its identity may not set parameters.
        self.may_set_params = p.allow_params or keystore_from_env() is None
        self.params_relay = ParamRelay(
            self.robot,
            self.name,
            self.zenoh_config_path,
            self._publish_params,
            self._report,
            p.param_refresh_s,
            p.param_timeout_s,
            self.log,
        )
        self.front: ProtocolFront | None = None
        try:  # the SDK on a loopback port of its own; the front takes the public one
            self.server = foxglove.start_server(
                name=f"bushwhack {self.robot}",
                host="127.0.0.1",
                port=0,
                capabilities=[Capability.Parameters, Capability.Time],
                server_listener=_Listener(self),
                supported_encodings=["protobuf", "json"],
                context=self.context,
                message_backlog_size=p.message_backlog,
            )
            self.front = ProtocolFront(p.host, p.port, self.server.port, self.log)
        except Exception as e:  # the SDK and the OS raise their own error types (port in use, bad address)
            if getattr(self, "server", None) is not None:
                self.server.stop()
            raise ConfigError(f"cannot serve Foxglove on {p.host}:{p.port}: {e}", field="port") from None
        self.port = self.front.port
        self.subscribe(f"bw/{self.robot}/**", self.on_message, raw=True, queue="fifo", depth=p.queue_depth)
        if p.goal_marker:
            self.marker_pub = self.raw_publisher(
                self.key(f"{self.name}/{GOAL_MARKER_TOPIC}"), encoding_for("foxglove.SceneUpdate")
            )
            self.subscribe("mission/goal", self.on_goal)
        self.watch_alive(lambda node, alive: self.params_relay.request_refresh())
        self.every(0.25, self._broadcast_wall_time)
        if p.progress_period_s > 0:
            self.every(p.progress_period_s, self._progress)
        self.params_relay.start()
        if p.host not in ("127.0.0.1", "localhost", "::1"):
            self.log.warning(
                "Foxglove server on %s: reachable from the network, with no authentication "
                "(anyone who connects can change node parameters)",
                p.host,
            )
        self.log.info(
            "Foxglove: open a connection to ws://%s:%d (Foxglove WebSocket: %s), robot '%s'; "
            "layout: bushwhack view --robot %s --write-layout FILE",
            p.host,
            self.port,
            ", ".join(SUBPROTOCOLS),
            self.robot,
            self.robot,
        )

    # ----- topics ----------------------------------------------------------------------------------
    def on_message(self, payload: bytes, info: Received) -> None:
        """Relay one message (worker thread): create its channel on first sight, then log it."""
        key = info.key
        stamp = info.header.stamp_ns if info.header is not None else None
        if key == self.clock_key:
            self._on_clock(payload, stamp)
        elif key.endswith("/param_event"):
            self._on_param_event(payload)
        entry = self.channels.get(key)
        if entry is None:
            channel = self._open_channel(key, info.encoding)
        elif entry[0] != info.encoding:
            self._skip(key, info.encoding, f"the channel carries '{entry[0]}'")
            channel = None
        else:
            channel = entry[1]
        if channel is None:
            self.dropped += 1
            return
        channel.log(payload, log_time=self._log_time(stamp, info.receipt_ns))
        self.relayed += 1

    def _log_time(self, stamp: int | None, receipt_ns: int) -> int:
        """The message's own stamp, on the timeline Foxglove shows: the sim clock when there is one.

        With a sim clock, a stamp in another time base (wall-clock nodes in a lockstep run: recorder,
        launcher) is placed at the current sim time, so that it shows up beside the sim data.
        """
        if self.clock_ns is None:
            return stamp if stamp is not None and stamp > 0 else receipt_ns
        if stamp is None or abs(stamp - self.clock_ns) > OTHER_TIME_BASE_NS:
            return self.clock_ns
        return stamp

    def _open_channel(self, key: str, encoding: str) -> foxglove.Channel | None:
        if (key, encoding) in self.not_relayed or not self.filter(key):
            return None
        expected = _catalog_encoding(key)
        if expected is not None and encoding != expected:
            self._skip(key, encoding, f"the topic catalog gives it '{expected}'")
            return None
        type_name = type_from_encoding(encoding)
        if type_name is not None:
            try:
                schema = self._schema(type_name)
            except KeyError:
                self._skip(key, encoding, f"unknown protobuf type '{type_name}'")
                return None
            channel = foxglove.Channel(key, message_encoding="protobuf", schema=schema, context=self.context)
        elif encoding.startswith("application/json"):
            channel = foxglove.Channel(key, message_encoding="json", context=self.context)
        else:
            self._skip(key, encoding, "Foxglove decodes protobuf or JSON only")
            return None
        self.channels[key] = (encoding, channel)
        self.log.debug("channel %s (%s)", key, type_name or encoding)
        return channel

    def _schema(self, type_name: str) -> Schema:
        schema = self.schemas.get(type_name)
        if schema is None:
            data = file_descriptor_set(message_class(type_name))
            schema = self.schemas[type_name] = Schema(name=type_name, encoding="protobuf", data=data)
        return schema

    def _skip(self, key: str, encoding: str, reason: str) -> None:
        if (key, encoding) not in self.not_relayed:  # once per key and encoding: a flood logs one line
            self.not_relayed.add((key, encoding))
            self.log.info("not relayed: %s (encoding '%s'): %s", key, encoding, reason)
        return None

    # ----- time --------------------------------------------------------------------------------------
    def _on_clock(self, payload: bytes, stamp: int | None) -> None:
        clock = _decode(bw.Clock, payload)
        now = clock.stamp_ns if clock is not None else stamp
        if now is not None:
            self.clock_ns = now
            self.server.broadcast_time(now)

    def _broadcast_wall_time(self) -> None:
        """No sim clock (yet): the server time is the wall clock, the time base of the stamps then."""
        if self.clock_ns is None:
            self.server.broadcast_time(time.time_ns())

    # ----- goal marker ---------------------------------------------------------------------------
    def on_goal(self, msg: bw.Goal, info: Received) -> None:
        self.marker_pub.publish_bytes(goal_marker(msg).SerializeToString(), msg.stamp_ns or None)

    # ----- parameters ------------------------------------------------------------------------------
    def _on_param_event(self, payload: bytes) -> None:
        event = _decode(bw.ParamEvent, payload)
        if event is not None and event.node and event.node != self.name:
            self.params_relay.on_param_event(event.node, event.name, event.new_value_json)

    def _publish_params(self, values: dict[str, Any]) -> None:
        params = _parameters(values)
        if params:
            self.server.publish_parameter_values(params)

    def _report(self, message: str) -> None:
        self.log.warning("%s", message)
        self.server.publish_status(message, StatusLevel.Warning)

    # ----- lifecycle -------------------------------------------------------------------------------
    def _progress(self) -> None:
        self.log.info(
            "relaying %d topics (%d messages so far, %d not relayed), %d subscriptions, %d parameters; "
            "clients by subprotocol %s",
            len(self.channels),
            self.relayed,
            self.dropped,
            self.subscriptions,
            len(self.params_relay.values()),
            self.front.clients if self.front else {},
        )

    def on_shutdown(self) -> None:
        self.params_relay.stop()
        if self.front is not None:
            self.front.stop()
        for _, channel in self.channels.values():
            channel.close()
        self.server.stop()


def _catalog_encoding(key: str) -> str | None:
    """The encoding the topic catalog gives a key (None: not a catalogued topic)."""
    parts = split_key(key)
    if parts is None:
        return None
    try:
        return encoding_for(lookup_topic(parts[1]).type)
    except KeyError:
        return None


def _decode(cls: type[Message], payload: bytes) -> Any:
    msg = cls()
    try:
        msg.ParseFromString(payload)
    except DecodeError:
        return None
    return msg


# ----- command line ------------------------------------------------------------------------------------
def _node_argv(args: argparse.Namespace, rest: Sequence[str] = ()) -> list[str]:
    """--host/--port (and the common node flags) → the argv node_main parses."""
    argv = list(rest)
    for flag in ("robot", "name", "params", "zenoh"):
        value = getattr(args, flag, None)
        if value:
            argv += [f"--{flag}", value]
    for item in getattr(args, "set", None) or []:
        argv += ["--set", item]
    if args.host is not None:
        argv += ["--set", f"host={args.host}"]
    if args.port is not None:
        argv += ["--set", f"port={args.port}"]
    if getattr(args, "allow_params", False):
        argv += ["--set", "allow_params=true"]
    return argv


def run_view(args: argparse.Namespace) -> int:
    """`bushwhack view`: serve until Ctrl-C (or write the layout for the namespace and exit)."""
    if args.write_layout:
        from stack.foxglove.layout import write_layout

        path = write_layout(args.write_layout, args.robot or "warthog")
        print(f"layout for robot '{args.robot or 'warthog'}' written to {path}")
        return 0
    return node_main(FoxgloveBridge, _node_argv(args))


def add_view(subparsers: argparse._SubParsersAction) -> None:
    """The `bushwhack view` subcommand."""
    p = subparsers.add_parser(
        "view",
        help="serve the live stack to Foxglove",
        description="Serve the robot's topics, sim time and node parameters to Foxglove over the Foxglove "
        "WebSocket protocol. In Foxglove: Open connection → Foxglove WebSocket → ws://HOST:PORT, "
        "then import configs/foxglove/bushwhack_layout.json.",
    )
    p.add_argument("--robot", help="robot namespace (default $BW_ROBOT or 'warthog')")
    p.add_argument("--host", help="listen address (default 127.0.0.1: this machine only)")
    p.add_argument("--port", type=int, help="listen port (default 8765; 0 = any free port)")
    p.add_argument("--name", help="node id (default 'viewer')")
    p.add_argument("--params", help=f"bridge parameter file (default configs/{DEFAULT_PARAMS})")
    p.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="bridge parameter override")
    p.add_argument("--zenoh", help="zenoh config file (default configs/zenoh/default.yaml)")
    p.add_argument(
        "--allow-params",
        action="store_true",
        help="with security on: let Foxglove set node parameters (needs allow_params in the policy)",
    )
    p.add_argument(
        "--write-layout", metavar="PATH", help="write the Foxglove layout for --robot's topic names to PATH and exit"
    )
    p.set_defaults(func=run_view)


def main(argv: Sequence[str] | None = None) -> int:
    """`python -m stack.foxglove.bridge`: the node flags of every module plus --host/--port."""
    ap = argparse.ArgumentParser(add_help=False)
    ap.add_argument("--host")
    ap.add_argument("--port", type=int)
    args, rest = ap.parse_known_args(sys.argv[1:] if argv is None else argv)
    if "-h" in rest or "--help" in rest:
        print("bridge options: --host HOST (listen address, default 127.0.0.1), --port PORT (default 8765)\n")
    return node_main(FoxgloveBridge, _node_argv(args, rest))


if __name__ == "__main__":
    sys.exit(main())
