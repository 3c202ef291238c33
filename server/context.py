"""What the routes share: settings, the twin (its loop in a child process), tokens, the
lease, the stored plans, the recorder, the cell and its ledger, the worker process for heavy
requests, the scenario runs; and the FastAPI dependencies over them."""

from __future__ import annotations

import base64
import itertools
import threading
import uuid
from collections import OrderedDict
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from math import ceil
from typing import TYPE_CHECKING, Annotated
from urllib.parse import urlsplit

from fastapi import Depends, Header, HTTPException, Request, WebSocket
from fastapi.security import HTTPAuthorizationCredentials, HTTPBearer

from twin.arm.model import ArmModel
from twin.arm.trajectory import JointTrajectory, sample_count
from twin.cell.ledger import Ledger
from twin.cell.packml import ShiftLedger
from twin.cell.sequencer import Cell
from twin.emulator.process import EmulatorProcess
from twin.errors import InvalidInput
from twin.health.monitor import HealthMonitor
from twin.layout import CellLayout
from twin.record.store import Recorder
from twin.sync.process import SyncProcess

from .auth import AuthThrottle, Principal, Role, TokenStore
from .lease import ControlLease, ReleasedHolds
from .mode import OperatingMode
from .offload import Offload
from .poses import PoseStore
from .scenarios import ScenarioRunner
from .settings import Settings

if TYPE_CHECKING:
    from .view import View
    from .webhooks import Webhooks

#: stored plans kept (oldest dropped first)
MAX_PLANS = 200
#: the most samples one plan may have at its dt (a 422 names duration and dt beyond it) ...
MAX_PLAN_SAMPLES = 200_000
#: ... and all stored plans together (the oldest are dropped first)
MAX_STORED_SAMPLES = 2_000_000


@dataclass
class StoredPlan:
    id: int
    kind: str
    trajectory: JointTrajectory
    dt: float

    @property
    def samples(self) -> int:
        """How many samples the plan has at its dt (the last at its duration)."""
        return sample_count(self.trajectory.duration, self.dt)


def check_plan_size(duration: float, dt: float) -> None:
    """InvalidInput when a plan of `duration` s sampled every `dt` s has too many samples."""
    ratio = duration / dt
    if not ratio < MAX_PLAN_SAMPLES:
        raise InvalidInput(f"duration {duration:g} s at dt {dt:g} s gives "
                           f"{ratio + 1:.4g} samples; a stored plan has at most "
                           f"{MAX_PLAN_SAMPLES:,} (raise dt or shorten the plan)")


@dataclass
class Context:
    settings: Settings
    model: ArmModel
    layout: CellLayout
    twin: SyncProcess
    tokens: TokenStore
    lease: ControlLease
    recorder: Recorder
    ledger: Ledger
    cell: Cell
    offload: Offload
    poses: PoseStore
    mode: OperatingMode
    scenarios: ScenarioRunner
    health: HealthMonitor
    emulator: EmulatorProcess | None = None
    view: View | None = None  # the viser 3D view (its ghost previews plans)
    webhooks: Webhooks | None = None  # the MES's webhooks (--webhooks), if any
    line: ShiftLedger | None = None  # the cell as a line machine: PackML, the shift's OEE
    session: str = field(default_factory=lambda: uuid.uuid4().hex)
    throttle: AuthThrottle = field(default_factory=AuthThrottle)
    released_holds: ReleasedHolds = field(default_factory=ReleasedHolds)
    plans: OrderedDict[int, StoredPlan] = field(default_factory=OrderedDict)
    _plan_ids: itertools.count[int] = field(default_factory=lambda: itertools.count(1))
    _lock: threading.Lock = field(default_factory=threading.Lock)
    _stored_samples: int = 0

    def store_plan(self, kind: str, trajectory: JointTrajectory, dt: float) -> StoredPlan:
        with self._lock:
            plan = StoredPlan(next(self._plan_ids), kind, trajectory, dt)
            self.plans[plan.id] = plan
            self._stored_samples += plan.samples
            while len(self.plans) > MAX_PLANS or self._stored_samples > MAX_STORED_SAMPLES:
                _, dropped = self.plans.popitem(last=False)
                self._stored_samples -= dropped.samples
            return plan

    def drop_plan(self, plan_id: int) -> None:
        with self._lock:
            dropped = self.plans.pop(plan_id, None)
            if dropped is not None:
                self._stored_samples -= dropped.samples

    def plan(self, plan_id: int) -> StoredPlan:
        with self._lock:
            found = self.plans.get(plan_id)
        if found is None:
            raise HTTPException(404, f"no stored plan {plan_id}")
        return found


async def context(request: Request) -> Context:
    ctx: Context = request.app.state.context
    return ctx


def authenticate(ctx: Context, authorization: str | None, address: str) -> Principal:
    """The caller of a valid bearer token (always let through: an address that guesses does
    not lock out the operator beside it, behind the same NAT, on the same HMI PC, or a page of
    their own with a stale token); 401 for none or a wrong one, 429 with Retry-After for an
    address that guessed wrong too often (AuthThrottle). A 256-bit token cannot be guessed: what
    the throttle stops is the log flood, and a guess costs one hash."""
    if not authorization or not authorization.lower().startswith("bearer "):
        raise HTTPException(401, "a bearer token is required")
    principal = ctx.tokens.verify(authorization[7:].strip())
    if principal is not None:
        return principal
    wait = ctx.throttle.retry_after(address)
    if wait > 0:
        raise HTTPException(429, f"too many failed authentications from {address}: try again "
                                 f"in {ceil(wait)} s", headers={"Retry-After": f"{ceil(wait)}"})
    ctx.throttle.failed(address, "unknown token")
    raise HTTPException(401, "unknown token")


#: the bearer scheme, declared so that the OpenAPI docs have an Authorize button (the
#: check itself is `authenticate`'s)
BEARER = HTTPBearer(auto_error=False, description="an armtwin token (`armtwin token create`, "
                    "POST /tokens, or the one `armtwin serve` printed)")


async def principal(request: Request, ctx: Annotated[Context, Depends(context)],
                    credentials: Annotated[HTTPAuthorizationCredentials | None,
                                           Depends(BEARER)] = None) -> Principal:
    header = f"Bearer {credentials.credentials}" if credentials is not None else None
    return authenticate(ctx, header, request.client.host if request.client else "")


#: the WebSocket subprotocol a page offers with its token (browsers cannot set headers on a
#: WebSocket, and a token in the URL ends up in access logs): ["armtwin", TOKEN_PROTOCOL +
#: base64url(token) without padding]; the server answers "armtwin"
SUBPROTOCOL = "armtwin"
TOKEN_PROTOCOL = "armtwin.token."


def websocket_token(websocket: WebSocket) -> str | None:
    """The token a WebSocket client offered as a subprotocol, if any (None if malformed)."""
    for protocol in websocket.scope.get("subprotocols", ()):  # (the ASGI server parsed them)
        if protocol.startswith(TOKEN_PROTOCOL):
            encoded = protocol[len(TOKEN_PROTOCOL):]
            try:
                return base64.urlsafe_b64decode(encoded + "=" * (-len(encoded) % 4)).decode()
            except (ValueError, UnicodeDecodeError):
                return None
    return None


def websocket_principal(websocket: WebSocket) -> Principal:
    """A WebSocket's token: offered as a subprotocol (the dashboard's way: not in the URL),
    in an Authorization header (a gateway), or as ?token= (scripts; it reaches access logs)."""
    ctx: Context = websocket.app.state.context
    token = websocket_token(websocket) or websocket.query_params.get("token")
    header = f"Bearer {token}" if token else websocket.headers.get("authorization")
    return authenticate(ctx, header, websocket.client.host if websocket.client else "")


def role(minimum: Role) -> Callable[[Principal], Awaitable[Principal]]:
    """A dependency admitting `minimum` and higher roles (403 otherwise)."""

    async def check(who: Annotated[Principal, Depends(principal)]) -> Principal:
        if who.role < minimum:
            raise HTTPException(403, f"{minimum.name.lower()} role required; "
                                     f"{who.name!r} is a {who.role.name.lower()}")
        return who

    check.minimum = minimum  # type: ignore[attr-defined]  # for the docs (problems.document)
    return check


Ctx = Annotated[Context, Depends(context)]
Viewer = Annotated[Principal, Depends(role(Role.VIEWER))]
Operator = Annotated[Principal, Depends(role(Role.OPERATOR))]
Admin = Annotated[Principal, Depends(role(Role.ADMIN))]
LeaseId = Annotated[str | None, Header(
    alias="X-Lease", description="the control lease's id: a route that takes it refuses a call "
    "without it (409: take the lease first)")]


def origin_allowed(websocket: WebSocket, allowed: tuple[str, ...]) -> bool:
    """A browser's Origin must be this server itself or one of the allowed origins; a client
    that sends none (a gateway, a script) is not a browser page and is let through."""
    origin = websocket.headers.get("origin")
    if origin is None:
        return True
    host = websocket.headers.get("host", "")
    return origin in allowed or urlsplit(origin).netloc == host
