"""The cell's moves: each planned from where the arm holds now, checked by the twin's shadow
and run to its end; a move the twin fails on the way is the operator's to reset, then it is
planned again from where the arm stopped.

    joint_to  the time-optimal joint move to the cup-down pose over a point
    transfer  the same with a piece held; through a pose pulled in towards the base, without
              stopping there, when the shadow says the direct way would take the piece
              into the cell
    sweep     from one station to another without stopping over the travel height
    line      a straight line of the lip, cup down: minimum time, or guarded at a speed
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ..arm.ik import ik_closed_form
from ..arm.kinematics import tool_pitch, tool_point, tool_points_batch
from ..arm.line import plan_line
from ..arm.model import ArmModel
from ..arm.trajectory import (
    JointTrajectory,
    plan_joint,
    plan_through,
    plan_via,
    plan_waypoints,
)
from ..errors import ArmtwinError, Conflict, LinkTimeout, TrajectoryRefused
from ..layout import CellLayout
from ..record.faults import FaultSpec
from ..sim.shadow import Payload
from ..sync.lifecycle import Lifecycle
from ..sync.monitor import Outcome
from ..sync.settings import SyncSettings
from ..sync.snapshot import MotionStatus, Snapshot
from ..sync.station import Belt
from .settings import CellSettings

DOWN = -math.pi / 2
#: how far (rad) from cup-down a line may start: beyond it a joint move squares up first
PITCH_SLACK = 0.005
#: the arm counts as at rest for the next plan below this joint speed, rad/s (the twin
#: refuses a plan above its start_velocity_tolerance, 0.2)
REST_RAD_S = 0.1
#: each further try of a refused sweep passes this much nearer the base axis (m)
PULL_STEP_M = 0.1


class Twin(Protocol):
    """What the cell needs of the twin (SyncLoop, SyncProcess and RecordedTwin all are; a
    test's fake can be)."""

    model: ArmModel
    layout: CellLayout
    settings: SyncSettings  # its clock is the cell's

    def snapshot(self) -> Snapshot | None: ...
    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float) -> Snapshot: ...
    def wait_motion(self, motion_id: int, timeout: float) -> MotionStatus: ...
    def execute(self, trajectory: JointTrajectory, check_dt: float = 0.01,
                guard_n: float | None = None, payload: Payload | None = None) -> Any: ...
    def enable(self) -> Any: ...
    def suction(self, on: bool) -> Any: ...
    def conveyor(self, mode: Belt) -> Any: ...
    def raise_fault(self, spec: FaultSpec, details: dict[str, Any]) -> Any: ...
    def resolve_fault(self, code: str, how: str) -> Any: ...


class Operator(Protocol):
    """What the cycle needs of the cell's operator side (the Cell is one)."""

    def ask(self, code: str, piece_id: int | None, message: str, actions: tuple[str, ...],
            details: dict[str, Any]) -> str: ...
    def piece_id(self) -> int | None: ...


class MoveFailed(ArmtwinError):
    """A move did not complete (the twin faulted, refused it or stopped it)."""


class Mover:
    """Runs the cell's moves on the twin, at the cell's speed (`model`: the twin's, scaled)."""

    def __init__(self, twin: Twin, model: ArmModel, settings: CellSettings,
                 operator: Operator) -> None:
        self.twin = twin
        self.clock = twin.settings.clock
        self.model = model
        self.settings = settings
        self.operator = operator

    def snapshot(self) -> Snapshot:
        snapshot = self.twin.snapshot()
        if snapshot is None:
            raise Conflict("no state from the twin yet", state="disconnected")
        return snapshot

    def lip(self) -> tuple[float, float, float]:
        x, y, z = self.snapshot().tool
        return (x, y, z)

    def start(self) -> np.ndarray:
        """Where the next plan starts: the twin's hold point once the arm is at rest (after
        a fault's brake the arm may still be coming to a stop)."""
        try:
            snapshot = self.twin.wait_for(
                lambda snap: snap.lifecycle != Lifecycle.MOVING and
                max(abs(v) for v in snap.qd) < REST_RAD_S, 10.0)
        except LinkTimeout as exc:
            raise MoveFailed(f"the arm did not come to rest: {exc}") from exc
        if snapshot.lifecycle != Lifecycle.ENABLED:
            why = "; ".join(f"{f.code}: {f.message}" for f in snapshot.faults)
            raise MoveFailed(f"the twin is {snapshot.lifecycle.value}"
                             + (f" ({why})" if why else ""))
        return np.array(snapshot.q_command)

    def joint_to(self, point: tuple[float, float, float],
                 payload: Payload | None = None) -> MotionStatus | None:
        """The time-optimal joint move to the cup-down pose over `point` (m)."""
        s = self.settings

        def make(start: np.ndarray) -> JointTrajectory:
            goal = ik_closed_form(self.model, point, DOWN, near=start).joints
            return plan_joint(self.model, start, goal, s.profile, s.joint_duration)

        return self._moving(make, payload=payload)

    def transfer(self, point: tuple[float, float, float],
                 payload: Payload) -> MotionStatus | None:
        """The time-optimal joint move with the piece; if the shadow finds the piece would
        hit the cell, a move through a pose pulled in towards the base: jerk-limited without
        stopping there (plan_via), else a spline through it."""
        try:
            return self.joint_to(point, payload)
        except MoveFailed as exc:
            if not isinstance(exc.__cause__, TrajectoryRefused):
                raise
        s = self.settings

        def pulled(start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            goal = ik_closed_form(self.model, point, DOWN, near=start).joints
            middle = start + 0.5 * (goal - start)
            x, y, _ = tool_point(self.model, middle, check_limits=False)
            r = math.hypot(x, y)
            scale = min(1.0, s.retract_radius / r) if r > 0 else 1.0
            via = ik_closed_form(self.model, (x * scale, y * scale, point[2]), DOWN,
                                 near=middle).joints
            return via, goal

        def chained(start: np.ndarray) -> JointTrajectory:
            via, goal = pulled(start)
            return plan_via(self.model, start, via, goal)

        def spline(start: np.ndarray) -> JointTrajectory:
            via, goal = pulled(start)
            return plan_waypoints(self.model, np.array([start, via, goal]))

        if s.joint_duration is None:  # (fixed move times: the spline, as the seed's)
            try:
                return self._moving(chained, payload=payload)
            except MoveFailed as exc:
                if not isinstance(exc.__cause__, TrajectoryRefused):
                    raise
        return self._moving(spline, payload=payload)

    def sweep(self, first: tuple[float, float, float] | None, last: tuple[float, float, float],
              goal: tuple[float, float, float], travel: float, payload: Payload | None = None,
              clear: Callable[[np.ndarray], bool] | None = None, skip_first: bool = False,
              skip_last: bool = False) -> MotionStatus:
        """One jerk-limited move of the lip, cup down, from where the arm holds through
        `first` (a short rise off a surface; None: from here), a pose midway at the
        `travel` height and `last` to `goal`, without stopping at them (plan_through): a
        joint keeps moving where its direction holds. `clear` judges the lip's sampled path
        (N, 3; m) first, without the first leg (skip_first) or the last (skip_last): the
        cell's stacks. When the shadow refuses it, tried again with the midway pose pulled in
        towards the base, PULL_STEP_M at a time down to the retract radius (just as far in
        as the piece needs: the yaw stays the long pole): MoveFailed when refused or stopped
        on the way (the caller goes the way with stops; a fault is then the operator's, as
        for any move)."""
        start = self.start()
        try:
            q_first = start if first is None else ik_closed_form(
                self.model, first, DOWN, near=start).joints
            q_last = ik_closed_form(self.model, last, DOWN, near=q_first).joints
            q_goal = ik_closed_form(self.model, goal, DOWN, near=q_last).joints
        except ArmtwinError as exc:
            raise MoveFailed(f"no sweep: {exc}") from exc
        x, y, _ = tool_point(self.model, q_first + 0.5 * (q_last - q_first), check_limits=False)
        height = max(travel, last[2], first[2] if first is not None else travel)
        refused: MoveFailed | None = None
        r = math.hypot(x, y)
        inner = self.settings.retract_radius
        # (a step within half a step of the retract radius is left to it)
        radii = [r, *np.arange(r - PULL_STEP_M, inner + PULL_STEP_M / 2, -PULL_STEP_M).tolist()]
        if r > inner:
            radii.append(inner)
        scales = [radius / r for radius in radii]
        for scale in scales:
            try:
                q_mid = ik_closed_form(self.model, (x * scale, y * scale, height), DOWN,
                                       near=q_first + 0.5 * (q_last - q_first)).joints
                vias = [q_mid, q_last] if first is None else [q_first, q_mid, q_last]
                plan = plan_through(self.model, start, vias, q_goal)
            except ArmtwinError as exc:
                refused = MoveFailed(f"no sweep: {exc}")
                continue
            if clear is not None:
                samples = plan.sample(0.01)
                ends = np.cumsum([leg.duration for leg in plan.segments])
                keep = np.ones(len(samples.t), dtype=bool)
                if skip_first:
                    keep &= samples.t >= ends[0]
                if skip_last:
                    keep &= samples.t <= ends[-2]
                path = tool_points_batch(self.model, samples.q[keep], check_limits=False)
                if not clear(path):
                    refused = MoveFailed("no sweep: its path passes too close to a stack")
                    continue
            try:
                return self._run(plan, payload=payload)
            except MoveFailed as exc:
                if not isinstance(exc.__cause__, TrajectoryRefused):
                    raise
                refused = exc
        assert refused is not None
        raise refused

    def line(self, point: tuple[float, float, float], speed: float | None = None,
             guard: float | None = None, payload: Payload | None = None) -> MotionStatus | None:
        """A straight line of the lip to `point`, cup down: minimum time, or at a constant
        `speed` (m/s) for a guarded descent; None when the lip is there already."""
        fixed = self.settings.line_duration

        def make(start: np.ndarray) -> JointTrajectory | None:
            if abs(tool_pitch(self.model, start, check_limits=False) - DOWN) > PITCH_SLACK:
                # stopped off cup-down (a joint-space brake after a fault): square up first
                self.joint_to(tuple(tool_point(self.model, start, check_limits=False)))
                start = self.start()
            here = tuple(tool_point(self.model, start, check_limits=False))
            length = math.dist(here, point)
            if length < 1e-4:
                return None
            if speed is None:
                return plan_line(self.model, here, point, DOWN, self.settings.line_timing,
                                 fixed, near=start)
            return plan_line(self.model, here, point, DOWN, "constant",
                             fixed or length / speed, near=start)

        return self._moving(make, guard, payload)

    def _moving(self, make: Callable[[np.ndarray], JointTrajectory | None],
                guard: float | None = None,
                payload: Payload | None = None) -> MotionStatus | None:
        """Plan a move from where the arm holds now and run it. When the twin faults on the
        way (a following error, say), the operator is asked to acknowledge and reset it and
        the move is planned again from where the arm stopped; a refused plan and a lost
        vacuum go to the caller (they need another way, or the piece is gone)."""
        while True:
            try:
                plan = make(self.start())
                return None if plan is None else self._run(plan, guard, payload)
            except MoveFailed as exc:
                snapshot = self.snapshot()
                if isinstance(exc.__cause__, TrajectoryRefused) or any(
                        f.code == "VACUUM_LOST" for f in snapshot.faults):
                    raise
                piece = self.operator.piece_id()
                pressing = any(f.code == "OVERFORCE" and f.condition_active
                               for f in snapshot.faults)
                self.operator.ask(
                    "MOTION_FAILED", piece, f"a move failed ({exc}): acknowledge"
                    + (", jog the arm off what it presses on (allowed in fault)," if pressing
                       else " and") + " reset the twin, then retry",
                    ("retry", "abort"), {"reason": str(exc)})
                if self.snapshot().lifecycle == Lifecycle.CONNECTED:
                    self.clock.result(self.twin.enable(), 5)

    def _run(self, plan: JointTrajectory, guard: float | None = None,
             payload: Payload | None = None) -> MotionStatus:
        try:
            motion_id = self.clock.result(
                self.twin.execute(plan, guard_n=guard, payload=payload), 5)
            status = self.twin.wait_motion(motion_id, plan.duration + 10.0)
        except ArmtwinError as exc:
            raise MoveFailed(str(exc)) from exc
        if status.outcome not in (Outcome.SUCCEEDED, Outcome.TOUCHED):
            raise MoveFailed(f"motion {motion_id} {status.outcome}: {status.reason}")
        return status
