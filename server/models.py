"""The HTTP boundary's pydantic models (field names as in the CLI's --json). Floats must be
finite; joint vectors have exactly 4 values, points 3. A request's numbers and flags are
strict: "0.1" or true where a number is due, or "true" where a flag is, are 422s (pydantic's
lax mode took them), while an integer stands for a float."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import AliasChoices, BaseModel, ConfigDict, Field, Strict, model_validator

from twin.arm.ik import IKSolution
from twin.arm.model import DHRow
from twin.arm.names import Profile, Timing
from twin.cell import job as jobs
from twin.cell.packml import LineStatus
from twin.cell.piece import Piece
from twin.cell.settings import CellSettings
from twin.cell.status import CellStatus
from twin.health.assets import AssetHealth, MetricTrend
from twin.link.transport import LinkStats
from twin.record.faults import Fault
from twin.sync.snapshot import Snapshot

from .auth import TokenInfo
from .mode import ModeState
from .poses import Pose
from .scenarios import MAX_TEXT, NAME, ScenarioFile, ScenarioRun
from .shapes import api_model

#: a number as JSON has it (not a string of one, not a boolean)
Number = Annotated[float, Strict()]
Integer = Annotated[int, Strict()]
Flag = Annotated[bool, Strict()]
Joints = Annotated[list[Number], Field(min_length=4, max_length=4,
                                       examples=[[0.0, 1.2, -1.6, -1.1708]])]
Point = Annotated[list[Number], Field(min_length=3, max_length=3,
                                      examples=[[0.0, 0.9, 0.3]])]


class Model(BaseModel):
    model_config = ConfigDict(allow_inf_nan=False, extra="forbid")


class FKRequest(Model):
    joints: Joints


class FKResponse(Model):
    joints: Joints
    point: Point = Field(description="the tool point, m, base frame (as plans call it)")
    pitch: float = Field(examples=[-1.5708])
    T: list[list[float]] = Field(description="T_base_tool, 4x4, m")
    position: Point = Field(deprecated=True, description="deprecated: the same as `point` "
                            "(its name before; kept within /api/v1)")


class IKRequest(Model):
    point: Point = Field(validation_alias=AliasChoices("point", "position"),
                         description="the tool point, m, base frame (`position`, its old name, "
                         "is accepted too)")
    pitch: Number | None = Field(None, description="rad; null: position-only numeric IK",
                                 examples=[-1.5707963267948966])
    near: Joints | None = None
    method: Literal["closed", "numeric"] = "closed"
    all: Flag = Field(False, description="every solution, not only the best")


#: one IK solution (twin/arm/ik.py)
IKSolutionModel = api_model(IKSolution, "IKSolutionModel", types={"joints": list[float]})


class IKResponse(Model):
    point: Point
    pitch: float | None
    iterations: int
    solutions: list[IKSolutionModel]  # type: ignore[valid-type]  # (generated)
    position: Point = Field(deprecated=True, description="deprecated: the same as `point` "
                            "(its name before; kept within /api/v1)")


class JacobianResponse(Model):
    joints: Joints
    geometric: list[list[float]] = Field(description="6x4: (v, w) per joint rate")
    position: list[list[float]] = Field(description="3x4")
    manipulability: float
    singular: bool
    reasons: list[str]


class PlanPoint(Model):
    """Exactly one of: current (the twin's state), pose (a named pose), joints, point."""

    current: Flag = False
    pose: str | None = Field(None, examples=["home"])
    joints: Joints | None = None
    point: Point | None = None

    @model_validator(mode="after")
    def one(self) -> PlanPoint:
        given = [self.current, self.pose is not None, self.joints is not None,
                 self.point is not None]
        if sum(given) != 1:
            raise ValueError("give exactly one of current, pose, joints, point")
        return self


class PlanRequest(Model):
    kind: Literal["joint", "line"]
    start: PlanPoint = Field(examples=[{"current": True}])
    goal: PlanPoint = Field(examples=[{"point": [0.0, 0.9, 0.3]}])
    profile: Profile = "quintic"
    timing: Timing = "quintic"
    pitch: Number = Field(-1.5707963267948966, description="tool pitch for points, rad")
    duration: Number | None = Field(None, gt=0, le=600, description="s; null: minimum time")
    dt: Number = Field(0.01, ge=1e-4, le=1.0, description="sample period of the stored plan, s "
                      "(a plan has at most 200,000 samples: duration / dt < 200,000)")


class PlanSummary(Model):
    id: int
    kind: str
    profile: str | None = Field(description="a joint plan's profile (null for a line)")
    timing: str | None = Field(description="a line's timing (null for a joint plan), as the "
                               "request named it")
    duration: float
    samples: int
    coefficients: list[list[float]] | None


class PlanSamples(Model):
    t: list[float]
    q: list[list[float]]
    qd: list[list[float]]
    qdd: list[list[float]]
    tool: list[list[float]]
    pitch: list[float]


class PlanDetail(PlanSummary):
    checks: str = Field(description="what was checked before the plan was stored")
    offset: int = Field(description="the index of the first sample in data")
    next_offset: int | None = Field(description="where the next page starts (null: the last "
                                    "page)")
    data: PlanSamples


class MotionPlan(Model):
    """The plan a motion runs (or ran), the cell's moves' too, sampled every dt (s): joints
    rad, tool m in the base frame."""

    id: int = Field(description="the motion's id, as the state's motion.id")
    profile: str
    duration: float = Field(description="s")
    dt: float = Field(description="s")
    offset: int = Field(description="always 0: every sample at once")
    data: PlanSamples


class ExecuteRequest(Model):
    plan_id: Integer


class JogRequest(Model):
    mode: Literal["joint", "cartesian"]
    velocity: list[Number] = Field(min_length=3, max_length=4, examples=[[0.0, 0.0, 0.05]],
                                   description="joint: 4 rad/s; cartesian: 3 m/s")
    pitch_rate: Number = 0.0
    hold: str | None = Field(None, min_length=1, max_length=64, description="the hold's id "
                             "(one per press of a hold-to-run button): once a stop names it, "
                             "its renewals are refused, even one that overtook the stop, and "
                             "once its deadman ended it (renewals more than 0.2 s apart), its "
                             "late renewals are refused (409, state `expired`): press again")


class SuctionRequest(Model):
    on: Flag


class LeaseModel(Model):
    id: str
    holder: str
    expires_in: float = Field(description="s")
    took_over: str | None = None


class TokenRequest(Model):
    name: str = Field(min_length=1, max_length=100, examples=["plc-line-3"])
    role: Literal["viewer", "operator", "admin"]


class TokenCreated(Model):
    id: int
    name: str
    role: str
    token: str = Field(description="shown once; only its hash is stored")


class ResolveRequest(Model):
    action: Literal["retry", "scrap", "abort", "continue", "emptied"] = Field(
        description="one of the prompt's actions")


class JobPiece(Model):
    id: Integer = Field(ge=0, lt=2**32, examples=[1001])
    kind: Literal["blank", "scrap"]


class JobRequest(Model):
    """A MES job: the pieces the line will bring, and what each one is."""

    id: str = Field(min_length=1, max_length=64, pattern=r"^[A-Za-z0-9_.:-]+$",
                    examples=["MES-2026-12-13-001"])
    pieces: list[JobPiece] | None = Field(None, min_length=1, max_length=10_000,
                                          description="the pieces by id, with their kind")
    next: Integer | None = Field(None, ge=1, le=10_000, description="instead of `pieces`: the "
                             "next N new pieces the line brings, sorted by their marking")
    at_end: jobs.AtEnd = Field(
        jobs.AT_END_DEFAULT, description="once every piece is done: the cell stops (the default), "
        "or runs on with the line's next pieces")


class Result(Model):
    result: str | int | list[int] | bool | None


class Health(Model):
    live: bool
    ready: bool
    reasons: list[str] = Field(description="why not ready (empty when ready)")
    degraded: list[str] = Field(description="why the twin, though it may be ready, is less to "
                                "be trusted now: a control loop that cannot keep its rate "
                                "(LOOP_SLOW), a noisy link (LINK_ERRORS); empty when neither")
    session: str


class ModeRequest(Model):
    mode: Literal["manual", "auto"] = Field(description="manual: the operator's jogs and "
                                            "plans own the arm; auto: the cell's sequencer")


class LeaseState(Model):
    holder: str | None = Field(description="who holds the control lease (null: free)")
    expires_in: float | None = Field(description="s until it lapses unless renewed")
    yours: bool = Field(description="held with the caller's own token (another page or a "
                        "reload of the caller's: POST /lease takes it back without a takeover)")


class JointInfo(Model):
    name: str
    lower: float = Field(description="rad")
    upper: float = Field(description="rad")
    velocity: float = Field(description="rad/s")
    acceleration: float = Field(description="rad/s^2")
    jerk: float = Field(description="rad/s^3")
    effort: float = Field(description="N m")


#: one row of the DH table (twin/arm/model.py)
DHRowModel = api_model(DHRow, "DHRowModel")


class RobotInfo(Model):
    name: str
    joints: list[JointInfo]
    dimensions: dict[str, float] = Field(description="L1..L4 and the reach, m")
    dh_table: list[DHRowModel]  # type: ignore[valid-type]  # (generated)
    named_poses: dict[str, list[float]] = Field(description="rad")


class RecordRow(BaseModel):
    """One row of the record: its id and wall-clock time `t` (epoch s), then the table's own
    columns (events: kind, source, message, data; faults: fault_id, code, action, ...)."""

    model_config = ConfigDict(extra="allow")
    id: int
    t: float


class ReplayPose(Model):
    """The arm's joints (rad) as the record has them at `time`: the 3D view's replay arm."""

    joints: Joints
    time: Number = Field(ge=0.0, le=1e11, description="the replayed time, epoch s")


class ReplayShown(Model):
    """The 3D view's replay arm: its joints (rad) and time (epoch s), or nulls if none."""

    joints: Joints | None
    time: float | None


class ViewLink(Model):
    url: str = Field(description="where the viser 3D view is served, on this server")


class Problem(BaseModel):
    """An RFC 9457 problem (application/problem+json); extra members depend on the type:
    errors (validation), joint, value, limit (joint-limit), distance (unreachable), reason,
    sample, time (trajectory-refused), state (conflict)."""

    model_config = ConfigDict(extra="allow")

    type: str = Field(examples=["/problems/conflict"])
    title: str
    status: int
    detail: str


#: the error responses a route may give, documented once (problems.document picks each
#: route's own)
PROBLEMS: dict[int | str, dict[str, object]] = {
    status: {"model": Problem, "description": text,
             "content": {"application/problem+json": {"schema": {"$ref":
                                                                "#/components/schemas/Problem"}}}}
    for status, text in ((401, "No or unknown bearer token"), (403, "Role too low"),
                         (404, "Not found"), (409, "The twin's state does not allow this"),
                         (413, "Body too large"), (422, "Invalid input"),
                         (429, "Too many wrong tokens from this address"),
                         (503, "Controller not connected"), (504, "Controller timeout"),
                         (507, "The record cannot be written (disk full)"))
}


# -- generated from the twin's dataclasses (shapes.py): one declaration per shape ------------

#: an active fault (twin/record/faults.py); times are wall clock, epoch s
FaultModel = api_model(Fault)
#: the twin's latest snapshot (twin/sync/snapshot.py): m, rad, s, base frame; `time` wall
#: clock (epoch s), `monotonic_time` the control loop's clock; `feedback_age` null before any
#: feedback (never)
TwinState = api_model(Snapshot, "TwinState", extra={"session": str, "monotonic_time": float},
                      nullable=("feedback_age",))
#: the serial link's counters (twin/link/transport.py)
LinkState = api_model(LinkStats, "LinkState")
#: an asset's condition (twin/health/assets.py): `since` wall clock, epoch s; `rul` in the
#: asset's unit (picks for the cup), `rul_hours` at the recent rate
AssetHealthModel = api_model(AssetHealth, "AssetHealth")
#: a metric's recent samples and its Theil-Sen line (twin/health/trend.py)
MetricTrendModel = api_model(MetricTrend, "MetricTrend")
#: a stored token, never its secret (server/auth.py)
TokenModel = api_model(TokenInfo, "Token")
#: a piece in the cell's record (twin/cell/ledger.py)
PieceRecord = api_model(Piece, "PieceRecord", deprecated={
    "flags": "flag_list", "destination": "destination_kind, rack and slot"})
#: a MES job and its pieces' statuses (twin/cell/job.py)
JobPieceStatus = api_model(jobs.JobPiece, "JobPieceStatus", deprecated={
    "destination": "destination_kind, rack and slot"})
Job = api_model(jobs.Job, "Job")
#: the cell (twin/cell/status.py): its piece in hand is a row of the record (PieceRecord)
CellState = api_model(CellStatus, "CellState", deprecated={"mode": "run_state"})
#: the cell as a line machine (twin/cell/packml.py): PackML's state, the shift's OEE; times epoch s
LineState = api_model(LineStatus, "LineState")
#: the operating mode (server/mode.py): since is epoch s, by who switched it ("" at start)
ModeModel = api_model(ModeState, "OperatingMode")
#: a named pose (server/poses.py): joints rad; taught (epoch s) and taught_by null for the
#: model's own
PoseModel = api_model(Pose, "Pose")
#: the cell's settings (twin/cell/settings.py): m, m/s, N, s, kPa
CellSettingsModel = api_model(CellSettings, "CellSettings")
#: a scenario file the server offers, and a run of one (server/scenarios.py)
ScenarioFileModel = api_model(ScenarioFile, "ScenarioFile")
ScenarioRunModel = api_model(ScenarioRun, "ScenarioRun", types={"cell": CellSettingsModel})


class ScenarioRequest(Model):
    """A run of a scenario file the server offers, or of its text as edited."""

    scenario: str = Field(pattern=NAME.pattern, examples=["quick.toml"],
                          description="a file of GET /scenarios")
    text: str | None = Field(None, max_length=MAX_TEXT,
                             description="the TOML to run in its place (edited); none: the "
                                         "file's")


class TeachRequest(Model):
    """The joints to teach (rad); without them, where the arm holds now."""

    joints: Joints | None = None
