"""Commanding the arm. Motion needs the operator role and the control lease (X-Lease);
stop and e-stop need neither: every authenticated role may stop the robot."""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Query

from twin.errors import Conflict

from ..context import Ctx, LeaseId, Operator, Principal, Viewer
from ..models import ExecuteRequest, JogRequest, LeaseModel, LeaseState, Result, SuctionRequest

router = APIRouter(tags=["motion"])
TIMEOUT = 10.0


def _leased(ctx: Ctx, who: Principal, lease: str | None) -> None:
    ctx.lease.require(who, lease)


def _manual(ctx: Ctx, who: Principal, lease: str | None) -> None:
    """Manual motion needs the lease and a stopped cell (the sequencer owns the arm)."""
    _leased(ctx, who, lease)
    mode = ctx.cell.status().mode
    if mode.value != "stopped":
        raise Conflict(f"the cell is {mode.value}: stop it first (manual motion while the "
                       "sequencer runs would fight it)", state=f"cell {mode.value}")


def _record(ctx: Ctx, who: Principal, name: str, params: dict[str, object],
            result: str) -> None:
    ctx.recorder.command(name, who.name, params, result)


@router.get("/lease", tags=["lease"], summary="Who holds the control lease",
            response_model=LeaseState)
def current_lease(ctx: Ctx, _: Viewer) -> LeaseState:
    lease = ctx.lease.current()
    return LeaseState(holder=lease.holder if lease else None,
                      expires_in=lease.expires - ctx.lease.clock() if lease else None)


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
    result = ctx.twin.jog(body.mode, body.velocity, body.pitch_rate)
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
             summary="Reset acknowledged faults (the twin and the controller)")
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
