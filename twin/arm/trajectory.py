"""Joint-space trajectories: point to point (quintic, cubic, trapezoid, jerk-limited) and
through waypoints; sampling at any dt. Pure: numpy and ruckig, no I/O.

Point-to-point motions with a polynomial or trapezoid law move every joint on the straight
line q(t) = q0 + (qf - q0) s(t / T), so the joints start and stop together. Without a given
duration, T is the shortest that keeps every joint within its velocity and acceleration limit:
with V = min_j vmax_j / |dq_j| and A = min_j amax_j / |dq_j| (the unit path's speed and
acceleration budgets), T = max(peak_rate / V, sqrt(peak_curvature / A)); the trapezoid picks
its blend to be time-optimal. The `jerk` profile is ruckig's time-optimal jerk-limited motion.

Long (tests/test_layers.py LONG allows it): every kind of joint trajectory (time law, jerk-limited,
jerk-limited through via points, spline) shares the one base class, the sampling and the
limit budgets here, and the planners' one entry, plan_joint.
"""

from __future__ import annotations

import io
import itertools
import math
from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np
import ruckig

from ..errors import InvalidInput, TrajectoryRefused
from .kinematics import JointsLike, tool_pitch_batch, tool_points_batch
from .model import N_JOINTS, ArmModel
from .names import PROFILES
from .timing import TimeLaw, trapezoid_for_limits

#: relative slack when comparing a motion with its limits (round-off only)
LIMIT_SLACK = 1e-9


@dataclass(frozen=True)
class Samples:
    """A trajectory sampled at times t (N,) s: q, qd, qdd (N, 4) in rad, rad/s, rad/s^2;
    tool (N, 3) the tool point in the base frame, m, and pitch (N,) rad, computed from q
    when first read (a check of the joints alone never pays for the forward kinematics)."""

    t: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    qdd: np.ndarray
    model: ArmModel = field(repr=False, compare=False)

    @cached_property
    def tool(self) -> np.ndarray:
        """The tool point at each sample, (N, 3) m, base frame."""
        return tool_points_batch(self.model, self.q, check_limits=False)

    @cached_property
    def pitch(self) -> np.ndarray:
        """The tool pitch at each sample, (N,) rad."""
        return tool_pitch_batch(self.model, self.q, check_limits=False)

    def to_csv(self, header: bool = True) -> str:
        """CSV text: t, q1..q4, qd1..qd4, qdd1..qdd4, x, y, z, pitch (SI units); without
        the header line for the chunks after the first."""
        names = ["t", *(f"{p}{i}" for p in ("q", "qd", "qdd") for i in range(1, 5)),
                 "x", "y", "z", "pitch"]
        table = np.column_stack([self.t, self.q, self.qd, self.qdd, self.tool, self.pitch])
        out = io.StringIO()
        np.savetxt(out, table, delimiter=",", header=",".join(names) if header else "",
                   comments="", fmt="%.17g")
        return out.getvalue()


def sample_count(duration: float, dt: float) -> int:
    """How many samples `sample_times(duration, dt)` gives, without making them."""
    if not (math.isfinite(dt) and dt > 0):
        raise InvalidInput(f"dt must be a positive number of seconds, got {dt}")
    if duration == 0.0:
        return 1
    ratio = duration / dt
    if not ratio <= 10_000_000:  # also catches an overflow to infinity
        raise InvalidInput(f"dt {dt} s gives more than 10 million samples over {duration} s")
    n = math.floor(ratio + 1e-9)
    return n + 1 + (abs(n * dt - duration) > 1e-9 * max(1.0, duration))


def sample_times(duration: float, dt: float) -> np.ndarray:
    """0, dt, 2 dt, ... and the duration itself (always the last sample), s."""
    count = sample_count(duration, dt)
    if duration == 0.0:
        return np.zeros(1)
    n = math.floor(duration / dt + 1e-9)
    t = np.arange(n + 1) * dt
    return t if count == n + 1 else np.append(t, duration)


@dataclass(frozen=True, eq=False)
class JointTrajectory(ABC):
    """A planned motion of the four joints over [0, duration] s."""

    model: ArmModel = field(repr=False)
    duration: float

    @property
    @abstractmethod
    def profile(self) -> str:
        """The profile name (one of PROFILES, "spline" or a line's timing)."""

    @abstractmethod
    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """q, qd, qdd (N, 4) at times t (N,) s, clipped to [0, duration]."""

    def sample(self, dt: float, first: int = 0, count: int | None = None) -> Samples:
        """Samples every dt seconds, the last one at the duration; `first` and `count` pick
        a window of them by index (for paging)."""
        t = sample_times(self.duration, dt)[first:None if count is None else first + count]
        q, qd, qdd = self.evaluate(t)
        return Samples(t, q, qd, qdd, self.model)


@dataclass(frozen=True, eq=False)
class PointToPoint(JointTrajectory):
    """q(t) = start + (goal - start) s(t / T) for a TimeLaw s."""

    start: np.ndarray
    goal: np.ndarray
    law: TimeLaw

    @property
    def profile(self) -> str:
        return self.law.kind

    @property
    def coefficients(self) -> np.ndarray | None:
        """Per joint polynomial coefficients in t (s), ascending powers: shape (4, degree + 1)
        so that q_j(t) = sum_k c[j, k] t^k; None for the trapezoid."""
        law = self.law.coefficients
        if law is None:
            return None
        if self.duration == 0.0:
            return np.column_stack([self.start, np.zeros((N_JOINTS, len(law) - 1))])
        powers = self.duration ** -np.arange(len(law))
        c = np.outer(self.goal - self.start, np.asarray(law) * powers)
        c[:, 0] += self.start
        return c

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=float)
        if self.duration == 0.0:
            zeros = np.zeros((len(t), N_JOINTS))
            return self.start + zeros, zeros, zeros.copy()
        return self.law.straight(self.start, self.goal, self.duration, t)


@dataclass(frozen=True, eq=False)
class JerkLimited(JointTrajectory):
    """ruckig's time-optimal, jerk-limited, time-synchronised motion, from rest (or from
    start_velocity) to rest (or to goal_velocity), rad/s."""

    start: np.ndarray
    goal: np.ndarray
    plan: ruckig.Trajectory = field(repr=False)
    start_velocity: np.ndarray | None = None
    goal_velocity: np.ndarray | None = None

    @property
    def profile(self) -> str:
        return "jerk"

    def __reduce__(self) -> tuple[object, ...]:
        """ruckig's Trajectory does not pickle: re-plan (deterministic) from the inputs."""
        return (_replan_jerk, (self.model, self.start, self.goal, self.duration,
                               self.start_velocity, self.goal_velocity))

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        rows = [self.plan.at_time(float(ti)) for ti in times]
        q, qd, qdd = (np.array([row[k] for row in rows]).reshape(len(times), N_JOINTS)
                      for k in range(3))
        return q, qd, qdd


@dataclass(frozen=True, eq=False)
class JerkChain(JointTrajectory):
    """Jerk-limited segments one after the other, each starting at its predecessor's end
    position and velocity: a move through via points without stopping at them."""

    segments: tuple[JerkLimited, ...]

    @property
    def profile(self) -> str:
        return "jerk"

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        times = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        ends = np.cumsum([seg.duration for seg in self.segments])
        index = np.minimum(np.searchsorted(ends, times, side="right"), len(ends) - 1)
        q, qd, qdd = (np.empty((len(times), N_JOINTS)) for _ in range(3))
        for k, seg in enumerate(self.segments):
            mine = index == k
            if mine.any():
                offset = ends[k] - seg.duration
                q[mine], qd[mine], qdd[mine] = seg.evaluate(times[mine] - offset)
        return q, qd, qdd


@dataclass(frozen=True, eq=False)
class Spline(JointTrajectory):
    """A clamped cubic spline through waypoints (K, 4) at knot times (K,) s: positions,
    velocities and accelerations continuous, at rest at both ends."""

    knots: np.ndarray
    waypoints: np.ndarray
    velocities: np.ndarray

    @property
    def profile(self) -> str:
        return "spline"

    def evaluate(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        t = np.clip(np.asarray(t, dtype=float), 0.0, self.duration)
        i = np.clip(np.searchsorted(self.knots, t, side="right") - 1, 0, len(self.knots) - 2)
        h = (self.knots[i + 1] - self.knots[i])[:, None]
        u = ((t - self.knots[i])[:, None]) / h
        p0, p1 = self.waypoints[i], self.waypoints[i + 1]
        m0, m1 = self.velocities[i] * h, self.velocities[i + 1] * h
        h00, h10, h01, h11 = 2 * u**3 - 3 * u**2 + 1, u**3 - 2 * u**2 + u, -2 * u**3 + 3 * u**2, \
            u**3 - u**2
        q = h00 * p0 + h10 * m0 + h01 * p1 + h11 * m1
        qd = ((6 * u**2 - 6 * u) * p0 + (3 * u**2 - 4 * u + 1) * m0 + (-6 * u**2 + 6 * u) * p1
              + (3 * u**2 - 2 * u) * m1) / h
        qdd = ((12 * u - 6) * p0 + (6 * u - 4) * m0 + (6 - 12 * u) * p1 + (6 * u - 2) * m1) / h**2
        return q, qd, qdd


def _unit_budgets(model: ArmModel, delta: np.ndarray) -> tuple[float, float]:
    """(V, A): the fastest speed and acceleration (1/s, 1/s^2) along s for a move of delta."""
    V = A = math.inf  # (scalar maths: four joints, where numpy's calls would dominate)
    for d, v, a in zip(delta.tolist(), model.limits.velocity_floats,
                       model.limits.acceleration_floats, strict=True):
        if d != 0.0:
            V, A = min(V, v / abs(d)), min(A, a / abs(d))
    return V, A


#: the longest plan, s (11.6 days: beyond, powers of the duration overflow)
MAX_DURATION_S = 1e6


def check_duration(value: float | None) -> float | None:
    """A plan's duration (s) as a float, or None (minimum time); InvalidInput unless in
    (0, MAX_DURATION_S]."""
    if value is None:
        return None
    if not (isinstance(value, int | float) and 0 < value <= MAX_DURATION_S):  # NaN fails
        raise InvalidInput(f"duration must be a positive number of seconds up to "
                           f"{MAX_DURATION_S:g}, got {value!r}")
    return float(value)


def plan_joint(
    model: ArmModel,
    start: JointsLike,
    goal: JointsLike,
    profile: str = "quintic",
    duration: float | None = None,
) -> PointToPoint | JerkLimited:
    """A rest-to-rest joint move from start to goal (rad), synchronised over all joints.

    profile: "quintic" (the seed's), "cubic", "trapezoid" or "jerk" (ruckig). duration (s):
    None for the shortest within the limits; a given one shorter than that is refused with
    the limit that binds and the minimum.
    """
    if profile not in PROFILES:
        raise InvalidInput(f"unknown profile {profile!r}; choose one of {', '.join(PROFILES)}")
    q0 = model.check_joints(start, what="start")
    q1 = model.check_joints(goal, what="goal")
    wanted = check_duration(duration)
    if profile == "jerk":
        return _plan_jerk(model, q0, q1, wanted)
    V, A = _unit_budgets(model, q1 - q0)
    if math.isinf(V):
        return PointToPoint(model, wanted or 0.0, q0, q1, TimeLaw("quintic"))
    if profile == "trapezoid":
        t_min, law = trapezoid_for_limits(V, A)
        if wanted is not None and wanted > t_min:
            # the slowest trapezoid of this duration within A: the smallest blend
            blend = 0.5 * (1.0 - math.sqrt(max(0.0, 1.0 - 4.0 / (A * wanted**2))))
            law = TimeLaw("trapezoid", max(blend, 1e-6))
        t_v = t_a = t_min
    else:
        law = TimeLaw(profile)
        t_v, t_a = law.peak_rate / V, math.sqrt(law.peak_curvature / A)
        t_min = max(t_v, t_a)
    if wanted is not None and wanted < t_min * (1.0 - LIMIT_SLACK):
        reason = "velocity_limit" if t_v >= t_a else "acceleration_limit"
        raise TrajectoryRefused(
            f"a {profile} move of {wanted:.6g} s breaks the joints' "
            f"{reason.replace('_', ' ')}s; the shortest is {t_min:.6g} s", reason=reason)
    return PointToPoint(model, wanted or t_min, q0, q1, law)


def _plan_jerk(model: ArmModel, q0: np.ndarray, q1: np.ndarray, duration: float | None,
               v0: np.ndarray | None = None, v1: np.ndarray | None = None) -> JerkLimited:
    # ruckig 0.19 fails ("error in step 1") exactly on some profile boundaries, e.g. a move
    # of 2 amax^3 / jmax^2 (0.1 rad for j3): a jerk limit lower by one part in a million
    # steps off the boundary and stays within the limits.
    for jerk_scale in (1.0, 1.0 - 1e-6):
        inp = ruckig.InputParameter(N_JOINTS)
        inp.current_position, inp.target_position = q0.tolist(), q1.tolist()
        inp.current_acceleration = inp.target_acceleration = [0.0] * N_JOINTS
        inp.current_velocity = [0.0] * N_JOINTS if v0 is None else v0.tolist()
        inp.target_velocity = [0.0] * N_JOINTS if v1 is None else v1.tolist()
        inp.max_velocity = model.limits.velocity.tolist()
        inp.max_acceleration = model.limits.acceleration.tolist()
        inp.max_jerk = (model.limits.jerk * jerk_scale).tolist()
        if duration is not None:
            inp.minimum_duration = duration
        plan = ruckig.Trajectory(N_JOINTS)
        try:
            result = ruckig.Ruckig(N_JOINTS).calculate(inp, plan)
            break
        except ruckig.RuckigError as exc:
            error = exc
    else:
        raise TrajectoryRefused(f"ruckig cannot plan this move: {error}", reason="planner")
    if result not in (ruckig.Result.Working, ruckig.Result.Finished):
        raise TrajectoryRefused(f"ruckig cannot plan this move: {result}", reason="planner")
    if duration is not None and plan.duration > duration * (1.0 + LIMIT_SLACK):
        raise TrajectoryRefused(
            f"a jerk-limited move of {duration:.6g} s breaks the joints' limits; the shortest "
            f"is {plan.duration:.6g} s", reason="jerk_limit")
    return JerkLimited(model, float(plan.duration), q0, q1, plan, v0, v1)


def _replan_jerk(model: ArmModel, q0: np.ndarray, q1: np.ndarray, duration: float,
                 v0: np.ndarray | None = None, v1: np.ndarray | None = None) -> JerkLimited:
    """The same jerk-limited plan again (for unpickling); ruckig is asked for a minimum
    duration only when the plan was stretched beyond its shortest."""
    plan = _plan_jerk(model, q0, q1, None, v0, v1)
    if duration > plan.duration * (1.0 + LIMIT_SLACK):
        plan = _plan_jerk(model, q0, q1, duration, v0, v1)
    return plan


def plan_via(model: ArmModel, start: np.ndarray, via: np.ndarray,
             goal: np.ndarray) -> JerkChain:
    """A jerk-limited move from rest at `start` through `via` to rest at `goal` (rad) that
    does not stop at the via point (plan_through with one via)."""
    return plan_through(model, start, [via], goal)


def plan_through(model: ArmModel, start: np.ndarray, vias: Sequence[np.ndarray],
                 goal: np.ndarray) -> JerkChain:
    """A jerk-limited move from rest at `start` through each of `vias` in turn to rest at
    `goal` (rad) that does not stop at the via points: a joint that keeps its direction at
    a via passes it at the speed it could reach from rest over the shorter of its two legs
    (at most its limit), sqrt(a d) within the velocity limit; a joint that turns back (or
    does not move on one side) passes it at rest."""
    points = [model.check_joints(start, what="start"),
              *(model.check_joints(v, what=f"via {k + 1}") for k, v in enumerate(vias)),
              model.check_joints(goal, what="goal")]
    passing: list[np.ndarray | None] = [None]
    for before, here, after in zip(points, points[1:], points[2:], strict=False):
        first, second = here - before, after - here
        keeps = np.sign(first) * np.sign(second) > 0
        speed = np.minimum(np.sqrt(model.limits.acceleration *
                                   np.minimum(np.abs(first), np.abs(second))),
                           model.limits.velocity)
        passing.append(np.where(keeps, np.sign(first) * speed * (1.0 - 1e-6), 0.0))
    passing.append(None)
    legs = tuple(_plan_jerk(model, points[k], points[k + 1], None, passing[k], passing[k + 1])
                 for k in range(len(points) - 1))
    return JerkChain(model, sum(leg.duration for leg in legs), legs)


def _spline_velocities(knots: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Knot velocities (K, 4) of the C2 cubic spline at rest at both ends."""
    k = len(knots)
    h = np.diff(knots)
    velocities = np.zeros_like(points)
    if k > 2:
        M = np.zeros((k - 2, k - 2))
        rhs = np.zeros((k - 2, points.shape[1]))
        for row, i in enumerate(range(1, k - 1)):
            M[row, row] = 2.0 * (h[i - 1] + h[i])
            if row > 0:
                M[row, row - 1] = h[i]
            if row < k - 3:
                M[row, row + 1] = h[i - 1]
            rhs[row] = 3.0 * (h[i] * (points[i] - points[i - 1]) / h[i - 1]
                              + h[i - 1] * (points[i + 1] - points[i]) / h[i])
        velocities[1:-1] = np.linalg.solve(M, rhs)
    return velocities


def _spline_peaks(knots: np.ndarray, points: np.ndarray,
                  velocities: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Exact per-joint peak |qd| and |qdd| of a cubic Hermite spline: qdd is linear on each
    segment (extremes at knots), qd quadratic (extremes at knots or its vertex)."""
    h = np.diff(knots)[:, None]
    p0, p1, v0, v1 = points[:-1], points[1:], velocities[:-1], velocities[1:]
    # on a segment, qd(u) = v0 + b u + c u^2 with u in [0, 1]
    b = (6 * (p1 - p0) / h - 4 * v0 - 2 * v1)
    c = (-6 * (p1 - p0) / h + 3 * v0 + 3 * v1)
    u_star = np.where(np.abs(c) > 1e-15, -b / (2 * np.where(c == 0, 1, c)), 0.0)
    inside = (u_star > 0) & (u_star < 1)
    vertex = np.where(inside, v0 + b * u_star + c * u_star**2, 0.0)
    peak_v = np.max(np.abs(np.concatenate([velocities, vertex])), axis=0)
    a0 = (b / h)
    a1 = (b + 2 * c) / h
    peak_a = np.max(np.abs(np.concatenate([a0, a1])), axis=0)
    return peak_v, peak_a


def plan_waypoints(model: ArmModel, waypoints: np.ndarray,
                   times: np.ndarray | None = None) -> Spline:
    """A C2 cubic spline through waypoints (K >= 2, 4) rad, at rest at both ends.

    times (K,) s, increasing from 0, places each waypoint; a timing that breaks a limit is
    refused. Without times, each segment gets the shortest trapezoid time of its own
    straight move and the whole timing is then scaled to the shortest that respects every
    velocity and acceleration limit (the peaks are exact, not sampled).
    """
    points = np.asarray(waypoints, dtype=float)
    if points.ndim != 2 or points.shape[1] != N_JOINTS or len(points) < 2:
        raise InvalidInput(f"waypoints must have shape (K >= 2, 4), got {points.shape}")
    for i, q in enumerate(points):
        model.check_joints(q, what=f"waypoint {i}")
    if times is None:
        segments = []
        for a, b in itertools.pairwise(points):
            V, A = _unit_budgets(model, b - a)
            segments.append(0.0 if math.isinf(V) else trapezoid_for_limits(V, A)[0])
        if min(segments) <= 0.0:
            raise InvalidInput("consecutive waypoints must differ")
        knots = np.concatenate([[0.0], np.cumsum(segments)])
        peak_v, peak_a = _spline_peaks(knots, points, _spline_velocities(knots, points))
        k = max(float(np.max(peak_v / model.limits.velocity)),
                math.sqrt(float(np.max(peak_a / model.limits.acceleration))))
        knots = knots * k
    else:
        knots = np.asarray(times, dtype=float)
        if knots.shape != (len(points),) or not np.all(np.isfinite(knots)) or knots[0] != 0.0 \
                or np.any(np.diff(knots) <= 0):
            raise InvalidInput("times must be K finite, increasing values starting at 0 s")
    velocities = _spline_velocities(knots, points)
    peak_v, peak_a = _spline_peaks(knots, points, velocities)
    for name, peak, limit in (("velocity", peak_v, model.limits.velocity),
                              ("acceleration", peak_a, model.limits.acceleration)):
        j = int(np.argmax(peak / limit))
        if peak[j] > limit[j] * (1.0 + 1e-6):
            raise TrajectoryRefused(
                f"{model.joint_names[j]} reaches {name} {peak[j]:.6g}, above its limit "
                f"{limit[j]:.6g}; slow the timing down", reason=f"{name}_limit")
    return Spline(model, float(knots[-1]), knots, points, velocities)
