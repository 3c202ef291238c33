"""`armtwin fleet`: the fleet's page and API beside its host application (host.py).

    GET /                  the page (web/fleet.html, web/fleet.js)
    GET /api/fleet         every edge node as the host knows it (JSON)
    WS  /api/fleet/ws      the same, sent again at each change (at most every PUSH_S)

The page is read-only (it commands nothing: each cell's own dashboard, linked from its row,
does, with its tokens and lease) and listens on loopback unless --host says otherwise.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import logging
import sys
from collections.abc import AsyncIterator, Sequence
from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI, WebSocket, WebSocketDisconnect
from fastapi.responses import FileResponse

from twin.arguments import Parser

from ..settings import SPARKPLUG_ID
from ..sparkplug.broker import credentials
from .host import FleetHost

#: the web folder (web/ in the repository, package data `server.web`): fleet.html, fleet.js
WEB = Path(str(files("server.web")))
#: the fastest the page is sent a new fleet, s
PUSH_S = 0.1


def create_app(host: FleetHost, web: Path) -> FastAPI:
    """The fleet's app around a started or unstarted `host`; the app's life starts and
    stops it."""

    @contextlib.asynccontextmanager
    async def lifespan(_: FastAPI) -> AsyncIterator[None]:
        host.start()
        try:
            yield
        finally:
            host.stop()

    app = FastAPI(title="armtwin fleet", lifespan=lifespan, docs_url=None, redoc_url=None)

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
    return parser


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
    try:
        user = credentials(args.mqtt_credentials)
        host = FleetHost(args.mqtt_url, args.host_id, args.group, user,
                         str(args.mqtt_ca) if args.mqtt_ca else None)
    except (OSError, ValueError) as exc:
        print(f"armtwin fleet: {exc}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.WARNING, format="armtwin %(message)s")
    print(f"armtwin fleet: http://{args.host}:{args.port}/ for {args.mqtt_url}", flush=True)
    uvicorn.run(create_app(host, WEB), host=args.host, port=args.port, log_level="warning")
    return 0
