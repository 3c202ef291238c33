"""The pick-and-place cell: its state and commands, MES jobs and the pieces' record.

Starting, resuming, single steps and answers to the operator's prompts move the robot: the
operator role and the control lease. Pausing and stopping (at the end of the cycle) are
always allowed to every role, like stopping the arm. A MES/PLC gateway submits jobs with an
operator token; submitting moves nothing, so it needs no lease.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Query
from pydantic import BaseModel

from twin.cell.status import CellStatus
from twin.errors import Conflict, InvalidInput

from ..context import Ctx, LeaseId, Operator, Principal, Viewer
from ..models import (
    CellSettingsModel,
    CellState,
    Job,
    JobRequest,
    LineState,
    PieceRecord,
    ResolveRequest,
)
from ..shapes import as_json

router = APIRouter(prefix="/cell", tags=["cell"])


def _state(status: CellStatus) -> BaseModel:
    return CellState.model_validate(as_json(status))


def _command(ctx: Ctx, who: Principal, name: str, status: CellStatus, **params: Any) -> BaseModel:
    ctx.recorder.command(f"cell.{name}", who.name, params, status.run_state.value)
    return _state(status)


@router.get("", response_model=CellState, summary="The cell's state, metrics and racks")
def cell_state(ctx: Ctx, _: Viewer) -> BaseModel:
    return _state(ctx.cell.status())


@router.get("/line", response_model=LineState,
            summary="The cell as a line machine: its PackML state and unit mode, this shift's "
            "time per state and OEE, and the last shift's (docs/plant-floor.md)")
def line(ctx: Ctx, _: Viewer) -> BaseModel:
    if ctx.line is None or ctx.line.state is None:
        raise Conflict("the twin has no state yet", state="starting")
    status = ctx.line.status(ctx.ledger.counts_between, ctx.mode.current().mode)
    return LineState.model_validate(as_json(status))


@router.get("/settings", response_model=CellSettingsModel,
            summary="The cell's settings (m, m/s, N, s, kPa; a scenario run's may be applied)")
def settings(ctx: Ctx, _: Viewer) -> dict[str, Any]:
    data: dict[str, Any] = as_json(ctx.cell.settings)
    return data


@router.post("/start", response_model=CellState,
             summary="Start the cell (in auto mode; it enables the drives, runs the input belt)")
def start(ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> BaseModel:
    ctx.lease.require(who, x_lease)
    ctx.mode.require("auto")
    return _command(ctx, who, "start", ctx.cell.start())


@router.post("/pause", response_model=CellState,
             summary="Pause at the next phase boundary (any role, no lease)")
def pause(ctx: Ctx, who: Viewer) -> BaseModel:
    return _command(ctx, who, "pause", ctx.cell.pause())


@router.post("/resume", response_model=CellState, summary="Resume a paused cell")
def resume(ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> BaseModel:
    ctx.lease.require(who, x_lease)
    ctx.mode.require("auto")
    return _command(ctx, who, "resume", ctx.cell.resume())


@router.post("/stop", response_model=CellState,
             summary="Stop at the end of the cycle (any role, no lease)")
def stop(ctx: Ctx, who: Viewer) -> BaseModel:
    return _command(ctx, who, "stop", ctx.cell.stop())


@router.post("/step", response_model=CellState,
             summary="While paused: run one phase, then pause again")
def step(ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> BaseModel:
    ctx.lease.require(who, x_lease)
    ctx.mode.require("auto")
    return _command(ctx, who, "step", ctx.cell.step())


@router.post("/resolve", response_model=CellState,
             summary="Answer the operator prompt (retry, scrap, abort, continue, emptied)")
def resolve(body: ResolveRequest, ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> BaseModel:
    ctx.lease.require(who, x_lease)
    return _command(ctx, who, "resolve", ctx.cell.resolve(body.action), action=body.action)


@router.get("/jobs", summary="The MES jobs' ids, oldest first")
def jobs(ctx: Ctx, _: Viewer) -> list[str]:
    return ctx.ledger.jobs()


@router.post("/jobs", response_model=Job, status_code=201,
             summary="Submit a MES job: the pieces to expect, blank or scrap")
def submit_job(body: JobRequest, ctx: Ctx, who: Operator) -> Any:
    if (body.pieces is None) == (body.next is None):
        raise InvalidInput("a job gives either `pieces` (ids and kinds) or `next` (the next N "
                           "pieces)")
    pieces: list[tuple[int, str]] = [(p.id, p.kind) for p in body.pieces or []]
    job = ctx.ledger.submit_job(body.id, pieces, body.at_end, body.next)
    what = f"{len(pieces)} pieces" if body.next is None else f"the next {body.next} pieces"
    ctx.recorder.event("job", who.name, f"job {body.id!r} with {what}", job=body.id)
    return as_json(job)


@router.get("/jobs/{job_id}", response_model=Job, summary="A job and each piece's status")
def job(job_id: str, ctx: Ctx, _: Viewer) -> Any:
    try:
        return as_json(ctx.ledger.job(job_id))
    except InvalidInput:
        raise HTTPException(404, f"no job {job_id!r}") from None


@router.delete("/jobs/{job_id}", response_model=Job,
               summary="Cancel a job not complete: it claims and expects no more pieces")
def cancel_job(job_id: str, ctx: Ctx, who: Operator) -> Any:
    try:
        job = ctx.ledger.cancel_job(job_id, who.name)
    except LookupError:
        raise HTTPException(404, f"no job {job_id!r}") from None
    ctx.recorder.command("cell.cancel_job", who.name, {"job": job_id}, "cancelled")
    ctx.recorder.event("job", who.name, f"job {job_id!r} cancelled with {job.done} of "
                       f"{job.wanted} pieces done", job=job_id)
    return as_json(job)


@router.get("/parts", response_model=list[PieceRecord],  # type: ignore[valid-type]  # (generated)
            summary="The pieces that entered the cell, newest first")
def parts(ctx: Ctx, _: Viewer,
          status: Annotated[str | None, Query(
              pattern="^(in_cell|placed|scrapped|failed)$")] = None,
          limit: Annotated[int, Query(ge=1, le=1000)] = 100,
          offset: Annotated[int, Query(ge=0, le=1_000_000_000)] = 0) -> list[dict[str, Any]]:
    return [as_json(r) for r in ctx.ledger.history(limit, offset, status)]
