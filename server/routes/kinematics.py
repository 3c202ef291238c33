"""The robot, its kinematics and trajectory planning (viewer role: nothing moves)."""

from __future__ import annotations

from collections.abc import Iterator

import numpy as np
from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from twin.errors import Conflict, InvalidInput
from twin.ik import ik_closed_form, ik_numeric
from twin.kinematics import (
    jacobian,
    jacobian_position,
    singularity,
    tool_pitch,
    tool_point,
    tool_pose,
)
from twin.line import plan_line
from twin.trajectory import JointTrajectory, PointToPoint, plan_joint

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
    PlanSamples,
    PlanSummary,
)

router = APIRouter(tags=["robot"])
#: samples in one page of a plan's JSON detail (about 3 MB) and in one chunk of its CSV
PAGE_SAMPLES = 10_000
CSV_CHUNK = 5_000


@router.get("/robot", summary="Joints, limits, dimensions, DH table, named poses")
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
    return FKResponse(joints=q.tolist(), position=tool_point(ctx.model, q).tolist(),
                      pitch=tool_pitch(ctx.model, q), T=tool_pose(ctx.model, q).tolist())


@router.post("/kinematics/ik", response_model=IKResponse, summary="Inverse kinematics")
def ik(body: IKRequest, ctx: Ctx, _: Viewer) -> IKResponse:
    near = ctx.model.check_joints(body.near, within_limits=False, what="near") \
        if body.near is not None else None
    if body.pitch is None or body.method == "numeric":
        result = ik_numeric(ctx.model, body.position, body.pitch, q0=near)
    else:
        result = ik_closed_form(ctx.model, body.position, body.pitch, near=near)
    if not result.success:
        raise InvalidInput(result.reason)
    chosen = result.solutions if body.all else result.solutions[:1]
    return IKResponse(position=body.position, pitch=body.pitch, iterations=result.iterations,
                      solutions=[IKSolutionModel(joints=s.joints.tolist(), residual=s.residual,
                                                 branch=s.branch) for s in chosen])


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
        return ctx.model.pose(where.pose)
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
def plan(body: PlanRequest, ctx: Ctx, _: Viewer) -> PlanSummary:
    trajectory: JointTrajectory
    if body.duration is not None:  # refused before any work
        check_plan_size(body.duration, body.dt)
    if body.kind == "joint":
        start = _joints(ctx, body.start, "start")
        if body.goal.point is not None:
            goal = ik_closed_form(ctx.model, body.goal.point, body.pitch, near=start).joints
        else:
            goal = _joints(ctx, body.goal, "goal")
        trajectory = plan_joint(ctx.model, start, goal, body.profile, body.duration)
    else:
        near = _joints(ctx, body.start, "start") if body.start.point is None else None
        trajectory = plan_line(ctx.model, _point(ctx, body.start, "start"),
                               _point(ctx, body.goal, "goal"), body.pitch,
                               body.timing, body.duration, near=near, dt=body.dt)
    check_plan_size(trajectory.duration, body.dt)
    stored = ctx.store_plan(body.kind, trajectory, body.dt)
    if ctx.preview is not None:
        ctx.preview(trajectory)
    return _summary(stored)


def _summary(stored: StoredPlan) -> PlanSummary:
    t = stored.trajectory
    coefficients = t.coefficients if isinstance(t, PointToPoint) else None
    return PlanSummary(id=stored.id, kind=stored.kind, profile=t.profile, duration=t.duration,
                       samples=stored.samples,
                       coefficients=None if coefficients is None else coefficients.tolist())


@router.get("/trajectories/{plan_id}.csv", response_class=StreamingResponse,
            tags=["trajectories"], summary="A stored plan's samples as CSV (streamed)",
            responses={200: {"content": {"text/csv": {}}}})
def plan_csv(plan_id: int, ctx: Ctx, _: Viewer) -> StreamingResponse:
    stored = ctx.plan(plan_id)

    def chunks() -> Iterator[str]:  # iterated in a worker thread, a chunk at a time
        for first in range(0, stored.samples, CSV_CHUNK):
            yield stored.trajectory.sample(stored.dt, first, CSV_CHUNK).to_csv(first == 0)

    return StreamingResponse(chunks(), media_type="text/csv")


@router.get("/trajectories/{plan_id}", response_model=PlanDetail, tags=["trajectories"],
            summary="A stored plan with a page of its samples")
def plan_detail(plan_id: int, ctx: Ctx, _: Viewer, offset: int = Query(0, ge=0),
                limit: int = Query(PAGE_SAMPLES, ge=1, le=PAGE_SAMPLES)) -> Response:
    stored = ctx.plan(plan_id)
    if offset >= stored.samples:
        raise InvalidInput(f"offset {offset} is past the plan's {stored.samples} samples")
    s = stored.trajectory.sample(stored.dt, offset, limit)
    data = PlanSamples(t=s.t.tolist(), q=s.q.tolist(), qd=s.qd.tolist(), qdd=s.qdd.tolist(),
                       tool=s.tool.tolist(), pitch=s.pitch.tolist())
    summary = _summary(stored)
    end = offset + len(s.t)
    detail = PlanDetail(**summary.model_dump(), checks="limits and workspace at planning; "
                        "the shadow's collision check at execution", offset=offset,
                        next_offset=end if end < stored.samples else None, data=data)
    # encoded here, in the worker thread: the event loop (which serves the stops) only
    # writes the bytes
    return Response(detail.model_dump_json(), media_type="application/json")
