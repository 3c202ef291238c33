"""Inverse kinematics: closed form (position + tool pitch) and numeric (damped least squares).

Both solvers return an IKResult that says whether they succeeded and why not; a target
outside the workspace raises Unreachable with its distance outside, in metres.

Closed form. For a tool point p (m, base frame) and pitch phi (rad), the base yaw is
q1 = atan2(y, x) ("front") or that plus pi ("back", the arm reaching over its shoulder); the
wrist (j4 axis) is L4 behind the tool point along the pitch direction, and (q2, q3) is the
two-link solution to it, elbow up or down; q4 = phi - q2 - q3. So up to four solutions,
filtered by the joint limits and sorted by distance from a given configuration.

Numeric. The seed's Newton-Raphson q <- q + J^-1 e, made robust: Levenberg-Marquardt damping
lambda = |e|^2 + a singularity term (Sugihara 2011, Nakamura-Hanafusa 1986), step halving when
the error grows, joints clamped to their limits. Works on position only (3 tasks, 4 joints:
minimum-norm steps) or position + pitch. Scalar float maths, compiled (`_scalar.c`): the
systems are 3x3 or 4x4, where numpy's call overhead, or CPython's per operation, would
dominate. A search that does not converge (or stalls on a limit) restarts from the closed
form, which also proves at once when no configuration within the limits reaches the target:
the verdict at a tool pitch changes only at the critical pitches where a joint is at a limit
or the wrist at full stretch or fold, each a two-link solution, so a few dozen pitches decide
every pitch. No random restarts, no sampling, no long refusals.

The closed form's (one target and a batch) and the search's arithmetic is in `_scalar.c`; this
module checks the inputs, builds the results, and holds the aimed restarts.
"""

from __future__ import annotations

import contextlib
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Annotated, NamedTuple

import numpy as np

from ..errors import InvalidInput, Unreachable
from ._scalar import branches, closed_form, dls
from .kinematics import JointsLike, check_batch, check_point, unpack
from .model import LIMIT_ROUNDING, ArmModel
from .pitches import base_sides, critical_pitches, pitch_scan

#: closed-form branches in the order (base turned, elbow up)
BRANCHES = ("front/elbow-up", "front/elbow-down", "back/elbow-up", "back/elbow-down")


class IKSolution(NamedTuple):
    """One joint configuration (rad) reaching the target; residual: tool point error, m;
    branch: one of BRANCHES ("numeric" for the numeric solver); distance: Euclidean joint-space
    distance (rad) from the configuration the solutions were sorted by."""

    joints: Annotated[np.ndarray, "rad, j1..j4"]
    residual: Annotated[float, "tool point error, m"]
    branch: Annotated[str, "front/elbow-up, front/elbow-down, back/elbow-up, back/elbow-down "
                      "or numeric"]
    distance: Annotated[float, "joint-space distance (rad) from the configuration the "
                        "solutions were sorted by (near), or the solution's place (0, 1, ...)"]


class IKResult(NamedTuple):
    """What an IK solver found (a NamedTuple, as IKSolution: immutable, and built in half
    the time of a frozen dataclass, which counts in a 5 us solve).

    success: a solution within the limits and tolerance exists; reason: why not (or "ok");
    solutions: best first; residual: the best solution's tool point error (m, inf if none);
    iterations: Newton steps taken (0 for the closed form); searches: starts tried.
    """

    success: bool
    reason: str
    solutions: tuple[IKSolution, ...]
    residual: float
    iterations: int = 0
    searches: int = 1

    @property
    def joints(self) -> np.ndarray:
        """The best solution's joints (rad); InvalidInput when there is none."""
        if not self.solutions:
            raise InvalidInput(f"no IK solution: {self.reason}")
        return self.solutions[0].joints


#: IKSolution and IKResult from a tuple of all their fields, on the fast paths (the
#: NamedTuples' own constructors are Python functions: 0.2 us a call, a tenth of a closed
#: form's time)
_solution = functools.partial(tuple.__new__, IKSolution)
_result = functools.partial(tuple.__new__, IKResult)


def _pitch(pitch: float) -> float:
    try:
        value = float(pitch)
    except (TypeError, ValueError):
        raise InvalidInput(f"pitch must be a number (rad), got {pitch!r}") from None
    if not math.isfinite(value):
        raise InvalidInput(f"pitch must be finite, got {value}")
    return value


def _outside(model: ArmModel, rho: float, z: float, pitch: float | None) -> float:
    """How far (m) the target at radial rho, height z lies outside the workspace (<= 0 inside).

    With a pitch, the wrist must be within the two-link annulus [|L2 - L3|, L2 + L3] of the
    shoulder; without, the tool point within [inner, L2 + L3 + L4] of it. Front or back.
    """
    L1, L2, L3, L4 = model.lengths
    if pitch is None:
        outer = L2 + L3 + L4
        inner = 2.0 * (L2 if L2 > L3 and L2 > L4 else L3 if L3 > L4 else L4) - outer
        a = b = 0.0
    else:
        outer, inner = L2 + L3, abs(L2 - L3)
        a, b = L4 * math.cos(pitch), L4 * math.sin(pitch)
    if inner < 0.0:
        inner = 0.0
    best = math.inf
    for radial in (rho - L1 - a, -rho - L1 - a):  # the front side, then the turned one
        d = math.hypot(radial, z - b)
        gap = d - outer if d - outer > inner - d else inner - d
        if gap < best:
            best = gap
        if best <= 0.0:
            break  # inside on this side: the target is reachable
    return best


def _raise_unreachable(model: ArmModel, point: tuple[float, float, float],
                       pitch: float | None) -> None:
    x, y, z = point
    gap = _outside(model, math.hypot(x, y), z, pitch)
    what = f"at pitch {pitch:.6g} rad" if pitch is not None else "at any pitch"
    raise Unreachable(
        f"target {[round(v, 6) for v in point]} m is {gap:.6g} m outside the workspace {what}",
        distance=gap,
    )


def ik_closed_form(
    model: ArmModel,
    position: Sequence[float] | np.ndarray,
    pitch: float = -math.pi / 2,
    *,
    near: JointsLike | None = None,
    within_limits: bool = True,
) -> IKResult:
    """Every configuration placing the tool point at `position` (m) with tool pitch `pitch`
    (rad), best first: sorted by joint distance from `near` (default: the first branch order).

    Raises Unreachable when no configuration reaches the target even ignoring joint limits.
    With within_limits, solutions outside the limits are dropped; if none is left the result
    has success False and a reason naming the limits that were hit.
    """
    x, y, z = check_point(position)
    phi = _pitch(pitch)
    ref = unpack(model, near, check_limits=False) if near is not None else None
    # the four branches' arithmetic and the sort, compiled (_scalar.c)
    reachable, kept, rejected = closed_form(
        model.lengths, model.limits.lower_floats, model.limits.upper_floats, x, y, z,
        math.hypot(x, y), phi, within_limits, LIMIT_ROUNDING, BRANCHES, ref)
    if not reachable:
        _raise_unreachable(model, (x, y, z), phi)
    if not kept:
        return IKResult(False, f"every solution violates the joint limits ({', '.join(rejected)})",
                        (), math.inf)
    found = tuple(map(_solution, kept))
    return _result((True, "ok", found, found[0][1], 0, 1))


@dataclass(frozen=True)
class IKBatch:
    """Closed-form IK of N targets: joints (N, 4) rad (NaN where none), success (N,) bool,
    branch (N,) index into BRANCHES (-1 where none)."""

    joints: np.ndarray
    success: np.ndarray
    branch: np.ndarray


def _branches(model: ArmModel, P: np.ndarray, phi: np.ndarray,
              indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The closed form's solutions of the branches `indices` (into BRANCHES) for positions
    P (N, 3) m at pitches phi (N,) rad, limits not applied: joints (B, N, 4) rad and whether
    the branch reaches each target (B, N). Compiled (`_scalar.branches`: the same two-link
    solution as the single target's closed form, in one loop over the targets)."""
    return branches(model.lengths, P[:, 0], P[:, 1], P[:, 2], phi, tuple(indices))


def ik_closed_form_batch(
    model: ArmModel,
    positions: np.ndarray,
    pitch: float | np.ndarray = -math.pi / 2,
    *,
    near: JointsLike | np.ndarray | None = None,
    branch: int | None = None,
    within_limits: bool = True,
) -> IKBatch:
    """Vectorised closed-form IK for positions (N, 3) m and pitch (scalar or (N,)) rad.

    With `branch` (an index into BRANCHES) every target uses that branch; otherwise each
    takes the valid solution nearest to `near` ((4,) or (N, 4) rad; default: branch order).
    Targets that cannot be reached (or only outside the limits) have success False; nothing
    raises for them, so one bad target does not hide the others.
    """
    P = np.asarray(positions, dtype=float)
    if P.ndim != 2 or P.shape[1] != 3 or not np.isfinite(P).all():
        raise InvalidInput(f"positions must be a finite (N, 3) array, got shape {P.shape}")
    n = len(P)
    phi = np.broadcast_to(np.asarray(pitch, dtype=float), (n,))
    if not np.isfinite(phi).all():
        raise InvalidInput("pitch must be finite")
    if branch is not None and branch not in range(len(BRANCHES)):
        raise InvalidInput(f"branch must be 0..{len(BRANCHES) - 1}, got {branch}")
    indices = tuple(range(4)) if branch is None else (branch,)
    candidates, valid = _branches(model, P, phi, indices)
    if within_limits:
        valid &= model.within_limits(candidates, LIMIT_ROUNDING)
        np.clip(candidates, model.limits.lower, model.limits.upper, out=candidates)
    if branch is not None:
        pick = np.zeros(n, dtype=int)
        success = valid[0]
    else:
        if near is None:
            cost = np.arange(4.0)[:, None] * np.ones(n)
        else:
            ref = np.asarray(near, dtype=float)
            check_batch(model, np.atleast_2d(ref), check_limits=False)
            cost = np.linalg.norm(candidates - ref, axis=-1)
        cost = np.where(valid, cost, np.inf)
        pick = np.argmin(cost, axis=0)
        success = np.isfinite(cost[pick, np.arange(n)])
    joints = candidates[0] if branch is not None else candidates[pick, np.arange(n)]
    joints[~success] = np.nan
    chosen = np.asarray(indices)[pick]
    return IKBatch(joints=joints, success=success, branch=np.where(success, chosen, -1))


#: the first search's iterations (from q0): nearly all that converge do so within 8
FIRST_SEARCH = 10
#: ... and it is given up when a step leaves more than this of the error: of 1,927 random
#: targets that converge within it, none leaves more than 0.8 after its second step, and
#: of 200 that no configuration within the limits reaches, all do by their fourth
STALL = 0.8
#: after the pitch the search ended at, the closed form is tried at q0's pitch and then at q0's
#: plus these (rad), nearest first: the leading pitches of the scan
PITCH_STEPS = tuple(math.radians(sign * k * 30) for k in range(1, 7) for sign in (1, -1))[:-1]


def ik_numeric(
    model: ArmModel,
    position: Sequence[float] | np.ndarray,
    pitch: float | None = None,
    *,
    q0: JointsLike | None = None,
    tolerance: float = 1e-9,
    max_iterations: int = 50,
    restart: bool = True,
) -> IKResult:
    """Numeric IK from q0 (default: the `home` pose with its yaw turned to the target):
    tool point at `position` (m), and tool pitch `pitch` (rad) when given. Converged when
    the norm of the task error (position in m and pitch in rad together) is below `tolerance`.

    With `pitch`, the search starts from the closed form's solution nearest q0 (the closed
    form lists every solution: none within the limits is a refusal at once). Without, a
    search from q0 that does not converge within FIRST_SEARCH iterations is restarted, with
    max_iterations, from a closed-form solution within the limits: at the pitch it ended at or
    q0's, else the one nearest q0 over a scan of the tool pitch (the critical pitches and one
    between each two, which prove a refusal: `_nearest_at_any_pitch`). restart=False: the one
    search from q0 only, with max_iterations (a local solution or none). Raises Unreachable
    for a target outside the workspace; one inside it that no configuration within the
    limits reaches is a result with success False saying so.
    """
    x, y, z = check_point(position)
    phi = _pitch(pitch) if pitch is not None else None
    if _outside(model, math.hypot(x, y), z, phi) > 1e-12:
        _raise_unreachable(model, (x, y, z), phi)
    if max_iterations < 1 or not tolerance > 0:
        raise InvalidInput("max_iterations >= 1 and tolerance > 0 are required")
    lo, hi = model.limits.lower_floats, model.limits.upper_floats
    if q0 is not None:
        start = [min(max(v, a), b) for v, a, b in
                 zip(unpack(model, q0, check_limits=False), lo, hi, strict=True)]
    else:
        home = model.named_poses.get("home")
        start = list(home) if home else [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
        yaw = math.atan2(y, x)  # (clamped by comparisons: min/max calls cost ~0.15 us)
        start[0] = lo[0] if yaw < lo[0] else hi[0] if yaw > hi[0] else yaw
    total, searches = 0, 1
    if not restart:
        q, err, residual, total, converged = _dls(model, (x, y, z), phi, start, lo, hi,
                                                  tolerance, max_iterations)
        solutions = (IKSolution(q, residual, "numeric", 0.0),) if converged else ()
        return IKResult(converged, "ok" if converged else f"no convergence from q0 (error "
                        f"{err:.3g})", solutions, residual if converged else math.inf, total)
    if phi is not None:  # the closed form lists every solution: its nearest is the seed
        closed = ik_closed_form(model, (x, y, z), phi, near=start)
        seed = closed.solutions[0].joints if closed.success else None
        why = closed.reason
    else:
        q, err, residual, total, converged = _dls(model, (x, y, z), phi, start, lo, hi,
                                                  tolerance, min(max_iterations, FIRST_SEARCH),
                                                  STALL)
        if converged:
            return _result((True, "ok", (_solution((q, residual, "numeric", 0.0)),),
                            residual, total, 1))
        seed, why = _nearest_at_any_pitch(model, (x, y, z), start, q[1] + q[2] + q[3])
        searches = 2
    if seed is None:
        return IKResult(False, "no configuration within the joint limits reaches the target: "
                        + why, (), math.inf, total, searches)
    q, err, residual, iterations, converged = _dls(model, (x, y, z), phi, seed.tolist(), lo,
                                                   hi, tolerance, max_iterations)
    total += iterations
    if not converged:  # (the closed form's solution is exact: round-off at most)
        return IKResult(False, f"no convergence from the closed form's solution (error "
                        f"{err:.3g})", (), math.inf, total, searches)
    return _result((True, "ok", (_solution((q, residual, "numeric", 0.0)),), residual, total,
                    searches))


def _nearest_at_any_pitch(model: ArmModel, target: tuple[float, float, float],
                          start: Sequence[float], tried: float) -> tuple[np.ndarray | None, str]:
    """A closed-form solution within the limits: at the pitch the search ended at (`tried`,
    rad), the start's, or the start's plus PITCH_STEPS, the first that has one (nearest
    `start`); else the nearest `start` (joint distance) over the critical pitches and those
    between them; None and why when there is none.

    None is a proof, not a sample: whether a pitch has a solution within the limits changes
    only at a critical pitch (`critical_pitches`), so the critical pitches and one pitch
    between each two neighbours decide it for every pitch."""
    with contextlib.suppress(Unreachable):  # (not at this pitch)
        closed = ik_closed_form(model, target, tried, near=start)
        if closed.success:
            return closed.solutions[0].joints, "ok"
    sides = base_sides(model, target)
    if not sides.yaws:
        return None, (f"the base yaw is outside its limits on both sides, by {sides.floor:.3g} "
                      f"rad at the least")
    critical = critical_pitches(model, target, sides.radial)
    here = start[1] + start[2] + start[3]
    steps = [here, *(here + step for step in PITCH_STEPS)]
    joints, violation = pitch_scan(model, target, sides, steps + critical, start, len(steps))
    if joints is None:
        least = min(sides.floor, violation)
        if not math.isfinite(least):
            return None, "no tool pitch reaches it"
        return None, (f"every configuration violates the joint limits (at each tool pitch where "
                      f"a limit or the reach begins or ends, and between; the least excess "
                      f"{least:.3g} rad)")
    return joints, "ok"


#: Levenberg-Marquardt damping lambda = MU |e|^2 + LAMBDA_MIN (Sugihara's choice, tuned)
MU = 0.1
LAMBDA_MIN = 1e-9


def _dls(model: ArmModel, target: tuple[float, float, float], phi: float | None,
         q: list[float], lo: tuple[float, ...], hi: tuple[float, ...], tolerance: float,
         max_iterations: int, stall: float = math.inf) -> tuple[np.ndarray, float, float, int,
                                                          bool]:
    """One damped least squares search from q; with `stall`, given up from its third step on
    when a step leaves more than `stall` of the error (|e| ratio): stuck on a limit.

    Returns (q (4,) rad, |e| of the whole task, |e| of the position alone in m, iterations,
    converged).

    The step is dq = J^T (J J^T + lambda I)^-1 e, computed in the frame turned by q1 about
    z: there the tangential row of J is (r, 0, 0, 0) and decouples from the radial, height
    and pitch rows, leaving a 2x2 (position) or 3x3 (position + pitch) system over q2..q4.
    Damping lambda = MU |e|^2 + LAMBDA_MIN. Active set: a joint on a limit that the step
    pushes outwards is held (j1) or taken out of the system (j2..j4, solved again without
    it); the step is halved up to 4 times until the error falls, each trial clamped to the
    limits; a step that never does ends the search (stuck). Compiled (`_scalar.dls`);
    tests/scalar_reference.py writes the same search in Python, which the C equals bit for
    bit (tests/test_scalar.py).
    """
    return dls(model.lengths, lo, hi, target, phi, q, tolerance, max_iterations, stall, MU,
               LAMBDA_MIN)
