"""The application: `create_app(settings)` builds the FastAPI app whose lifespan starts the
emulator (unless a serial port is given), the twin's control loop in its own process, the
token store, the control lease and the telemetry fan-out; `serve()` is `armtwin serve`."""

from __future__ import annotations

import asyncio
import contextlib
import os
import socket
import sys
from collections.abc import AsyncIterator, Sequence
from importlib.resources import files
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.openapi.docs import get_swagger_ui_html
from fastapi.responses import HTMLResponse
from fastapi.staticfiles import StaticFiles
from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from twin.arm.trajectory import JointTrajectory
from twin.cell.ledger import Ledger
from twin.cell.packml import ShiftLedger, Shifts, packml_state
from twin.cell.sequencer import Cell
from twin.cell.settings import CellSettings
from twin.description import load_model
from twin.emulator.process import EmulatorProcess
from twin.errors import ArmtwinError
from twin.health.monitor import HealthMonitor
from twin.layout import load_layout
from twin.record.database import make_private
from twin.record.store import Recorder
from twin.sync.process import ProcessConfig, SyncProcess
from twin.sync.settings import SyncSettings

from . import problems, view_proxy
from .auth import Role, TokenStore
from .connections import BoundedWebSockets, guarded_http
from .context import Context
from .hosts import HostAllowList, allowed_hosts
from .lease import ControlLease
from .mode import OperatingMode
from .offload import Offload
from .opcua import opcua
from .poses import PoseStore
from .recorded_twin import RecordedTwin
from .routes import cell as cell_routes
from .routes import health as health_routes
from .routes import kinematics, motion, twin
from .routes import poses as pose_routes
from .routes import scenarios as scenario_routes
from .scenarios import ScenarioRunner
from .settings import Settings
from .sparkplug import sparkplug
from .telemetry import Broadcaster, telemetry
from .view import View
from .view_proxy import ViewProxy
from .webhooks import Webhooks, announce

API = "/api/v1"
#: the dashboard and its browser libraries (web/ in the repository, package data `server.web`)
WEB = Path(str(files("server.web")))
#: the server process's thread switch interval, s
SWITCH_INTERVAL = 0.001
#: the bootstrap admin token's name: the one generated on a first start, or the one that
#: ARMTWIN_ADMIN_TOKEN (or --admin-token-file) gives, which replaces any other of that name
BOOTSTRAP_ADMIN = "admin"


def bootstrap_tokens(tokens: TokenStore, settings: Settings) -> str | None:
    """The admin token to print in the dashboard URL: generated on a first start with no
    tokens (as Jupyter does), or None when tokens exist or ARMTWIN_ADMIN_TOKEN sets one."""
    if settings.admin_token:
        tokens.replace_named(BOOTSTRAP_ADMIN, Role.ADMIN, settings.admin_token)
        return None
    if tokens.count() == 0:
        token, _ = tokens.add(BOOTSTRAP_ADMIN, Role.ADMIN)
        return token
    return None


def _start(app: FastAPI, settings: Settings, stack: contextlib.ExitStack) -> None:
    """Start everything the app needs, each part's stop registered on `stack` (so they stop
    in reverse order, also when a later part fails to start). The admin token is made and
    printed last, once everything else runs: a failed start never leaves a token nobody saw."""
    data = settings.data_dir
    make_private(data)
    model, layout = load_model(), load_layout()
    tokens = TokenStore(data / "tokens.db")
    stack.callback(tokens.close)
    emulator = None
    if not settings.serial_port:
        firmware = ("--firmware", str(settings.firmware.resolve())) if settings.firmware else ()
        emulator = EmulatorProcess(data / "emulator", "--pieces", str(settings.pieces),
                                   "--holed", str(settings.holed), *firmware)
        stack.callback(emulator.close)
    url = settings.serial_port or str(emulator.link)  # type: ignore[union-attr]
    database = data / "twin.db"
    recorder = Recorder(database)
    stack.callback(recorder.close)
    ledger = Ledger(data / "cell.db")
    stack.callback(ledger.close)
    hooks = None
    if settings.webhooks:
        hooks = Webhooks(settings.webhooks, settings.webhook_secret or "",
                         lambda said: recorder.event("webhook", "server", said))
        stack.callback(hooks.close)
    announce(ledger, recorder, hooks)
    process = SyncProcess(ProcessConfig(model, url, settings.baudrate,
                                        SyncSettings(rate_hz=settings.rate_hz), layout, database))
    process.start()
    stack.callback(process.stop)

    def racks_emptied() -> None:  # the operator's hands, in the emulated cell
        for rack in layout.racks:
            emulator.command(cmd="empty_rack", rack=rack.name)  # type: ignore[union-attr]

    cell = Cell(RecordedTwin(process, recorder), ledger, CellSettings(speed=settings.cell_speed),
                on_racks_emptied=racks_emptied if emulator else None)
    stack.callback(cell.close)
    health = HealthMonitor(process, recorder, layout)
    work = Offload()
    stack.callback(work.close)
    poses = PoseStore(data / "poses.db", model)
    stack.callback(poses.close)
    scenarios = ScenarioRunner(settings.scenarios_dir, data / "scenarios")
    stack.callback(scenarios.close)
    make_private(data)  # the databases made since
    ctx = Context(settings, model, layout, process, tokens, ControlLease(settings.lease_seconds),
                  recorder, ledger, cell, work, poses, OperatingMode(settings.mode), scenarios,
                  health, emulator, webhooks=hooks)
    app.state.context = ctx
    ctx.line = line = ShiftLedger(Shifts(settings.shifts), settings.ideal_cycle_s)

    def observe_line() -> None:  # (on each snapshot, in the twin's reader thread)
        snapshot = process.snapshot()
        if snapshot is not None:
            run_state, phase = cell.activity()
            line.observe(packml_state(snapshot.lifecycle,
                                      any(not f.acknowledged for f in snapshot.faults),
                                      run_state, phase), cell.clock.now(), cell.clock.wall())

    process.on_snapshot(observe_line)
    view_plans: list[int] = []

    def store_view_plan(trajectory: JointTrajectory) -> int:
        """The view keeps one plan of its own: a new one replaces it (its clicks never evict
        the operators' plans)."""
        if view_plans:
            ctx.drop_plan(view_plans.pop())
        view_plans.append(ctx.store_plan("joint", trajectory, 0.01).id)
        return view_plans[0]

    view = app.state.view = View(settings.viser_port, process, model, layout,
                                 store_plan=store_view_plan, stacks=ledger.rack_stacks,
                                 plans=process.ran.get, flushed=ledger.flushed)
    stack.callback(view.stop)
    app.state.view_proxy = ViewProxy(view.port, view.secret)
    ctx.view = view
    broadcaster = app.state.broadcaster = Broadcaster(ctx)
    fan_out = asyncio.get_running_loop().create_task(broadcaster.run())
    stack.callback(fan_out.cancel)
    generated = bootstrap_tokens(tokens, settings)
    if settings.opcua_port is not None:
        gateway = opcua(settings, tokens, data, emulated=emulator is not None,
                        said=lambda text: recorder.event("opcua", "server", text))
        stack.callback(gateway.stop)
    if settings.mqtt_url is not None:
        node = sparkplug(settings, tokens, data,
                         said=lambda text: recorder.event("sparkplug", "server", text))
        stack.callback(node.stop)
    recorder.event("server", "server", f"started; controller at {url}", session=ctx.session)
    # the first thing a stop does (Ctrl-C, SIGTERM): said in the record while it is open
    stack.callback(recorder.event, "server", "server", "stopped", session=ctx.session)
    base = f"http://{settings.host}:{settings.port}/"
    way_in = f"?token={generated}" if generated else ""
    print(f"armtwin: dashboard {base}{way_in} (API {base}api/v1, docs {base}docs, 3D view "
          f"{base}view/; controller {url})", flush=True)
    if not generated:
        print("armtwin: log in with your token (no token at hand? `armtwin token create --name "
              f"NAME --role admin --data-dir {data}` makes one)", flush=True)


def create_app(settings: Settings) -> FastAPI:
    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        with contextlib.ExitStack() as stack:  # a start that fails midway undoes itself
            _start(app, settings, stack)  # in the event loop (the fan-out is its task)
            yield

    app = FastAPI(title="armtwin", version="0.1.0", lifespan=lifespan, docs_url=None,
                  redoc_url=None,
                  description="Digital twin of a 4-joint suction handling robot: REST for "
                              "operators and MES/PLC gateways, WebSocket telemetry. "
                              "Authorize with an armtwin token (bearer).")
    problems.install(app)
    for module in (kinematics, motion, pose_routes, twin, cell_routes, scenario_routes,
                   health_routes):
        problems.document(module.router)
        app.include_router(module.router, prefix=API)
    problems.as_served(app)
    app.add_api_websocket_route(f"{API}/telemetry", telemetry)
    app.include_router(view_proxy.router)
    app.add_api_websocket_route("/view", view_proxy.socket)

    app.add_middleware(BodyLimit, limit=settings.max_body_bytes)
    app.add_middleware(SecurityHeaders)
    app.add_middleware(HostAllowList, allowed=allowed_hosts(settings.host,
                                                            settings.allowed_hosts))
    if settings.cors_origins:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors_origins),
                           allow_methods=["*"], allow_headers=["*"])

    @app.get("/docs", include_in_schema=False)
    async def docs() -> HTMLResponse:
        """Swagger UI from this server's own copy (swagger-ui-dist, pinned in web/): the page
        works on a plant network with no way out."""
        return get_swagger_ui_html(openapi_url=app.openapi_url or "/openapi.json",
                                   title="armtwin API",
                                   swagger_js_url="/vendor/swagger-ui/swagger-ui-bundle.js",
                                   swagger_css_url="/vendor/swagger-ui/swagger-ui.css",
                                   swagger_favicon_url="/vendor/swagger-ui/favicon-32x32.png")

    # the browser libraries, pinned by web/package-lock.json (`npm ci --prefix web`; a wheel
    # carries them)
    for name, folder in (("uplot", "uplot/dist"), ("swagger-ui", "swagger-ui-dist")):
        if (WEB / "node_modules" / folder).is_dir():
            app.mount(f"/vendor/{name}", StaticFiles(directory=WEB / "node_modules" / folder),
                      name=name)
    if (WEB / "index.html").exists():
        app.mount("/", StaticFiles(directory=WEB, html=True), name="web")
    return app


class SecurityHeaders:
    """The headers a server on a plant network owes its browsers: a content security policy
    (scripts, styles and connections from this server only), no framing by other sites, no
    MIME sniffing, no referrer. The 3D view's page (viser's bundle: inline scripts, workers
    from blobs, WebAssembly fetched from a data: URL) gets a policy of its own and may be
    framed by the dashboard; /docs (Swagger UI's page starts it with an inline script) has
    none."""

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        common = [(b"x-content-type-options", b"nosniff"), (b"referrer-policy", b"no-referrer")]
        page = ("default-src 'self'; img-src 'self' data: blob:; style-src 'self'; "
                "frame-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'")
        view = ("default-src 'self' 'unsafe-inline' 'unsafe-eval' 'wasm-unsafe-eval' blob: "
                "data:; connect-src 'self' data:; frame-ancestors 'self'; base-uri 'none'")
        self.page = [*common, (b"x-frame-options", b"DENY"),
                     (b"content-security-policy", page.encode())]
        self.view = [*common, (b"x-frame-options", b"SAMEORIGIN"),
                     (b"content-security-policy", view.encode())]
        self.docs = [*common, (b"x-frame-options", b"DENY")]

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        path = scope["path"]
        extra = (self.docs if path == "/docs" else
                 self.view if path.startswith("/view/") else self.page)

        async def with_headers(message: Message) -> None:
            if message["type"] == "http.response.start":
                message["headers"] = [*message.get("headers", ()), *extra]
            await send(message)

        await self.app(scope, receive, with_headers)


class BodyLimit:
    """413 for a request whose declared or streamed body exceeds `limit` bytes (a plain
    ASGI middleware: no per-request task, unlike @app.middleware)."""

    def __init__(self, app: ASGIApp, limit: int) -> None:
        self.app = app
        self.limit = limit

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        headers = dict(scope.get("headers", ()))
        length = headers.get(b"content-length", b"0")
        if not length.isdigit() or int(length) > self.limit:
            response = problems.problem(413, "too-large", "Request body too large",
                                        f"at most {self.limit} bytes")
            await response(scope, receive, send)
            return
        received = 0

        async def counted() -> Message:
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.limit:
                raise HTTPException(413, f"at most {self.limit} bytes")
            return message

        await self.app(scope, counted, send)


def _port_in_use(host: str, port: int) -> str:
    """Why `host:port` cannot be listened on, or "" when it can."""
    try:
        with socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET) as probe:
            probe.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            probe.bind((host, port))
    except OSError as exc:
        return exc.strerror or str(exc)
    return ""


def serve(argv: Sequence[str]) -> int:
    """`armtwin serve [--host H] [--port P] ...`: run until interrupted."""
    import uvicorn

    try:
        settings = Settings.load(argv)
    except ArmtwinError as exc:
        print(f"armtwin serve: {exc}", file=sys.stderr)
        return 2
    os.environ.pop("ARMTWIN_ADMIN_TOKEN", None)  # read: the emulator and the loop never see it
    busy = _port_in_use(settings.host, settings.port)
    if busy:  # before anything starts (uvicorn binds only after the app's start-up)
        print(f"armtwin serve: cannot listen on {settings.host}:{settings.port}: {busy} "
              f"(choose another with --port)", file=sys.stderr)
        return 2
    # the event loop shares the interpreter with the snapshot reader and the 3D view's
    # threads: switch every 1 ms instead of 5, so a thread holding the lock delays the
    # telemetry fan-out by at most that
    sys.setswitchinterval(SWITCH_INTERVAL)
    # no per-message deflate on the telemetry WebSocket: compressing every frame for every
    # client costs the controller PC's CPU, and the API serves a plant network, not the web
    uvicorn.run(create_app(settings), host=settings.host, port=settings.port,
                log_level="warning", ws_per_message_deflate=False, ws=BoundedWebSockets,
                http=guarded_http(settings.header_timeout, settings.body_timeout,
                                  settings.max_connections))
    return 0
