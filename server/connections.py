"""Connection guards below the ASGI app, so that no client can starve a stop:

- a client gets `header_timeout` seconds to send a request's headers (from the connection,
  or from the first byte of each further request on it), and `body_timeout` seconds more
  for its body. Without them, half-sent headers or a body trickled a byte at a time hold a
  connection forever (slowloris): uvicorn times out idle keep-alive connections, not slow
  requests;
- the server holds at most `max_connections` open connections for any request, and
  ESTOP_RESERVE more that serve only the e-stop (`POST /api/v1/motion/estop` with no body):
  a reserved connection has ESTOP_HEADER_TIMEOUT s for its headers, anything else on it is
  answered 503 and closed, and at most ESTOP_RESERVE_PER_CLIENT of them come from one
  address. Beyond both, a new connection is closed at once.

Why reserved connections rather than a budget per address or a second listener: the operator
and whoever holds the connections often share an address (a NAT, one HMI PC, loopback), and
a second port is one more thing every integrator must know and open. The e-stop keeps its
usual URL and token; a flood of connections can delay it by at most the reserve's header
timeout, never lock it out.

Below the telemetry's queue, a WebSocket's socket buffers hold only a few frames
(`BoundedWebSockets`): the kernel's and uvloop's buffers would otherwise take a megabyte of
frames from a client that reads slowly, each waiting behind the older ones, where the queue
lets a newer state frame supersede an older one.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import socket
from collections import Counter
from typing import Any, cast

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol
from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

LOG = logging.getLogger("armtwin.connections")

#: connections beyond max_connections kept for the e-stop alone
ESTOP_RESERVE = 32
#: of those, at most this many from one address
ESTOP_RESERVE_PER_CLIENT = 8
#: a reserved connection's time for its headers, s
ESTOP_HEADER_TIMEOUT = 1.0
#: the one request a reserved connection serves
ESTOP_PATH = "/api/v1/motion/estop"
#: a WebSocket's bytes in the server's own write buffer before its sender waits (about eleven
#: state frames of 1.4 kB)
WS_WRITE_HIGH = 16384
#: and its bytes the kernel holds unsent, the peer's window being full (Linux's
#: TCP_NOTSENT_LOWAT; without it, up to the socket's send buffer: megabytes on loopback)
WS_NOTSENT_LOWAT = 16384


BUSY = json.dumps({"type": "/problems/busy", "status": 503,
                   "title": "The server is at its connection limit",
                   "detail": "only POST /api/v1/motion/estop (with no body) is served on the "
                             "connections kept for it"}).encode()


async def refuse(scope: Any, receive: Any, send: Any) -> None:
    """The ASGI app of a reserved connection's request that is not the e-stop: 503."""
    await send({"type": "http.response.start", "status": 503,
                "headers": [(b"content-type", b"application/problem+json"),
                            (b"connection", b"close"), (b"retry-after", b"1"),
                            (b"content-length", str(len(BUSY)).encode())]})
    await send({"type": "http.response.body", "body": BUSY})


def guarded_http(header_timeout: float, body_timeout: float,
                 max_connections: int) -> type[asyncio.Protocol]:
    """uvicorn's httptools protocol with the guards (pass it as uvicorn's `http`)."""
    reserved: Counter[str] = Counter()  # reserved connections open, by client address

    class GuardedHttp(HttpToolsProtocol):
        _timer: asyncio.TimerHandle | None = None
        _reserved_for: str | None = None  # the address, on a reserved connection
        _app: Any = None  # the real app, on a reserved connection

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            general = len(self.connections) - sum(reserved.values())
            if general > max_connections:
                address = self.client[0] if self.client else ""
                if sum(reserved.values()) >= ESTOP_RESERVE or \
                        reserved[address] >= ESTOP_RESERVE_PER_CLIENT:
                    LOG.warning("connection from %s refused: %d open (at most %d, and %d "
                                "for the e-stop)", self.client, len(self.connections) - 1,
                                max_connections, ESTOP_RESERVE)
                    transport.close()
                    return
                self._reserved_for, self._app = address, self.app
                reserved[address] += 1
            self._start_timer(self._header_time())

        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._start_timer(self._header_time())

        def on_headers_complete(self) -> None:
            if self._reserved_for is not None:  # the e-stop, or a 503
                self.app = self._app if self._an_estop() else refuse
            self._start_timer(body_timeout)
            super().on_headers_complete()

        def on_message_complete(self) -> None:
            self._cancel_timer()
            super().on_message_complete()

        def connection_lost(self, exc: Exception | None) -> None:
            self._cancel_timer()
            if self._reserved_for is not None:
                reserved[self._reserved_for] -= 1
                if reserved[self._reserved_for] <= 0:
                    del reserved[self._reserved_for]
                self._reserved_for = None
            super().connection_lost(exc)

        def _header_time(self) -> float:
            return min(header_timeout, ESTOP_HEADER_TIMEOUT) if self._reserved_for is not None \
                else header_timeout

        def _an_estop(self) -> bool:
            """The request is the e-stop, with no body to wait for."""
            path = self.url.split(b"?")[0]
            if self.parser.get_method() != b"POST" or path != ESTOP_PATH.encode():
                return False
            for name, value in self.headers:
                if name == b"transfer-encoding" or (name == b"content-length"
                                                    and value.strip() != b"0"):
                    return False
            return True

        def _start_timer(self, seconds: float) -> None:
            self._cancel_timer()
            self._timer = self.loop.call_later(seconds, self._too_slow)

        def _cancel_timer(self) -> None:
            if self._timer is not None:
                self._timer.cancel()
                self._timer = None

        def _too_slow(self, *_: Any) -> None:
            self._timer = None
            if not self.transport.is_closing():
                self.transport.close()

    return GuardedHttp


class BoundedWebSockets(WebSocketsSansIOProtocol):
    """uvicorn's WebSocket protocol whose sends wait once a few frames are buffered below
    the app (pass it as uvicorn's `ws`): a backlog then waits in the telemetry's queue,
    where a newer state supersedes an older one, not in the socket's buffers."""

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        super().connection_made(transport)
        # uvloop's transport is no asyncio.WriteTransport by class, but has its methods
        cast(asyncio.WriteTransport, transport).set_write_buffer_limits(high=WS_WRITE_HIGH)
        peer = transport.get_extra_info("socket")
        if peer is not None and hasattr(socket, "TCP_NOTSENT_LOWAT"):  # Linux, macOS
            with contextlib.suppress(OSError):
                peer.setsockopt(socket.IPPROTO_TCP, socket.TCP_NOTSENT_LOWAT,
                                WS_NOTSENT_LOWAT)
