"""A per-start secret between the server and viser, so that viser's loopback port gives
nothing to a client that did not come through the API's tokens (server/view_proxy.py).

viser (1.1) has no hook for its handshake: it builds its websockets server in its own
thread with `websockets.asyncio.server.serve(..., process_request=...)`. `guarded_viser`
starts it while that name is a subclass that puts a check in front of viser's own
`process_request`: an HTTP request or a WebSocket upgrade without the secret in
`SECRET_HEADER` gets 403 before viser sees it (no page, no scene, no pose). The name is
restored as soon as viser's server is listening (viser's constructor waits for that), and
only viser starts a websockets server in armtwin's process.
"""

from __future__ import annotations

import hmac
import http
import secrets
import threading
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import websockets.asyncio.server
from websockets.asyncio.server import ServerConnection
from websockets.http11 import Request, Response

#: the header that carries the secret from the proxy to viser
SECRET_HEADER = "X-Armtwin-View-Secret"
_starting = threading.Lock()  # one viser starts at a time while the name is swapped

if TYPE_CHECKING:
    from viser import ViserServer

ProcessRequest = Callable[[ServerConnection, Request], Response | None]


def new_secret() -> str:
    return secrets.token_urlsafe(32)


def _guard(secret: str, inner: ProcessRequest | None) -> ProcessRequest:
    def check(connection: ServerConnection, request: Request) -> Response | None:
        given = request.headers.get(SECRET_HEADER, "")
        if not hmac.compare_digest(given.encode(), secret.encode()):
            return connection.respond(http.HTTPStatus.FORBIDDEN,
                                      "the 3D view is served by armtwin at /view/, behind "
                                      "its tokens\n")
        return inner(connection, request) if inner is not None else None
    return check


def guarded_viser(secret: str, **options: Any) -> ViserServer:
    """A viser.ViserServer(**options) whose port refuses whoever lacks `secret`."""
    import viser

    original = websockets.asyncio.server.serve

    class GuardedServe(original):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, process_request: ProcessRequest | None = None,
                     **kwargs: Any) -> None:
            super().__init__(*args, process_request=_guard(secret, process_request),
                             **kwargs)

    with _starting:
        websockets.asyncio.server.serve = GuardedServe  # type: ignore[misc, assignment]
        try:
            return viser.ViserServer(**options)
        finally:
            websockets.asyncio.server.serve = original  # type: ignore[misc]
