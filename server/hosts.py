"""The Host allow-list: the API answers only to the names it is known by (loopback, the address
it listens on, this machine's name, and `--allowed-hosts`). A page on another site can point
its own DNS name at this machine's address (DNS rebinding): the browser then calls it
same-origin, with that name in the Host header, and reads the answers. Refused: 400
problem+json for HTTP, 403 for a WebSocket upgrade."""

from __future__ import annotations

import socket
from collections.abc import Iterable

from starlette.types import ASGIApp, Receive, Scope, Send

from . import problems

#: the names loopback is reached by
LOOPBACK = ("127.0.0.1", "localhost", "::1")
#: listen addresses that mean "every interface": no name of their own
WILDCARDS = ("0.0.0.0", "::", "")


def allowed_hosts(listen: str, configured: Iterable[str]) -> frozenset[str]:
    """The host names (lower case, no port) the API answers to."""
    names = {*LOOPBACK, socket.gethostname(), *configured}
    if listen not in WILDCARDS:
        names.add(listen)
    return frozenset(name.strip().lower().strip("[]") for name in names if name.strip())


def host_name(header: bytes) -> str:
    """The name in a Host header, without its port ("[::1]:8080" -> "::1")."""
    text = header.decode("latin-1").strip().lower()
    if text.startswith("["):
        return text[1:text.find("]")] if "]" in text else text
    return text.rsplit(":", 1)[0] if text.count(":") == 1 else text


class HostAllowList:
    """Refuse a request whose Host is not one of `allowed` (or that has none)."""

    def __init__(self, app: ASGIApp, allowed: frozenset[str]) -> None:
        self.app = app
        self.allowed = allowed

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] not in ("http", "websocket"):
            await self.app(scope, receive, send)
            return
        host = dict(scope.get("headers", ())).get(b"host", b"")
        if host_name(host) in self.allowed:
            await self.app(scope, receive, send)
            return
        if scope["type"] == "websocket":
            await receive()  # the connect; a close before the accept is a 403
            await send({"type": "websocket.close", "code": 1008})
            return
        response = problems.problem(400, "bad-host", "Unknown host",
                                    f"this server does not answer to {host.decode('latin-1')!r}"
                                    f" (name it with --allowed-hosts)")
        await response(scope, receive, send)
