"""One port for every Foxglove-family viewer: foxglove.websocket.v1 and foxglove.sdk.v1 / v1.1.

foxglove-sdk (0.30) serves only `foxglove.sdk.v1` and `foxglove.sdk.v1.1`; a client offering the
older `foxglove.websocket.v1` (Lichtblick up to 1.21, older Foxglove Studio, anything built on
npm `@foxglove/ws-protocol`) is refused with HTTP 400. The older protocol's libraries are archived
(github.com/foxglove/ws-protocol: "deprecated and no longer maintained"), and `foxglove.sdk.v1` is
that same protocol under a new name (same JSON and binary messages). So the SDK serves on a
loopback port of its own, and this front, on the public port, negotiates the subprotocol in the
WebSocket handshake and relays each client's frames unchanged to an SDK connection that speaks
`foxglove.sdk.v1` for v1 clients and the client's own choice otherwise. Parameters, time, schemas
and subscriptions all pass through, because nothing is translated.

When a client offers several, the server picks in PREFERENCE order, not the client's: `sdk.v1.1`
moves the schemas into a table of their own, which a client that merely lists the name may not
read (it would see channels and decode nothing), so v1.1 is chosen only when it is all a client
offers.

Backpressure is kept: a relay waits for a frame to be written before it reads the next, so a slow
viewer makes the SDK's per-client backlog drop its oldest messages, as it would without the front.
"""

from __future__ import annotations

import asyncio
import logging
import threading
from collections.abc import Sequence
from http import HTTPStatus

from websockets.asyncio.client import ClientConnection
from websockets.asyncio.client import connect as ws_connect
from websockets.asyncio.server import Server, ServerConnection, serve
from websockets.exceptions import ConnectionClosed
from websockets.http11 import Request, Response
from websockets.typing import Subprotocol

WEBSOCKET_V1 = "foxglove.websocket.v1"
SDK_V1 = "foxglove.sdk.v1"
SDK_V1_1 = "foxglove.sdk.v1.1"
PREFERENCE = (SDK_V1, WEBSOCKET_V1, SDK_V1_1)
UPSTREAM = {WEBSOCKET_V1: SDK_V1, SDK_V1: SDK_V1, SDK_V1_1: SDK_V1_1}  # what the SDK is asked to speak


_WS_LOG = logging.getLogger("bw.foxglove.front.websocket")
_WS_LOG.setLevel(logging.WARNING)  # not a line per connection: the SDK logs each client already


def offered(header_values: Sequence[str]) -> list[str]:
    """The subprotocols of Sec-WebSocket-Protocol header values, in the client's order."""
    return [p.strip() for value in header_values for p in value.split(",") if p.strip()]


def choose(client_offers: Sequence[str]) -> str | None:
    """The subprotocol served to a client offering these (None: none we speak)."""
    return next((p for p in PREFERENCE if p in client_offers), None)


class ProtocolFront:
    """The public WebSocket port: negotiates the subprotocol and relays to the SDK's loopback port."""

    def __init__(self, host: str, port: int, upstream_port: int, log: logging.Logger | None = None):
        self.host, self.upstream = host, f"ws://127.0.0.1:{upstream_port}"
        self.log = log or logging.getLogger("bw.foxglove.front")
        self.clients: dict[str, int] = dict.fromkeys(PREFERENCE, 0)  # connections so far, per subprotocol
        self._loop = asyncio.new_event_loop()
        self._server: Server | None = None
        self._started = threading.Event()
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, args=(port,), name="foxglove-front", daemon=True)
        self._thread.start()
        self._started.wait(10.0)
        if self._error is not None:
            raise self._error
        if self._server is None:
            raise OSError(f"the WebSocket front on {host}:{port} did not start")
        self.port: int = self._server.sockets[0].getsockname()[1]

    # ----- the event-loop thread ------------------------------------------------------------------
    def _run(self, port: int) -> None:
        asyncio.set_event_loop(self._loop)

        async def start() -> Server:
            return await serve(
                self._relay,
                self.host,
                port,
                subprotocols=[Subprotocol(p) for p in PREFERENCE],
                select_subprotocol=self._select,
                process_request=self._check_offer,
                compression=None,
                max_size=None,
                ping_interval=None,
                server_header="bushwhack-foxglove",
                logger=_WS_LOG,
            )

        try:
            self._server = self._loop.run_until_complete(start())
        except BaseException as e:  # a busy port, a bad address: raised in the caller's thread
            self._error = e
            self._started.set()
            return
        self._started.set()
        self._loop.run_forever()
        self._loop.run_until_complete(self._loop.shutdown_asyncgens())
        self._loop.close()

    @staticmethod
    def _check_offer(connection: ServerConnection, request: Request) -> Response | None:
        offers = offered(request.headers.get_all("Sec-WebSocket-Protocol"))
        if choose(offers) is None:
            return connection.respond(
                HTTPStatus.BAD_REQUEST,
                f"Foxglove WebSocket: offer one of the subprotocols "
                f"{', '.join(PREFERENCE)} (offered: {', '.join(offers) or 'none'})\n",
            )
        return None

    @staticmethod
    def _select(connection: ServerConnection, subprotocols: Sequence[Subprotocol]) -> Subprotocol | None:
        chosen = choose(subprotocols)
        return Subprotocol(chosen) if chosen else None

    async def _relay(self, client: ServerConnection) -> None:
        protocol = client.subprotocol or SDK_V1
        self.clients[protocol] += 1
        try:
            async with ws_connect(
                self.upstream,
                subprotocols=[Subprotocol(UPSTREAM[protocol])],
                compression=None,
                max_size=None,
                ping_interval=None,
                proxy=None,
                open_timeout=5,
            ) as sdk:
                await self._pump_both(client, sdk)
        except (TimeoutError, OSError, ConnectionClosed) as e:
            self.log.warning(
                "Foxglove client %s (%s): connection to the server failed: %s", client.remote_address, protocol, e
            )
        await client.close()

    @staticmethod
    async def _pump_both(client: ServerConnection, sdk: ClientConnection) -> None:
        async def pump(source: ServerConnection | ClientConnection, sink: ServerConnection | ClientConnection) -> None:
            try:
                async for frame in source:
                    await sink.send(frame)  # text stays text, binary stays binary
            except ConnectionClosed:
                pass

        tasks = [asyncio.ensure_future(pump(client, sdk)), asyncio.ensure_future(pump(sdk, client))]
        _, pending = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        for task in pending:  # one side left: the other goes too
            task.cancel()
        await sdk.close()

    # ----- any thread --------------------------------------------------------------------------------
    def stop(self) -> None:
        if self._server is None or self._loop.is_closed():
            return

        async def shut() -> None:
            assert self._server is not None
            self._server.close()
            await self._server.wait_closed()

        try:
            asyncio.run_coroutine_threadsafe(shut(), self._loop).result(5.0)
        except Exception as e:  # already closing; nothing left to wait for
            self.log.debug("front stop: %s", e)
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join(5.0)
