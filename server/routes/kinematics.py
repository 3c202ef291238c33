"""The robot, its kinematics and trajectory planning (viewer role: nothing moves)."""

from __future__ import annotations

import asyncio
from collections.abc import AsyncIterator

import numpy as np
from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from twin.arm.ik import ik_closed_form, ik_numeric
from twin.arm.kinematics import (
    jacobian,
    jacobian_position,
    singularity,
    tool_pitch,
    tool_point,
    tool_pose,
)
from twin.arm.trajectory import PointToPoint
from twin.errors import Conflict, InvalidInput

from .. import offload
from ..context import Ctx, StoredPlan, Viewer, check_plan_size
from ..models import (
    FKRequest,
    FKResponse,
    IKRequest,
    IKResponse,
    IKSolutionModel,
    JacobianResponse,
    PlanDetail,
    PlanPoint,
    PlanRequest,
    PlanSummary,
    RobotInfo,
)

router = APIRouter(tags=["robot"])
#: samples in one page of a plan's JSON detail (about 3 MB) and in one chunk of its CSV
PAGE_SAMPLES = 10_000
CSV_CHUNK = 5_000


@router.get("/robot", summary="Joints, limits, dimensions, DH table, named poses",
            response_model=RobotInfo)
async def robot(ctx: Ctx, _: Viewer) -> dict[str, object]:
    m = ctx.model
    lim = m.limits
    return {
        "name": m.name,
        "joints": [{"name": n, "lower": lim.lower[i], "upper": lim.upper[i],
                    "velocity": lim.velocity[i], "acceleration": lim.acceleration[i],
                    "jerk": lim.jerk[i], "effort": lim.effort[i]}
                   for i, n in enumerate(m.joint_names)],
        "dimensions": {"L1": m.L1, "L2": m.L2, "L3": m.L3, "L4": m.L4, "reach": m.reach},
        "dh_table": [row._asdict() for row in m.dh_table()],
        "named_poses": {k: list(v) for k, v in m.named_poses.items()},
    }


@router.post("/kinematics/fk", response_model=FKResponse, summary="Forward kinematics")
async def fk(body: FKRequest, ctx: Ctx, _: Viewer) -> FKResponse:
    q = ctx.model.check_joints(body.joints)
    point = tool_point(ctx.model, q).tolist()
    return FKResponse(joints=q.tolist(), point=point, position=point,
                      pitch=tool_pitch(ctx.model, q), T=tool_pose(ctx.model, q).tolist())


@router.post("/kinematics/ik", response_model=IKResponse, summary="Inverse kinematics")
def ik(body: IKRequest, ctx: Ctx, _: Viewer) -> IKResponse:
    near = ctx.model.check_joints(body.near, within_limits=False, what="near") \
        if body.near is not None else None
    if body.pitch is None or body.method == "numeric":
        result = ik_numeric(ctx.model, body.point, body.pitch, q0=near)
    else:
        result = ik_closed_form(ctx.model, body.point, body.pitch, near=near)
    if not result.success:
        raise InvalidInput(result.reason)
    chosen = result.solutions if body.all else result.solutions[:1]
    return IKResponse(point=body.point, position=body.point, pitch=body.pitch,
                      iterations=result.iterations,
                      solutions=[IKSolutionModel.model_validate(s, from_attributes=True)
                                 for s in chosen])


@router.post("/kinematics/jacobian", response_model=JacobianResponse,
             summary="Jacobians, manipulability and singularity")
async def jacobians(body: FKRequest, ctx: Ctx, _: Viewer) -> JacobianResponse:
    q = ctx.model.check_joints(body.joints)
    report = singularity(ctx.model, q)
    return JacobianResponse(joints=q.tolist(), geometric=jacobian(ctx.model, q).tolist(),
                            position=jacobian_position(ctx.model, q).tolist(),
                            manipulability=report.manipulability, singular=report.singular,
                            reasons=list(report.reasons))


def _joints(ctx: Ctx, where: PlanPoint, what: str) -> np.ndarray:
    if where.current:
        snapshot = ctx.twin.snapshot()
        if snapshot is None:
            raise Conflict("the twin has no state yet", state="disconnected")
        return np.array(snapshot.q_command)
    if where.pose is not None:
        return ctx.poses.joints(where.pose)
    if where.joints is not None:
        return ctx.model.check_joints(where.joints, what=what)
    assert where.point is not None
    raise InvalidInput(f"{what}: a joint plan takes current, a pose or joints; use kind "
                       f"'line' for points")


def _point(ctx: Ctx, where: PlanPoint, what: str) -> np.ndarray:
    if where.point is not None:
        return np.array(where.point)
    return tool_point(ctx.model, _joints(ctx, where, what), check_limits=False)


@router.post("/trajectories", response_model=PlanSummary, status_code=201,
             tags=["trajectories"], summary="Plan and store a joint or straight-line motion")
async def plan(body: PlanRequest, ctx: Ctx, _: Viewer) -> PlanSummary:
    if body.duration is not None:  # refused before any work
        check_plan_size(body.duration, body.dt)
    near = None
    if body.kind == "joint":
        start = _joints(ctx, body.start, "start")
        if body.goal.point is not None:
            goal = ik_closed_form(ctx.model, body.goal.point, body.pitch, near=start).joints
        else:
            goal = _joints(ctx, body.goal, "goal")
    else:
        near = _joints(ctx, body.start, "start") if body.start.point is None else None
        start, goal = _point(ctx, body.start, "start"), _point(ctx, body.goal, "goal")
    # the planning itself (a line checks every sample) in the worker process
    trajectory = await ctx.offload.run(offload.plan, ctx.model, body.kind, start, goal, {
        "profile": body.profile, "timing": body.timing, "pitch": body.pitch,
        "duration": body.duration, "near": near, "dt": body.dt})
    check_plan_size(trajectory.duration, body.dt)
    stored = ctx.store_plan(body.kind, trajectory, body.dt)
    if ctx.view is not None:
        await asyncio.to_thread(ctx.view.preview, trajectory)
    return _summary(stored)


def _summary(stored: StoredPlan) -> PlanSummary:
    t = stored.trajectory
    coefficients = t.coefficients if isinstance(t, PointToPoint) else None
    line = stored.kind == "line"
    return PlanSummary(id=stored.id, kind=stored.kind, profile=None if line else t.profile,
                       timing=t.profile if line else None, duration=t.duration,
                       samples=stored.samples,
                       coefficients=None if coefficients is None else coefficients.tolist())


@router.get("/trajectories/{plan_id}.csv", response_class=StreamingResponse,
            tags=["trajectories"], summary="A stored plan's samples as CSV (streamed)",
            responses={200: {"content": {"text/csv": {}}}})
async def plan_csv(plan_id: int, ctx: Ctx, _: Viewer) -> StreamingResponse:
    stored = ctx.plan(plan_id)

    async def chunks() -> AsyncIterator[bytes]:  # made in the worker process, one at a time
        for first in range(0, stored.samples, CSV_CHUNK):
            yield await ctx.offload.run(offload.csv_chunk, stored.trajectory, stored.dt, first,
                                        CSV_CHUNK)

    return StreamingResponse(chunks(), media_type="text/csv")


@router.get("/trajectories/{plan_id}", response_model=PlanDetail, tags=["trajectories"],
            summary="A stored plan with a page of its samples")
async def plan_detail(plan_id: int, ctx: Ctx, _: Viewer, offset: int = Query(0, ge=0),
                      limit: int = Query(PAGE_SAMPLES, ge=1, le=PAGE_SAMPLES)) -> Response:
    stored = ctx.plan(plan_id)
    if offset >= stored.samples:
        raise InvalidInput(f"offset {offset} is past the plan's {stored.samples} samples")
    end = min(offset + limit, stored.samples)
    summary = {**_summary(stored).model_dump(), "next_offset": end if end < stored.samples
               else None, "checks": "limits and workspace at planning; the shadow's collision "
               "check at execution"}
    # sampled and encoded in the worker process: the event loop only writes the bytes
    body = await ctx.offload.run(offload.page_json, stored.trajectory, stored.dt, offset,
                                 limit, summary)
    return Response(body, media_type="application/json")
