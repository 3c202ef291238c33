"""The twin's state, faults, the record, health, metrics and token administration."""

from __future__ import annotations

import asyncio
import time
from collections.abc import Iterator
from typing import Any, Literal

import numpy as np
from fastapi import APIRouter, HTTPException, Path, Query, Request
from fastapi.responses import JSONResponse, PlainTextResponse
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from prometheus_client.core import CounterMetricFamily, GaugeMetricFamily, Metric

from twin.errors import Conflict

from ..auth import Role
from ..context import Admin, Context, Ctx, Operator, Viewer
from ..models import (
    FaultModel,
    Health,
    LinkState,
    RecordRow,
    ReplayPose,
    ReplayShown,
    Result,
    TokenCreated,
    TokenModel,
    TokenRequest,
    TwinState,
    ViewLink,
)
from ..serialize import fault_json, snapshot_json
from ..shapes import as_json
from ..view import View

router = APIRouter(tags=["twin"])
#: the most rows /events skips by offset (SQLite still reads them): page by id beyond it
MAX_OFFSET = 10_000
#: faults that make the twin "not ready" though it publishes: what it shows is in doubt
NOT_READY = ("TWIN_ERROR", "RECORD_FAILED", "CELL_RECORD_FAILED", "CONTROLLER_RESTARTED")
#: warnings while their condition lasts: ready, but the twin lags or the wire is noisy
DEGRADED = ("LOOP_SLOW", "LINK_ERRORS")


def silent_after(ctx: Ctx) -> float:
    """How long (s) the loop may go without publishing before health says so: 3 periods."""
    return 3.0 / ctx.settings.rate_hz


def _snapshot(ctx: Ctx) -> Any:
    snapshot = ctx.twin.snapshot()
    if snapshot is None:
        raise Conflict("the twin has no state yet", state="starting")
    return snapshot


@router.get("/twin/state", summary="The latest snapshot of the twin", response_model=TwinState)
def state(ctx: Ctx, _: Viewer) -> dict[str, Any]:
    return {"session": ctx.session, **snapshot_json(_snapshot(ctx))}


@router.get("/twin/link", summary="Serial link statistics", response_model=LinkState)
def link(ctx: Ctx, _: Viewer) -> dict[str, Any]:
    data: dict[str, Any] = as_json(_snapshot(ctx).link)
    return data


@router.get("/faults", summary="Active faults", tags=["faults"],
            response_model=list[FaultModel])  # type: ignore[valid-type]  # (generated)
def faults(ctx: Ctx, _: Viewer) -> list[dict[str, Any]]:
    return [fault_json(f) for f in _snapshot(ctx).faults]


@router.post("/faults/{fault_id}/ack", response_model=Result, tags=["faults"],
             summary="Acknowledge a fault")
def acknowledge(ctx: Ctx, who: Operator, fault_id: int = Path(ge=1, le=2**63 - 1)) -> Result:
    acked = ctx.twin.acknowledge(fault_id, who.name).result(10)
    ctx.recorder.command("ack", who.name, {"fault_id": fault_id}, "ok")
    return Result(result=acked)


@router.post("/faults/ack", response_model=Result, tags=["faults"],
             summary="Acknowledge every fault not acknowledged yet (the ids acknowledged)")
def acknowledge_all(ctx: Ctx, who: Operator) -> Result:
    acked = ctx.twin.acknowledge(None, who.name).result(10)
    ctx.recorder.command("ack", who.name, {"fault_id": None}, "ok")
    return Result(result=acked)


@router.get("/events", summary="The record, paged: newest first (before_id pages back), or "
            "oldest first between since and until (after_id pages on); telemetry: the "
            "twin's state at 10 Hz (data: lifecycle, q, qd, q_command, tool, vacuum_kpa, "
            "force_n, stale), what a replay plays", tags=["record"])
def events(ctx: Ctx, _: Viewer,
           table: Literal["events", "faults", "commands", "motions", "telemetry"] = "events",
           limit: int = Query(100, ge=1, le=1000),
           offset: int = Query(0, ge=0, le=MAX_OFFSET, description="rows to skip; beyond "
                               f"{MAX_OFFSET:,} page by id"),
           before_id: int | None = Query(None, ge=1, le=2**63 - 1,
                                         description="newest first: rows older than this id"),
           after_id: int | None = Query(None, ge=0, le=2**63 - 1, description="with since / "
                                        "until: rows newer than this id"),
           since: float | None = None, until: float | None = None) -> list[RecordRow]:
    if since is None and until is None and after_id is None:
        rows = ctx.recorder.latest(table, limit, offset, before_id)
    else:
        rows = ctx.recorder.between(table, since or 0.0, until or time.time() + 1.0, limit,
                                    offset, after_id)
    return [RecordRow.model_validate(r) for r in rows]


@router.get("/view", summary="Where the viser 3D view is served (behind the same tokens: "
            "load it once with ?token=)", tags=["health"])
def view(request: Request, ctx: Ctx, _: Viewer) -> ViewLink:
    return ViewLink(url="/view/")


def _view(ctx: Context) -> View:
    if ctx.view is None:
        raise HTTPException(404, "this server runs no 3D view")
    return ctx.view


@router.get("/view/replay", summary="The 3D view's replay arm", tags=["record"])
def replay_shown(ctx: Ctx, _: Viewer) -> ReplayShown:
    view = _view(ctx)
    q, t = view.replay_q, view.replay_time
    return ReplayShown(joints=None if q is None else [float(v) for v in q], time=t)


@router.put("/view/replay", summary="Pose the 3D view's replay arm (amber, labelled with the "
            "time; every viewer sees it; it goes after 5 s without a new pose)",
            tags=["record"])
def replay_pose(body: ReplayPose, ctx: Ctx, _: Viewer) -> ReplayShown:
    _view(ctx).show_replay(np.array(body.joints), body.time)
    return ReplayShown(joints=body.joints, time=body.time)


@router.delete("/view/replay", summary="Take the replay arm away (back to live)",
               tags=["record"])
def replay_end(ctx: Ctx, _: Viewer) -> ReplayShown:
    _view(ctx).end_replay()
    return ReplayShown(joints=None, time=None)


@router.get("/health", summary="Liveness and readiness with reasons", tags=["health"],
            response_model=Health,
            responses={503: {"model": Health, "description": "Live but not ready"}})
def health(ctx: Ctx) -> JSONResponse:
    snapshot = ctx.twin.snapshot()
    reasons, degraded = [], []
    if not ctx.twin.alive:
        reasons.append("the control loop's process is not running")
    if snapshot is None:
        reasons.append("no snapshot yet")
    else:
        age, limit = ctx.twin.snapshot_age(), silent_after(ctx)
        if age > limit:
            reasons.append(f"the control loop has not published for {age * 1e3:.0f} ms "
                           f"(limit {limit * 1e3:.0f} ms: 3 periods)")
        reasons += [f.message for f in snapshot.faults
                    if f.code in NOT_READY and f.condition_active]
        degraded = [f.message for f in snapshot.faults
                    if f.code in DEGRADED and f.condition_active]
        if snapshot.stale:
            reasons.append(f"controller feedback is {snapshot.feedback_age:.2f} s old")
        if snapshot.lifecycle.value in ("fault", "estop"):
            reasons.append(f"the twin is in {snapshot.lifecycle.value}")
    if ctx.recorder.failure:
        reasons.append(f"the server's record cannot be written: {ctx.recorder.failure}")
    ready = not reasons
    return JSONResponse({"live": True, "ready": ready, "reasons": reasons,
                         "degraded": degraded, "session": ctx.session},
                        status_code=200 if ready else 503)


@router.get("/metrics", response_class=PlainTextResponse, tags=["health"],
            summary="Prometheus text format")
def metrics(ctx: Ctx) -> PlainTextResponse:
    return PlainTextResponse(generate_latest(TwinMetrics(ctx)).decode(),
                             media_type=CONTENT_TYPE_LATEST)


def asset_metrics(ctx: Context) -> Iterator[Metric]:
    """The condition monitor's figures (twin/health/): each asset's samples since its
    maintenance, its counters, its metrics with their limits, its remaining useful life."""
    count = GaugeMetricFamily("armtwin_asset_samples", "samples since the asset's maintenance "
                              "(picks for the cup)", labels=["asset"])
    counters = GaugeMetricFamily("armtwin_asset_counter", "an asset's counter since its "
                                 "maintenance", labels=["asset", "counter"])
    value = GaugeMetricFamily("armtwin_asset_metric", "an asset's metric now (the median of "
                              "its last samples), in its unit", labels=["asset", "metric"])
    limit = GaugeMetricFamily("armtwin_asset_metric_limit", "where the metric says the asset "
                              "is worn", labels=["asset", "metric"])
    rul = GaugeMetricFamily("armtwin_asset_rul", "remaining useful life the trend predicts, in "
                            "the asset's unit (absent: no trend towards a limit)",
                            labels=["asset"])
    for health in ctx.health.health():
        count.add_metric([health.name], health.count)
        for name, figure in health.counters.items():
            counters.add_metric([health.name, name], figure)
        for metric in health.metrics:
            if metric.limit is not None:
                limit.add_metric([health.name, metric.name], metric.limit)
            if metric.value is not None:
                value.add_metric([health.name, metric.name], metric.value)
        if health.rul is not None:
            rul.add_metric([health.name], health.rul)
    yield from (count, counters, value, limit, rul)


class TwinMetrics:
    """The twin's figures for one scrape, as prometheus_client families (it writes the text
    format, HELP lines and escaping), read from the newest snapshot and the ledger."""

    def __init__(self, ctx: Context) -> None:
        self.ctx = ctx

    def collect(self) -> Iterator[Metric]:
        ctx = self.ctx
        snapshot = ctx.twin.snapshot()
        age = ctx.twin.snapshot_age()
        publishing = ctx.twin.alive and age <= silent_after(ctx)
        yield GaugeMetricFamily("armtwin_up", "1 while the control loop publishes snapshots",
                                value=1 if publishing else 0)
        yield GaugeMetricFamily("armtwin_snapshot_age_seconds", "age of the newest snapshot",
                                value=min(age, 1e9))
        if snapshot is not None:
            s, link, loop = snapshot, snapshot.link, snapshot.loop
            gauges = (
                # a loop that stopped publishing runs at 0 Hz, whatever its last figures said
                ("armtwin_loop_rate_hz", "the control loop's measured rate",
                 loop.rate_hz if publishing else 0.0),
                ("armtwin_loop_cycle_ms", "the last cycle's work", loop.cycle_ms),
                ("armtwin_loop_jitter_p99_ms", "cycle start jitter, p99", loop.jitter_p99_ms),
                ("armtwin_feedback_age_seconds", "age of the controller's last state",
                 min(s.feedback_age, 1e9)),
                ("armtwin_faults_active", "faults latched now", len(s.faults)),
                ("armtwin_vacuum_kpa", "the cup's vacuum, kPa gauge", s.vacuum_kpa))
            for name, text, value in gauges:
                yield GaugeMetricFamily(name, text, value=value)
            counters = (
                ("armtwin_loop_failed_cycles", "cycles that raised", loop.failed_cycles),
                ("armtwin_loop_overruns", "cycles that started a period late", loop.overruns),
                ("armtwin_link_frames_rx", "frames received", link.frames_rx),
                ("armtwin_link_frames_tx", "frames sent", link.frames_tx),
                ("armtwin_link_crc_errors", "frames with a bad CRC", link.crc_errors),
                ("armtwin_link_dropped", "state frames missing from the sequence",
                 link.dropped),
                ("armtwin_link_replayed", "state frames not newer than the last",
                 link.replayed),
                ("armtwin_link_protocol_errors", "intact frames that did not decode",
                 link.protocol_errors),
                ("armtwin_link_implausible", "state frames refused as implausible",
                 link.implausible),
                ("armtwin_controller_restarts", "controller restarts seen",
                 link.controller_restarts),
                ("armtwin_link_reconnects", "serial port reopenings", link.reconnects))
            for name, text, value in counters:
                yield CounterMetricFamily(name, text, value=value)
            joints = GaugeMetricFamily("armtwin_joint_position_rad", "estimated joint angle",
                                       labels=["joint"])
            for i, v in enumerate(s.q):
                joints.add_metric([f"j{i + 1}"], v)
            yield joints
        cell = ctx.ledger.metrics()
        pieces = GaugeMetricFamily("armtwin_cell_pieces", "pieces by status",
                                   labels=["status"])
        for status, count in cell.counts.items():
            pieces.add_metric([status], count)
        yield pieces
        for name, text, cell_value in (
                ("armtwin_cell_cycle_time_seconds", "median cycle time",
                 cell.cycle_time_median_s),
                ("armtwin_cell_picks_per_minute", "picks per minute, recent cycles",
                 cell.picks_per_minute),
                ("armtwin_cell_first_try_ratio", "picks that held at the first attempt",
                 cell.first_try_rate)):
            if cell_value is not None:
                yield GaugeMetricFamily(name, text, value=cell_value)
        yield CounterMetricFamily("armtwin_cell_retries", "pick retries", value=cell.retries)
        yield from asset_metrics(ctx)
        if ctx.webhooks is not None:
            hooks = CounterMetricFamily("armtwin_webhook_deliveries", "webhook deliveries by "
                                        "outcome (retried: attempts after a failure)",
                                        labels=["outcome"])
            for outcome, count in (("delivered", ctx.webhooks.delivered),
                                   ("retried", ctx.webhooks.retried),
                                   ("failed", ctx.webhooks.failed)):
                hooks.add_metric([outcome], count)
            yield hooks


@router.post("/tokens", response_model=TokenCreated, status_code=201, tags=["admin"],
             summary="Create a token (e.g. for a MES/PLC gateway)")
def create_token(body: TokenRequest, ctx: Ctx, who: Admin) -> TokenCreated:
    token, principal = ctx.tokens.add(body.name, Role[body.role.upper()])
    ctx.recorder.event("token", who.name, f"token {body.name!r} ({body.role}) created")
    return TokenCreated(id=principal.token_id, name=body.name, role=body.role, token=token)


@router.get("/tokens", tags=["admin"], summary="Tokens (names and roles, never secrets)",
            response_model=list[TokenModel])  # type: ignore[valid-type]  # (generated)
def list_tokens(ctx: Ctx, _: Admin) -> list[dict[str, Any]]:
    return [as_json(token) for token in ctx.tokens.list()]


@router.delete("/tokens/{token_id}", status_code=204, tags=["admin"],
               summary="Revoke (its telemetry and 3D view connections close, its control "
                       "lease ends; its id is never given again)")
async def revoke(request: Request, ctx: Ctx, who: Admin,
                 token_id: int = Path(ge=1, le=2**63 - 1)) -> None:
    if not await asyncio.to_thread(ctx.tokens.revoke, token_id):
        raise HTTPException(404, f"no token {token_id}")
    closed = request.app.state.broadcaster.revoke(token_id)
    views = await request.app.state.view_proxy.revoke(token_id)
    leased = ctx.lease.end_for(token_id)
    ctx.recorder.event("token", who.name, f"token {token_id} revoked ({closed} telemetry and "
                       f"{views} 3D view connections closed"
                       + (f"; the control lease of {leased!r} ended)" if leased else ")"))
