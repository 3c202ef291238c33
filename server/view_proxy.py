"""The 3D view behind the API's tokens: viser listens on loopback only, and browsers reach it
here, at /view/ (its page) and /view (its WebSocket), as they reach the API.

A page load carries the token once (`/view/?token=...`, as the dashboard's frame does); the
answer sets it as an HttpOnly cookie scoped to /view, which the page's WebSocket then sends.
The WebSocket's Origin is checked like the telemetry's, and revoking a token closes its view
connections. viser's messages are passed through unchanged, both ways. The proxy alone knows
the per-start secret viser's port asks for (view_guard.py), so that port gives nothing to a
local client that has no token.
"""

from __future__ import annotations

import asyncio
import contextlib
import urllib.error
import urllib.request

import websockets
from fastapi import APIRouter, HTTPException, Request, WebSocket
from fastapi.responses import Response
from starlette.websockets import WebSocketDisconnect

from .auth import Principal
from .context import Context, authenticate, origin_allowed
from .view_guard import SECRET_HEADER

router = APIRouter(include_in_schema=False)
COOKIE = "armtwin_view"
#: viser's largest message (its own limit)
MAX_MESSAGE = 50 * 1024 * 1024


class ViewProxy:
    """The open view connections by token id, and viser's loopback port and its secret."""

    def __init__(self, port: int, secret: str) -> None:
        self.port = port
        self.secret = secret
        self.sockets: dict[int, set[WebSocket]] = {}

    async def revoke(self, token_id: int) -> int:
        """Close the view connections of a revoked token; how many."""
        gone = self.sockets.pop(token_id, set())
        for socket in gone:
            with contextlib.suppress(RuntimeError, WebSocketDisconnect):
                await socket.close(code=1008, reason="token revoked")
        return len(gone)


def _who(ctx: Context, token: str | None, address: str) -> Principal:
    return authenticate(ctx, f"Bearer {token}" if token else None, address)


def _fetch(url: str, secret: str) -> tuple[bytes, str]:
    asked = urllib.request.Request(url, headers={SECRET_HEADER: secret})
    with urllib.request.urlopen(asked, timeout=10) as answer:  # viser, on loopback
        return answer.read(), answer.headers.get("Content-Type", "application/octet-stream")


@router.get("/view/{path:path}")
async def page(request: Request, path: str) -> Response:
    ctx: Context = request.app.state.context
    token = request.query_params.get("token") or request.cookies.get(COOKIE)
    _who(ctx, token, request.client.host if request.client else "")
    proxy: ViewProxy = request.app.state.view_proxy
    try:
        body, media = await asyncio.to_thread(_fetch, f"http://127.0.0.1:{proxy.port}/{path}",
                                         proxy.secret)
    except urllib.error.HTTPError as exc:
        raise HTTPException(exc.code, f"the 3D view has no {path!r}") from None
    except OSError as exc:
        raise HTTPException(503, f"the 3D view is not running: {exc}") from None
    response = Response(body, media_type=media)
    if request.query_params.get("token"):
        response.set_cookie(COOKIE, str(token), httponly=True, samesite="strict", path="/view")
    return response


async def socket(websocket: WebSocket) -> None:
    """The view's WebSocket, passed through to viser's on loopback."""
    ctx: Context = websocket.app.state.context
    proxy: ViewProxy = websocket.app.state.view_proxy
    token = websocket.cookies.get(COOKIE) or websocket.query_params.get("token")
    try:
        who = _who(ctx, token, websocket.client.host if websocket.client else "")
    except HTTPException:
        await websocket.close(code=1008)
        return
    if not origin_allowed(websocket, ctx.settings.cors_origins):
        await websocket.close(code=1008)
        return
    offered = [p for p in websocket.scope.get("subprotocols", []) if p.startswith("viser-v")]
    try:
        upstream = await websockets.connect(
            f"ws://127.0.0.1:{proxy.port}", subprotocols=offered[:1] or None,
            additional_headers={SECRET_HEADER: proxy.secret},
            max_size=MAX_MESSAGE, compression=None, open_timeout=10)
    except (OSError, websockets.WebSocketException, TimeoutError):
        await websocket.close(code=1011)
        return
    await websocket.accept(subprotocol=upstream.subprotocol)
    proxy.sockets.setdefault(who.token_id, set()).add(websocket)

    async def down() -> None:
        async for message in upstream:
            if isinstance(message, bytes):
                await websocket.send_bytes(message)
            else:
                await websocket.send_text(message)

    async def up() -> None:
        while True:
            message = await websocket.receive()
            if message["type"] == "websocket.disconnect":
                return
            data = message.get("bytes")
            await upstream.send(data if data is not None else message.get("text", ""))

    tasks = [asyncio.create_task(down()), asyncio.create_task(up())]
    try:
        await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
    finally:
        for task in tasks:
            task.cancel()
        await asyncio.gather(*tasks, return_exceptions=True)
        await upstream.close()
        proxy.sockets.get(who.token_id, set()).discard(websocket)
        with contextlib.suppress(RuntimeError, WebSocketDisconnect):
            await websocket.close()
