"""Taught poses: list them (the model's and the taught ones), teach one from where the arm
holds (or from given joints), forget one. Teaching moves nothing: the operator role, no
lease."""

from __future__ import annotations

from typing import Any

from fastapi import APIRouter, HTTPException, Path

from twin.errors import Conflict

from ..context import Ctx, Operator, Viewer
from ..models import PoseModel, TeachRequest
from ..poses import NAME
from ..shapes import as_json

router = APIRouter(tags=["poses"])
PoseName = Path(min_length=1, max_length=40, pattern=NAME.pattern, examples=["over-belt"])


@router.get("/poses", response_model=list[PoseModel],  # type: ignore[valid-type]  # (generated)
            summary="Named poses: the model's own, then those the operators taught")
def poses(ctx: Ctx, _: Viewer) -> list[dict[str, Any]]:
    return [as_json(pose) for pose in ctx.poses.all()]


@router.put("/poses/{name}", response_model=PoseModel,
            summary="Teach a pose: where the arm holds now, or the joints given")
def teach(ctx: Ctx, who: Operator, body: TeachRequest | None = None,
          name: str = PoseName) -> dict[str, Any]:
    if body is not None and body.joints is not None:
        joints = body.joints
    else:
        snapshot = ctx.twin.snapshot()
        if snapshot is None:
            raise Conflict("the twin has no state yet", state="disconnected")
        joints = list(snapshot.q_command)
    pose = ctx.poses.teach(name, tuple(joints), who.name)
    ctx.recorder.command("teach", who.name, {"name": name, "joints": list(pose.joints)}, "ok")
    data: dict[str, Any] = as_json(pose)
    return data


@router.delete("/poses/{name}", status_code=204, summary="Forget a taught pose")
def forget(ctx: Ctx, who: Operator, name: str = PoseName) -> None:
    try:
        ctx.poses.forget(name)
    except LookupError as exc:
        raise HTTPException(404, str(exc)) from None
    ctx.recorder.command("forget", who.name, {"name": name}, "ok")
