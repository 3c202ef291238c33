"""The assets' condition (twin/health/): each asset's health, trend and remaining useful life,
and an operator's "maintenance done". Not the liveness route (/health): these are the
cell's wearing parts.

Reading is the viewer's. Saying a maintenance is done starts the asset's trend afresh and
resolves its advisory: the operator role, no lease (it moves nothing); recorded as who and
when (the record's events and health table)."""

from __future__ import annotations

from typing import Any, Literal

from fastapi import APIRouter

from ..context import Ctx, Operator, Viewer
from ..models import AssetHealthModel, MetricTrendModel
from ..shapes import as_json

router = APIRouter(tags=["health"])
#: the assets watched, and those a maintenance can be said for
Asset = Literal["cup", "vacuum_gauge", "vacuum_pump", "input_belt", "link", "j1", "j2", "j3",
                "j4"]
Maintained = Literal["cup", "vacuum_gauge", "vacuum_pump", "input_belt", "link"]


@router.get("/health/assets", response_model=list[AssetHealthModel],  # type: ignore[valid-type]
            summary="Each asset's condition: counters, metrics against their limits and "
            "baselines, the trend's remaining useful life")
def assets(ctx: Ctx, _: Viewer) -> list[dict[str, Any]]:
    return [as_json(h) for h in ctx.health.health()]


@router.get("/health/assets/{asset}/trend", response_model=list[MetricTrendModel],  # type: ignore[valid-type]
            summary="An asset's metrics: their recent samples and the trend fitted to them")
def trend(ctx: Ctx, _: Viewer, asset: Asset) -> list[dict[str, Any]]:
    return [as_json(t) for t in ctx.health.trends(asset)]


@router.post("/health/assets/{asset}/maintenance", response_model=AssetHealthModel,
             summary="Maintenance done on an asset (the cup changed, the gauge zeroed, the "
             "pump serviced, the link's cable seen to): its "
             "trend starts afresh, its advisory is resolved; recorded as who and when")
def maintenance(ctx: Ctx, who: Operator, asset: Maintained) -> dict[str, Any]:
    health = ctx.health.maintenance(asset, who.name)
    ctx.recorder.command("maintenance", who.name, {"asset": asset}, "ok")
    return as_json(health)
