"""Straight-line task-space trajectories: the tool point on a line at constant tool pitch.

The seed's task-space move is its vertical descent from [0, 0.9, 0.3] to [0, 0.9, 0] m over
3 s: X = 0, Y = 0.9, Z = 0.3 - 0.1 t, the `constant` timing. `quintic` and `trapezoid` timings
start and stop at rest. Joint values come from the closed-form IK at every sample, on one
branch chosen at the start (the solution nearest to `near`); qd = J^-1 xd and
qdd = J^-1 (xdd - Jdot qd) with the square position + pitch Jacobian, so they are exact.

A line that leaves the workspace or the joint limits on that branch, comes within
ELBOW_SINGULAR / AXIS_SINGULAR of a singularity, or (with a given duration) breaks a velocity
or acceleration limit is refused with the first offending sample and the reason.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInput, TrajectoryRefused
from .ik import BRANCHES, ik_closed_form, ik_closed_form_batch
from .kinematics import (
    AXIS_SINGULAR,
    ELBOW_SINGULAR,
    JointsLike,
    check_point,
    task_rates_batch,
)
from .model import ArmModel
from .names import TIMINGS
from .timing import TimeLaw
from .trajectory import LIMIT_SLACK, JointTrajectory, check_duration, sample_times

#: samples per second used to check a line (and find its minimum duration) besides dt
CHECK_RATE = 100.0
#: fewest and most check samples of a line, whatever its duration (the path's geometry
#: does not depend on it; a long line's rates are only smaller)
MIN_CHECKS = 500
MAX_CHECKS = 100_000


@dataclass(frozen=True, eq=False)
class LineTrajectory(JointTrajectory):
    """The tool point from `start` to `goal` (m, base frame) at tool pitch `pitch` (rad)."""

    start: np.ndarray
    goal: np.ndarray
    pitch: float
    law: TimeLaw
    branch: int

    @property
    def profile(self) -> str:
        return self.law.kind

    def path(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tool point position, velocity and acceleration (N, 3) at times t (N,) s."""
        return self.law.straight(self.start, self.goal, self.duration,
                                 np.asarray(t, dtype=float))

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        q, _, qd, qdd = self.motion(np.asarray(t, dtype=float))
        return q, qd, qdd

    def motion(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """At times t (N,) s, on this line's branch: q (N, 4) rad, the mask of samples
        reached, and qd = J^-1 xd, qdd = J^-1 (xdd - Jdot qd) (NaN where J is singular or q
        is NaN), from one evaluation of the path."""
        p, pd, pdd = self.path(t)
        ik = ik_closed_form_batch(self.model, p, self.pitch, branch=self.branch)
        qd, qdd = self._rates(ik.joints, pd, pdd)
        return ik.joints, ik.success, qd, qdd

    def _rates(self, q: np.ndarray, pd: np.ndarray,
               pdd: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        xd, xdd = np.zeros((4, len(pd))), np.zeros((4, len(pd)))  # (the pitch holds)
        xd[:3], xdd[:3] = pd.T, pdd.T
        return task_rates_batch(self.model, q, xd.T, xdd.T)


def _vector(value: Sequence[float] | np.ndarray, name: str) -> np.ndarray:
    try:
        return np.array(check_point(value))
    except InvalidInput as exc:
        raise InvalidInput(f"{name}: {exc}") from None


def plan_line(
    model: ArmModel,
    start: Sequence[float] | np.ndarray,
    goal: Sequence[float] | np.ndarray,
    pitch: float = -math.pi / 2,
    timing: str = "quintic",
    duration: float | None = None,
    *,
    near: JointsLike | None = None,
    dt: float | None = None,
) -> LineTrajectory:
    """The straight line from start to goal (m) at tool pitch `pitch` (rad), checked.

    timing: "constant" (the seed's), "quintic" or "trapezoid" (blend 0.25). duration (s):
    None for the shortest within the joints' velocity and acceleration limits, plus 0.1 %
    (for `constant`, the velocity steps at both ends are the seed's and are not counted).
    The branch is the start's IK solution nearest to `near` (default: the `home` pose).
    The line is checked every 1 / CHECK_RATE s (at least MIN_CHECKS times) and at every dt.
    """
    if timing not in TIMINGS:
        raise InvalidInput(f"unknown timing {timing!r}; choose one of {', '.join(TIMINGS)}")
    p0, p1 = _vector(start, "start"), _vector(goal, "goal")
    if not math.isfinite(float(pitch)):
        raise InvalidInput(f"pitch must be finite, got {pitch}")
    length = float(np.linalg.norm(p1 - p0))
    if length == 0.0:
        raise InvalidInput("start and goal are the same point")
    duration = check_duration(duration)
    reference = near if near is not None else model.named_poses.get("home")
    first = ik_closed_form(model, p0, pitch, near=reference)
    if not first.success:
        raise TrajectoryRefused(f"the start point: {first.reason}", reason="joint_limit",
                                sample=0, time=0.0)
    branch = BRANCHES.index(first.solutions[0].branch)
    law = TimeLaw(timing)
    # check the path's geometry (and find its shortest duration) at unit duration
    unit = LineTrajectory(model, 1.0, p0, p1, float(pitch), law, branch)
    T_check = duration or 1.0
    checks = max(MIN_CHECKS, math.ceil(min(CHECK_RATE * T_check, MAX_CHECKS)))
    tau = sample_times(1.0, 1.0 / checks)
    q, ok, qd, qdd = unit.motion(tau)
    _check_geometry(model, unit, q, ok, tau, tau * T_check)
    if duration is None:
        ratio_v = float(np.max(np.abs(qd) / model.limits.velocity))
        ratio_a = float(np.max(np.abs(qdd) / model.limits.acceleration))
        duration = max(ratio_v, math.sqrt(ratio_a)) * (1.0 + 1e-3)
    line = LineTrajectory(model, float(duration), p0, p1, float(pitch), law, branch)
    _check_rates(model, qd / duration, qdd / duration**2, tau * duration)
    if dt is not None:
        t = sample_times(line.duration, dt)
        q, ok, qd, qdd = line.motion(t)
        _check_geometry(model, line, q, ok, t / line.duration, t)
        _check_rates(model, qd, qdd, t)
    return line


def _check_geometry(model: ArmModel, unit: LineTrajectory, q: np.ndarray, ok: np.ndarray,
                    tau: np.ndarray, t: np.ndarray) -> None:
    """Refuse the first sample not reached on the branch, or near a singularity."""
    if not ok.all():
        k = int(np.argmin(ok))
        point = unit.path(tau[k : k + 1])[0]
        anywhere = ik_closed_form_batch(model, point, unit.pitch, within_limits=False)
        where = f"sample {k} (t = {t[k]:.6g} s) at {np.round(point[0], 6).tolist()} m"
        if anywhere.success[0]:
            raise TrajectoryRefused(f"{where} needs another IK branch than the start's or "
                                    f"leaves the joint limits", reason="joint_limit",
                                    sample=k, time=float(t[k]))
        raise TrajectoryRefused(f"{where} is outside the workspace", reason="unreachable",
                                sample=k, time=float(t[k]))
    L1, L2, L3, L4 = model.lengths
    t3, t4 = q[:, 1] + q[:, 2], q[:, 1:].sum(axis=1)
    radius = np.abs(L1 + L2 * np.cos(q[:, 1]) + L3 * np.cos(t3) + L4 * np.cos(t4))
    near_singular = (np.abs(np.sin(q[:, 2])) < ELBOW_SINGULAR) | (radius < AXIS_SINGULAR)
    if near_singular.any():
        k = int(np.argmax(near_singular))
        what = "tool over the base axis" if radius[k] < AXIS_SINGULAR else "arm stretched"
        raise TrajectoryRefused(f"sample {k} (t = {t[k]:.6g} s) crosses a singularity: {what}",
                                reason="singularity", sample=k, time=float(t[k]))


def _check_rates(model: ArmModel, qd: np.ndarray, qdd: np.ndarray, t: np.ndarray) -> None:
    for name, values, limit in (("velocity", qd, model.limits.velocity),
                                ("acceleration", qdd, model.limits.acceleration)):
        over = np.abs(values) > limit * (1.0 + LIMIT_SLACK + 1e-4)
        if over.any():
            k, j = (int(v) for v in np.argwhere(over)[0])
            raise TrajectoryRefused(
                f"sample {k} (t = {t[k]:.6g} s): {model.joint_names[j]} {name} "
                f"{abs(values[k, j]):.6g} exceeds its limit {limit[j]:.6g}",
                reason=f"{name}_limit", sample=k, time=float(t[k]))
