"""Connection guards below the ASGI app: a client gets `header_timeout` seconds to send a
request's headers (from the connection, or from the first byte of each further request on
it), and the server holds at most `max_connections` open connections (beyond, a new one is
closed at once). Without them, 200 half-sent headers held open (slowloris) stay forever:
uvicorn times out idle keep-alive connections, not slow headers."""

from __future__ import annotations

import asyncio
import logging
from typing import Any

from uvicorn.protocols.http.httptools_impl import HttpToolsProtocol

LOG = logging.getLogger("armtwin.connections")


def guarded_http(header_timeout: float, max_connections: int) -> type[asyncio.Protocol]:
    """uvicorn's httptools protocol with the two guards (pass it as uvicorn's `http`)."""

    class GuardedHttp(HttpToolsProtocol):
        _header_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: asyncio.Transport) -> None:  # type: ignore[override]
            super().connection_made(transport)
            if len(self.connections) > max_connections:
                LOG.warning("connection from %s refused: %d open (at most %d)",
                            self.client, len(self.connections) - 1, max_connections)
                transport.close()
                return
            self._start_timer()

        def on_message_begin(self) -> None:
            super().on_message_begin()
            self._start_timer()

        def on_headers_complete(self) -> None:
            self._cancel_timer()
            super().on_headers_complete()

        def connection_lost(self, exc: Exception | None) -> None:
            self._cancel_timer()
            super().connection_lost(exc)

        def _start_timer(self) -> None:
            self._cancel_timer()
            self._header_timer = self.loop.call_later(header_timeout, self._too_slow)

        def _cancel_timer(self) -> None:
            if self._header_timer is not None:
                self._header_timer.cancel()
                self._header_timer = None

        def _too_slow(self, *_: Any) -> None:
            self._header_timer = None
            if not self.transport.is_closing():
                self.transport.close()

    return GuardedHttp
