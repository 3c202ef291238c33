"""Errors as RFC 9457 problem details (application/problem+json), mapped in one place.

Each typed error of `twin` has a stable `type` (a URI under /problems/) and a status:
bad input 422, a state conflict 409, the controller unreachable 503, a timeout 504. A
command the twin does not answer in time is a 504 and anything unforeseen a 500, both as
problems that carry the twin's active faults: no plain-text 500 ever leaves the API.
"""

from __future__ import annotations

import sys
import traceback
from typing import Any

from fastapi import APIRouter, FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException

from twin.errors import (
    ArmtwinError,
    Conflict,
    DescriptionError,
    InvalidInput,
    JointLimitError,
    LinkDown,
    LinkTimeout,
    StorageError,
    TrajectoryRefused,
    Unreachable,
)

MEDIA_TYPE = "application/problem+json"
#: error class -> (status, type slug, title); the first matching class in order wins
MAPPING: list[tuple[type[ArmtwinError], int, str, str]] = [
    (JointLimitError, 422, "joint-limit", "A joint value is outside its limits"),
    (InvalidInput, 422, "invalid-input", "The request is not valid"),
    (Unreachable, 422, "unreachable", "The target is outside the workspace"),
    (TrajectoryRefused, 422, "trajectory-refused", "The trajectory cannot be executed"),
    (Conflict, 409, "conflict", "The twin's state does not allow this now"),
    (LinkDown, 503, "link-down", "The controller is not connected"),
    (LinkTimeout, 504, "timeout", "The controller did not answer in time"),
    (DescriptionError, 500, "description", "The robot description is invalid"),
    (StorageError, 507, "storage", "The record cannot be written (disk full?)"),
]
EXTRA = ("distance", "joint", "value", "limit", "reason", "sample", "time", "state")


def problem(status: int, slug: str, title: str, detail: str,
            **extra: Any) -> JSONResponse:
    body = {"type": f"/problems/{slug}", "title": title, "status": status, "detail": detail,
            **{k: v for k, v in extra.items() if v is not None}}
    return JSONResponse(body, status_code=status, media_type=MEDIA_TYPE)


def _field_error(error: dict[str, Any]) -> dict[str, str]:
    """One of pydantic's errors as {field, message}: the field's dotted path in the body or
    the request (a body that is not JSON at all names no field, and says where it broke)."""
    loc = error.get("loc", ())
    if error.get("type") == "json_invalid":  # loc: ("body", offset)
        at = f" at character {loc[-1]}" if len(loc) > 1 else ""
        why = error.get("ctx", {}).get("error", "")
        return {"field": "", "message": f"the body is not valid JSON{at}"
                                        f"{': ' + why if why else ''}"}
    return {"field": ".".join(str(p) for p in loc if p != "body"),
            "message": error.get("msg", "")}


def http_problem(error: HTTPException) -> JSONResponse:
    """An HTTPException as problem+json (REST's answer, and a refused WebSocket's)."""
    slugs = {401: "unauthorized", 403: "forbidden", 404: "not-found", 405: "not-allowed",
             413: "too-large"}
    response = problem(error.status_code, slugs.get(error.status_code, "http"),
                       str(error.detail), str(error.detail))
    for name, value in (error.headers or {}).items():  # Retry-After, say
        response.headers[name] = value
    if error.status_code == 401:
        response.headers["WWW-Authenticate"] = "Bearer"
    return response


def for_error(error: ArmtwinError) -> JSONResponse:
    for cls, status, slug, title in MAPPING:
        if isinstance(error, cls):
            extra = {k: getattr(error, k) for k in EXTRA if hasattr(error, k)}
            return problem(status, slug, title, str(error), **extra)
    return problem(400, "error", "The request failed", str(error))


def _active_faults(request: Request) -> list[dict[str, Any]]:
    """The twin's active faults (code, message), or none when it has no state."""
    context = getattr(request.app.state, "context", None)
    snapshot = context.twin.snapshot() if context is not None else None
    if snapshot is None:
        return []
    return [{"code": f.code, "message": f.message} for f in snapshot.faults]


def install(app: FastAPI) -> None:
    """Register the handlers: typed errors, validation errors, HTTP errors, timeouts and
    anything unforeseen."""

    @app.exception_handler(TimeoutError)
    async def timeout(request: Request, error: TimeoutError) -> JSONResponse:
        return problem(504, "timeout", "The twin did not answer in time",
                       str(error) or "the control loop did not answer the command in time",
                       faults=_active_faults(request))

    @app.exception_handler(Exception)
    async def unforeseen(request: Request, error: Exception) -> JSONResponse:
        print(f"armtwin: {request.method} {request.url.path} failed:\n"
              + "".join(traceback.format_exception(error)), file=sys.stderr, flush=True)
        return problem(500, "internal", "The server failed to handle the request",
                       f"{type(error).__name__}: {error}", faults=_active_faults(request))

    @app.exception_handler(ArmtwinError)
    async def armtwin_error(_: Request, error: ArmtwinError) -> JSONResponse:
        return for_error(error)

    @app.exception_handler(RequestValidationError)
    async def validation_error(_: Request, error: RequestValidationError) -> JSONResponse:
        errors = [_field_error(e) for e in error.errors()]
        detail = "; ".join(f"{e['field']}: {e['message']}" if e["field"] else e["message"]
                           for e in errors) or "invalid"
        return problem(422, "validation", "The request is not valid", detail, errors=errors)

    @app.exception_handler(HTTPException)
    async def http_error(_: Request, error: HTTPException) -> JSONResponse:
        return http_problem(error)


#: routes that wait for the control loop (409 when its state refuses, 503 without a
#: controller, 504 when it does not answer), and routes whose state may refuse (409)
TWIN_COMMANDS = ("/motion/", "/suction", "/faults/{fault_id}/ack", "/cell/start",
                 "/cell/resume", "/cell/step", "/cell/resolve")
STATE_CONFLICTS = ("/twin/state", "/twin/link", "/faults", "/lease", "/cell/pause",
                   "/cell/stop", "/cell/jobs", "/trajectories", "/scenarios/runs")


def as_served(app: FastAPI) -> None:
    """The OpenAPI says what the server does. An error's body is problem+json alone (FastAPI
    lists its own application/json HTTPValidationError for a 422, and each problem's model
    as JSON beside it, neither of which the server sends); /health's 503 is its Health body,
    kept. X-Lease is required where it is taken: every such route refuses a call without it
    (409, take the lease first: the state a client acts on, as for another's lease)."""
    generate = app.openapi
    problem = {MEDIA_TYPE: {"schema": {"$ref": "#/components/schemas/Problem"}}}

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = generate()  # (cached by FastAPI: changed here once)
            for operations in schema.get("paths", {}).values():
                for operation in operations.values():
                    for status, response in operation.get("responses", {}).items():
                        refs = {c.get("schema", {}).get("$ref", "")
                                for c in response.get("content", {}).values()}
                        if status[:1] in "45" and refs <= {
                                "#/components/schemas/Problem",
                                "#/components/schemas/HTTPValidationError"}:
                            response["content"] = problem
                    for parameter in operation.get("parameters", []):
                        if parameter["name"] == "X-Lease" and parameter["in"] == "header":
                            parameter["required"] = True
                            parameter["schema"] = {"type": "string"}
            schema.get("components", {}).get("schemas", {}).pop("HTTPValidationError", None)
        return generate()

    app.openapi = openapi  # type: ignore[method-assign]


def document(router: APIRouter) -> None:
    """Give each route the problems it can return in the OpenAPI schema: 401 and 429 where a
    token is needed, 403 above the viewer role, 404 for ids, 413 and 422 for bodies and
    parameters, 409/503/504 for what the twin decides, 507 where the record is written."""
    from fastapi.routing import APIRoute

    from .models import PROBLEMS

    for route in router.routes:
        if not isinstance(route, APIRoute):
            continue
        path, dependant, methods = route.path, route.dependant, route.methods or set()
        calls = _calls(dependant)
        codes = set()
        if any(getattr(c, "__name__", "") == "principal" for c in calls):
            codes |= {401, 429}
        if any(getattr(c, "minimum", 1) > 1 for c in calls):
            codes.add(403)
        if dependant.path_params:
            codes |= {404, 422}
        if dependant.body_params:
            codes |= {413, 422}
        if dependant.query_params:
            codes.add(422)
        if any(p.alias == "X-Lease" for p in dependant.header_params):
            codes |= {409, 422}  # 409: without the lease, or another's
        if path == "/motion/stop":  # always allowed: only the loop's silence stands in the way
            codes |= {503, 504}
        elif path.startswith(TWIN_COMMANDS) and path != "/motion/estop":  # e-stop: never fails
            codes |= {409, 503, 504}
        if (path.startswith(STATE_CONFLICTS) and methods != {"GET"}) or \
                path in ("/twin/state", "/twin/link", "/faults") or \
                path.endswith(("/report", "/report.html")):
            codes.add(409)
        if path.startswith(("/cell/jobs", "/cell/start")) and methods & {"POST", "DELETE"}:
            codes.add(507)
        route.responses = {**{c: PROBLEMS[c] for c in sorted(codes)}, **route.responses}


def _calls(dependant: Any) -> list[Any]:
    """Every dependency's callable under `dependant`, depth first."""
    found = []
    for sub in dependant.dependencies:
        found.append(sub.call)
        found += _calls(sub)
    return found
