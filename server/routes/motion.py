"""Commanding the arm. Motion needs the operator role, the control lease (X-Lease) and the
manual mode (server/mode.py); stop and e-stop need none of them: every authenticated role
may stop the robot."""

from __future__ import annotations

import asyncio
from typing import Any

from fastapi import APIRouter, HTTPException, Path, Query, Response

from twin.arm.trajectory import sample_count
from twin.errors import Conflict, InvalidInput
from twin.sync.commands import PLANS_KEPT

from .. import offload
from ..context import Ctx, LeaseId, Operator, Principal, Viewer
from ..models import (
    ExecuteRequest,
    JogRequest,
    LeaseModel,
    LeaseState,
    ModeModel,
    ModeRequest,
    MotionPlan,
    Result,
    SuctionRequest,
)
from ..shapes import as_json

router = APIRouter(tags=["motion"])
TIMEOUT = 10.0


def _leased(ctx: Ctx, who: Principal, lease: str | None) -> None:
    ctx.lease.require(who, lease)


def _manual(ctx: Ctx, who: Principal, lease: str | None) -> None:
    """Manual motion needs the lease, the manual mode and a stopped cell (the sequencer owns
    the arm)."""
    _leased(ctx, who, lease)
    ctx.mode.require("manual")
    _cell_stopped(ctx)


def _cell_stopped(ctx: Ctx) -> None:
    mode = ctx.cell.status().run_state
    if mode.value != "stopped":
        raise Conflict(f"the cell is {mode.value}: stop it first (manual motion while the "
                       "sequencer runs would fight it)", state=f"cell {mode.value}")


#: the most samples a motion's plan is sent with (a larger dt for a longer plan)
MAX_MOTION_SAMPLES = 20_000


def _record(ctx: Ctx, who: Principal, name: str, params: dict[str, object],
            result: str) -> None:
    ctx.recorder.command(name, who.name, params, result)


@router.get("/mode", tags=["lease"], response_model=ModeModel,  # (generated)
            summary="The operating mode: manual (the operator's motion) or auto (the cell's)")
def mode(ctx: Ctx, _: Viewer) -> dict[str, Any]:
    return as_json(ctx.mode.current())


@router.put("/mode", tags=["lease"], response_model=ModeModel,  # (generated)
            summary="Switch the operating mode (the lease; the cell stopped, the arm at rest)")
def switch_mode(body: ModeRequest, ctx: Ctx, who: Operator,
                x_lease: LeaseId = None) -> dict[str, Any]:
    _leased(ctx, who, x_lease)
    snapshot = ctx.twin.snapshot()
    before = ctx.mode.current().mode
    state = ctx.mode.switch(body.mode, who.name, ctx.cell.status().run_state.value,
                            snapshot.lifecycle.value if snapshot is not None else "")
    if state.mode != before:
        ctx.recorder.event("mode", who.name, f"{before} -> {state.mode}")
    return as_json(state)


@router.get("/lease", tags=["lease"], summary="Who holds the control lease",
            response_model=LeaseState)
def current_lease(ctx: Ctx, who: Viewer) -> LeaseState:
    lease = ctx.lease.current()
    return LeaseState(holder=lease.holder if lease else None,
                      expires_in=lease.expires - ctx.lease.clock() if lease else None,
                      yours=lease is not None and lease.token_id == who.token_id)


@router.post("/lease", response_model=LeaseModel, tags=["lease"],
             summary="Acquire the exclusive control lease (admins may take it over)")
def acquire(ctx: Ctx, who: Operator, takeover: bool = False) -> LeaseModel:
    lease, previous = ctx.lease.acquire(who, takeover)
    _lease_events(ctx)
    if previous is not None:
        ctx.recorder.event("lease", who.name, f"{who.name} took the lease over from {previous}",
                           previous=previous)
    else:
        ctx.recorder.event("lease", who.name, f"{who.name} took the control lease")
    return LeaseModel(id=lease.id, holder=lease.holder,
                      expires_in=lease.expires - ctx.lease.clock(), took_over=previous)


@router.put("/lease/{lease_id}", response_model=LeaseModel, tags=["lease"],
            summary="Renew the control lease")
def renew(lease_id: str, ctx: Ctx, who: Operator) -> LeaseModel:
    lease = ctx.lease.renew(lease_id, who)
    return LeaseModel(id=lease.id, holder=lease.holder,
                      expires_in=lease.expires - ctx.lease.clock())


@router.delete("/lease/{lease_id}", status_code=204, tags=["lease"],
               summary="Release the control lease")
def release(lease_id: str, ctx: Ctx, who: Operator) -> None:
    ctx.lease.release(lease_id, who)
    ctx.recorder.event("lease", who.name, f"{who.name} released the control lease")


def _lease_events(ctx: Ctx) -> None:
    """Leases that ran out unrenewed, into the record (noticed at the next lease call)."""
    for holder in ctx.lease.lapsed():
        ctx.recorder.event("lease", holder, f"the control lease of {holder} expired "
                           f"(not renewed in {ctx.lease.seconds:g} s)")


@router.post("/motion/enable", response_model=Result, summary="Enable the drives")
def enable(ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> Result:
    _leased(ctx, who, x_lease)
    result = ctx.twin.enable().result(TIMEOUT)
    _record(ctx, who, "enable", {}, str(result))
    return Result(result=result)


#: how long the homing route waits for a refusal (s): the loop answers within a cycle or two
HOME_ANSWER_S = 1.0


@router.post("/motion/home", response_model=Result, status_code=202,
             summary="Home the arm on its limit switches (from enabled, holding; ~10 s)")
def home(ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> Result:
    """Starts the controller's homing cycle and answers "homing" (the twin's state shows
    its progress: lifecycle "homing", then "enabled" with every joint in `homed`), or
    "enabled" if it ended within the wait. In either mode (the cell needs a homed arm to start
    in auto), with the lease and the cell stopped; a refusal is a 409."""
    _leased(ctx, who, x_lease)
    _cell_stopped(ctx)
    future = ctx.twin.home()
    try:
        result = str(future.result(HOME_ANSWER_S))
    except TimeoutError:
        result = "homing"
    _record(ctx, who, "home", {}, result)
    return Result(result=result)


@router.post("/motion/execute", response_model=Result, status_code=202,
             summary="Execute a stored plan (checked in the shadow first)")
def execute(body: ExecuteRequest, ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> Result:
    _manual(ctx, who, x_lease)
    stored = ctx.plan(body.plan_id)
    motion = ctx.twin.execute(stored.trajectory).result(TIMEOUT)
    _record(ctx, who, "execute", {"plan_id": body.plan_id}, f"motion {motion}")
    return Result(result=motion)


@router.post("/motion/jog", response_model=Result,
             summary="Start or renew a jog (it stops 0.2 s after the last renewal)")
def jog(body: JogRequest, ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> Result:
    _manual(ctx, who, x_lease)
    holds = ctx.released_holds
    if holds.released(body.hold):
        raise Conflict("this jog was released: press the button again", state="released")
    result = ctx.twin.jog(body.mode, body.velocity, body.pitch_rate, body.hold or "")
    if holds.released(body.hold):  # its stop came while it was on its way: stop again
        ctx.twin.stop_motion()
        raise Conflict("this jog was released: press the button again", state="released")
    return Result(result=result.result(TIMEOUT))


# Stop and e-stop are coroutines: they run on the event loop itself, never waiting for a
# worker thread that heavy requests (planning, sampling) may all be holding.
@router.post("/motion/stop", response_model=Result,
             summary="Decelerate to a stop (any role, no lease)")
async def stop(ctx: Ctx, who: Viewer,
               hold: str | None = Query(None, min_length=1, max_length=64,
                                        description="the jog hold this stop ends: its "
                                        "renewals are refused from now on")) -> Result:
    if hold is not None:
        ctx.released_holds.release(hold)
    async with asyncio.timeout(TIMEOUT):
        result = await asyncio.wrap_future(ctx.twin.stop_motion())
    _record(ctx, who, "stop", {}, str(result))
    return Result(result=result)


@router.post("/motion/estop", response_model=Result,
             summary="Emergency stop (any role, no lease)")
async def estop(ctx: Ctx, who: Viewer) -> Result:
    ctx.twin.estop(f"{who.name} (API)")
    _record(ctx, who, "estop", {}, "sent")
    return Result(result="estop")


@router.post("/motion/reset", response_model=Result,
             summary="Reset acknowledged faults (the twin and the controller)",
             description="After the fault's cause is gone and `POST /faults/ack`. Answers the "
             "lifecycle after the reset: `enabled` when the drives stayed on, `connected` when "
             "they went off (then `POST /motion/enable`, and `POST /motion/home` where a joint "
             "is not homed). 409 for faults not acknowledged, or a cause still there after 2 s. "
             "A cell run's prompt is then answered with `POST /cell/resolve`.")
def reset(ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> Result:
    _leased(ctx, who, x_lease)
    result = ctx.twin.reset().result(TIMEOUT)
    _record(ctx, who, "reset", {}, str(result))
    return Result(result=result)


@router.post("/suction", response_model=Result, summary="Vacuum on or off")
def suction(body: SuctionRequest, ctx: Ctx, who: Operator, x_lease: LeaseId = None) -> Result:
    _manual(ctx, who, x_lease)
    result = ctx.twin.suction(body.on).result(TIMEOUT)
    _record(ctx, who, "suction", {"on": body.on}, str(result))
    return Result(result=result)


@router.get("/motion/{motion_id}/plan", response_model=MotionPlan,
            summary=f"The plan one of the latest {PLANS_KEPT} motions runs or ran (the cell's "
            "moves too), sampled every dt: what the dashboard plots and the 3D view draws")
async def motion_plan(ctx: Ctx, _: Viewer, motion_id: int = Path(ge=1, le=2**63 - 1),
                      dt: float = Query(0.02, ge=0.002, le=1.0)) -> Response:
    plan = ctx.twin.ran.get(motion_id)
    if plan is None:
        raise HTTPException(404, f"motion {motion_id} is not among the latest {PLANS_KEPT}")
    count = sample_count(plan.duration, dt)
    if count > MAX_MOTION_SAMPLES:
        raise InvalidInput(f"{count} samples at dt {dt:g} s: at most {MAX_MOTION_SAMPLES:,} "
                           f"(raise dt to {plan.duration / (MAX_MOTION_SAMPLES - 1):.4g} s)")
    summary = {"id": motion_id, "profile": plan.profile, "duration": plan.duration, "dt": dt}
    body = await ctx.offload.run(offload.page_json, plan, dt, 0, count, summary)
    return Response(body, media_type="application/json")
