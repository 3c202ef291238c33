"""`armtwin fleet`: the fleet's page and API beside its host application (host.py).

    GET /                  the page (web/fleet.html, web/fleet.js)
    GET /api/fleet         every edge node as the host knows it (JSON)
    WS  /api/fleet/ws      the same, sent again at each change (at most every PUSH_S)

The page is read-only (it commands nothing: each cell's own dashboard, linked from its row,
does, with its tokens and lease) and listens on loopback unless --host says otherwise; with
--token-file (needed beyond loopback) the page, the API and the feed want that token, as
`Authorization: Bearer TOKEN` or `?token=TOKEN` (the page passes its own on to the feed).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import secrets
import sys
from collections.abc import AsyncIterator, Sequence
from importlib.resources import files
from pathlib import Path
from typing import Any

from fastapi import FastAPI, Request, Response, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse, JSONResponse

from twin.arguments import Parser

from ..settings import SPARKPLUG_ID
from ..sparkplug.broker import credentials
from .host import FleetHost

#: the web folder (web/ in the repository, package data `server.web`): fleet.html, fleet.js
WEB = Path(str(files("server.web")))
#: the fastest the page is sent a new fleet, s
PUSH_S = 0.1
#: what anyone may fetch with a token set: the page's code and style (no fleet data)
PUBLIC = ("/fleet.js", "/style.css")
#: where the page may listen without a token
LOOPBACK = ("127.0.0.1", "localhost", "::1")


def _signed_in(token: str | None, authorization: str | None, query: str | None) -> bool:
    """Whether a request carries `token` (every request does when none is set)."""
    if token is None:
        return True
    given = query or (authorization or "").removeprefix("Bearer ").strip()
    return secrets.compare_digest(given.encode(), token.encode())


def create_app(host: FleetHost, web: Path, token: str | None = None) -> FastAPI:
    """The fleet's app around a started or unstarted `host`; the app's life starts and
    stops it. With a `token`, every request but PUBLIC's must carry it."""

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        host.start()
        try:
            yield
        finally:
            host.stop()

    app = FastAPI(title="armtwin fleet", lifespan=lifespan, docs_url=None, redoc_url=None)

    @app.middleware("http")
    async def signed_in(request: Request, call_next: Any) -> Response:
        if request.url.path in PUBLIC or _signed_in(
                token, request.headers.get("authorization"), request.query_params.get("token")):
            answer: Response = await call_next(request)
            return answer
        return JSONResponse({"detail": "this fleet wants its token: open the page as "
                             "/?token=TOKEN, or send Authorization: Bearer TOKEN"},
                            status_code=401)

    @app.get("/", include_in_schema=False)
    def page() -> FileResponse:
        return FileResponse(web / "fleet.html")

    @app.get("/fleet.js", include_in_schema=False)
    def script() -> FileResponse:
        return FileResponse(web / "fleet.js", media_type="text/javascript")

    @app.get("/style.css", include_in_schema=False)
    def style() -> FileResponse:
        return FileResponse(web / "style.css", media_type="text/css")

    @app.get("/api/fleet")
    def fleet() -> dict[str, object]:
        """Every edge node on the broker as the host knows it."""
        return host.snapshot()

    @app.websocket("/api/fleet/ws")
    async def pushed(socket: WebSocket) -> None:
        if not _signed_in(token, socket.headers.get("authorization"),
                          socket.query_params.get("token")):
            await socket.close(code=1008, reason="this fleet wants its token")
            return
        await socket.accept()
        sent = -1
        with contextlib.suppress(WebSocketDisconnect, RuntimeError):
            while True:
                if host.version != sent:
                    snapshot = host.snapshot()
                    sent = snapshot["version"]
                    await socket.send_json(snapshot)
                try:  # (waits PUSH_S, and hears a page that left or the server's stop)
                    heard = await asyncio.wait_for(socket.receive(), PUSH_S)
                except TimeoutError:
                    continue
                if heard["type"] == "websocket.disconnect":
                    return

    return app


def parser() -> argparse.ArgumentParser:
    parser = Parser(prog="armtwin fleet", description="a Sparkplug B host application for "
                    "every armtwin cell on a broker, with its page (docs/plant-floor.md)")
    parser.add_argument("--mqtt-url", required=True, help="the broker: mqtt://HOST[:PORT] or "
                        "mqtts://HOST[:PORT]")
    parser.add_argument("--mqtt-credentials", type=Path, help="a file with the broker's user "
                        "name and password, a line each")
    parser.add_argument("--mqtt-ca", type=Path, help="the CA certificate mqtts:// checks the "
                        "broker with (default: the system's)")
    parser.add_argument("--host-id", default="armtwin-fleet", help="its Sparkplug host id: "
                        "its STATE's topic (default: armtwin-fleet)")
    parser.add_argument("--group", help="watch this Sparkplug group only (default: all)")
    parser.add_argument("--host", default="127.0.0.1", help="where the page listens "
                        "(default: loopback only)")
    parser.add_argument("--port", type=int, default=8090, help="the page's port (8090)")
    parser.add_argument("--token-file", type=Path, help="a file whose first line is the "
                        "token the page, its API and feed want (needed beyond loopback; "
                        "keep it 0600): open the page as /?token=TOKEN")
    return parser


def page_token(path: Path) -> str:
    """The page's token: `path`'s first line (at least 16 characters)."""
    lines = path.read_text().splitlines()
    token = lines[0].strip() if lines else ""
    if len(token) < 16:
        raise ValueError(f"--token-file {path}: its first line must be a token of at least "
                         f"16 characters")
    return token


def main(argv: Sequence[str]) -> int:
    """`armtwin fleet --mqtt-url URL ...`: run until interrupted."""
    import uvicorn

    args = parser().parse_args(argv)
    for name in ("host_id", "group"):
        value = getattr(args, name)
        if value is not None and not SPARKPLUG_ID.fullmatch(value):
            print(f"armtwin fleet: --{name.replace('_', '-')} {value!r}: 1-64 of A-Z a-z 0-9 "
                  f"_ - . (Sparkplug ids: no /, + or #)", file=sys.stderr)
            return 2
    if args.token_file is None and args.host not in LOOPBACK:
        print(f"armtwin fleet: --host {args.host}: beyond loopback the page wants a token "
              f"(--token-file FILE, its first line the token)", file=sys.stderr)
        return 2
    try:
        token = page_token(args.token_file) if args.token_file else None
        user = credentials(args.mqtt_credentials)
        host = FleetHost(args.mqtt_url, args.host_id, args.group, user,
                         str(args.mqtt_ca) if args.mqtt_ca else None)
    except (OSError, ValueError) as exc:
        print(f"armtwin fleet: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.WARNING, format="armtwin %(message)s")
    print(f"armtwin fleet: http://{args.host}:{args.port}/ for {args.mqtt_url}", flush=True)
    uvicorn.run(create_app(host, WEB, token), host=args.host, port=args.port, log_level="warning")
    return 0
