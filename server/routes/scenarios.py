"""Production scenarios in virtual time (twin/scenario.py), run by the server's worker
(server/scenarios.py), never on the live twin: the files offered, runs and their reports,
and a run's cell settings applied to the live cell.

Reading is the viewer's. Running one takes the machine's spare time, not the arm: the
operator role, no lease. Applying a run's settings changes how the live cell moves: the
operator role and the control lease, with the cell stopped; it is recorded (who, when, what
changed).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from typing import Any, TypeVar

from fastapi import APIRouter, HTTPException
from fastapi.responses import Response

from ..context import Ctx, LeaseId, Operator, Viewer
from ..models import CellSettingsModel, ScenarioFileModel, ScenarioRequest, ScenarioRunModel
from ..shapes import as_json

router = APIRouter(tags=["scenarios"])
T = TypeVar("T")


def _found(lookup: Callable[[], T]) -> T:
    try:
        return lookup()
    except LookupError as exc:
        raise HTTPException(404, str(exc)) from None


@router.get("/scenarios", response_model=list[ScenarioFileModel],  # type: ignore[valid-type]
            summary="The scenario files offered (the server's scenarios folder)")
def files(ctx: Ctx, _: Viewer) -> list[dict[str, Any]]:
    return [as_json(f) for f in ctx.scenarios.files()]


@router.get("/scenarios/runs", response_model=list[ScenarioRunModel],  # type: ignore[valid-type]
            summary="The scenario runs kept, newest first")
def runs(ctx: Ctx, _: Viewer) -> list[dict[str, Any]]:
    return [as_json(r) for r in ctx.scenarios.runs()]


@router.post("/scenarios/runs", response_model=ScenarioRunModel, status_code=202,
             summary="Run a scenario in virtual time on the server's worker (queued; 422 for "
                     "a file that cannot run, naming its key and line)")
def submit(body: ScenarioRequest, ctx: Ctx, who: Operator) -> dict[str, Any]:
    run = ctx.scenarios.submit(body.scenario, body.text, who.name)
    ctx.recorder.event("scenario", who.name, f"scenario run {run.id} of {run.scenario}"
                       f"{' (edited)' if run.edited else ''} queued", run=run.id)
    data: dict[str, Any] = as_json(run)
    return data


@router.get("/scenarios/runs/{run_id}", response_model=ScenarioRunModel,
            summary="A scenario run: its state, progress and figures")
def run(run_id: int, ctx: Ctx, _: Viewer) -> dict[str, Any]:
    data: dict[str, Any] = as_json(_found(lambda: ctx.scenarios.get(run_id)))
    return data


@router.delete("/scenarios/runs/{run_id}", response_model=ScenarioRunModel,
               summary="Cancel a queued scenario run, or stop a running one")
def cancel(run_id: int, ctx: Ctx, who: Operator) -> dict[str, Any]:
    run = _found(lambda: ctx.scenarios.cancel(run_id))
    ctx.recorder.event("scenario", who.name, f"scenario run {run_id} cancelled", run=run_id)
    data: dict[str, Any] = as_json(run)
    return data


@router.get("/scenarios/runs/{run_id}/report", summary="A finished run's report.json (409 "
            "before it is done): phases, timeline, every piece's fate")
def report(run_id: int, ctx: Ctx, _: Viewer) -> dict[str, Any]:
    data: dict[str, Any] = json.loads(_found(lambda: ctx.scenarios.report(run_id)).read_text())
    return data


@router.get("/scenarios/runs/{run_id}/report.html", response_class=Response,
            responses={200: {"content": {"text/html": {}}}},
            summary="A finished run's report as one page with its plots (a download)")
def report_page(run_id: int, ctx: Ctx, _: Viewer) -> Response:
    path = _found(lambda: ctx.scenarios.report(run_id, "report.html"))
    return Response(path.read_bytes(), media_type="text/html", headers={
        "Content-Disposition": f'attachment; filename="scenario-run-{run_id}.html"'})


@router.post("/scenarios/runs/{run_id}/apply", response_model=CellSettingsModel,
             summary="Apply a run's cell settings to the live cell (the cell stopped; "
                     "recorded)")
def apply(run_id: int, ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> dict[str, Any]:
    ctx.lease.require(who, x_lease)
    settings = _found(lambda: ctx.scenarios.settings(run_id))
    before = ctx.cell.settings
    ctx.cell.configure(settings)
    changed = {f.name: [getattr(before, f.name), getattr(settings, f.name)]
               for f in dataclasses.fields(settings)
               if getattr(before, f.name) != getattr(settings, f.name)}
    ctx.recorder.command("cell.configure", who.name, {"run": run_id, "changed": changed},
                         "stopped")
    ctx.recorder.event("scenario", who.name, f"the cell's settings of scenario run {run_id} "
                       f"applied: " + (", ".join(f"{k} {a} -> {b}" for k, (a, b) in
                                                 changed.items()) or "none changed"),
                       run=run_id, changed=changed)
    data: dict[str, Any] = as_json(settings)
    return data
