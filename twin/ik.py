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
the error grows, joints clamped to their limits, random restarts inside the limits. Works on
position only (3 tasks, 4 joints: minimum-norm steps) or position + pitch. Scalar float maths:
the systems are 3x3 or 4x4, where numpy's call overhead would dominate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from .errors import InvalidInput, Unreachable
from .kinematics import JointsLike, _planar, check_batch, unpack, wrap_angle
from .model import N_JOINTS, ArmModel

#: closed-form branches in the order (base turned, elbow up)
BRANCHES = ("front/elbow-up", "front/elbow-down", "back/elbow-up", "back/elbow-down")
_TWO_PI = 2.0 * math.pi


class IKSolution(NamedTuple):
    """One joint configuration (rad) reaching the target; residual: tool point error, m;
    branch: one of BRANCHES ("numeric" for the numeric solver); distance: Euclidean joint-space
    distance (rad) from the configuration the solutions were sorted by."""

    joints: np.ndarray
    residual: float
    branch: str
    distance: float


@dataclass(frozen=True, slots=True)
class IKResult:
    """What an IK solver found.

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


def _point(position: Sequence[float] | np.ndarray) -> tuple[float, float, float]:
    values = position.tolist() if isinstance(position, np.ndarray) else position
    try:
        x, y, z = (float(v) for v in values)
    except (TypeError, ValueError):
        raise InvalidInput(f"position must be 3 numbers (m), got {position!r}") from None
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise InvalidInput(f"position must be finite, got {[x, y, z]}")
    return x, y, z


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
    best = math.inf
    for side in (1.0, -1.0):
        if pitch is None:
            d = math.hypot(side * rho - L1, z)
            inner = max(0.0, 2.0 * max(L2, L3, L4) - (L2 + L3 + L4))
            outer = L2 + L3 + L4
        else:
            d = math.hypot(side * rho - L1 - L4 * math.cos(pitch), z - L4 * math.sin(pitch))
            inner, outer = abs(L2 - L3), L2 + L3
        best = min(best, max(d - outer, inner - d))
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
    x, y, z = _point(position)
    phi = _pitch(pitch)
    ref = unpack(model, near, check_limits=False) if near is not None else None
    L1, L2, L3, L4 = model.lengths
    rho = math.hypot(x, y)
    yaw = math.atan2(y, x) if rho > 1e-12 else (ref[0] if ref is not None else 0.0)
    cphi, sphi = math.cos(phi), math.sin(phi)
    lo, hi = model.limits.lower, model.limits.upper
    found: list[IKSolution] = []
    rejected: list[str] = []
    reachable = False
    for turned in (False, True):
        r = -rho if turned else rho
        q1 = wrap_angle(yaw + math.pi) if turned else yaw
        rw, zw = r - L1 - L4 * cphi, z - L4 * sphi
        c3 = (rw * rw + zw * zw - L2 * L2 - L3 * L3) / (2.0 * L2 * L3)
        if c3 > 1.0 + 1e-12 or c3 < -1.0 - 1e-12:
            continue
        reachable = True
        base = math.atan2(zw, rw)
        for elbow_up in (True, False):
            s3 = math.sqrt(max(0.0, 1.0 - c3 * c3))
            # elbow above the shoulder-wrist line <=> rw * sin(q3) < 0
            if (rw >= 0.0) == elbow_up:
                s3 = -s3
            q3 = math.atan2(s3, min(1.0, max(-1.0, c3)))
            q2 = wrap_angle(base - math.atan2(L3 * s3, L2 + L3 * c3))
            q4 = wrap_angle(phi - q2 - q3)
            q = (q1, q2, q3, q4)
            branch = BRANCHES[2 * turned + (not elbow_up)]
            if within_limits and not (lo[0] <= q1 <= hi[0] and lo[1] <= q2 <= hi[1]
                                      and lo[2] <= q3 <= hi[2] and lo[3] <= q4 <= hi[3]):
                rejected.append(branch)
                continue
            rr, zz = _planar(model, q2, q3, q4)[:2]
            residual = math.sqrt((rr * math.cos(q1) - x) ** 2 + (rr * math.sin(q1) - y) ** 2
                                 + (zz - z) ** 2)
            distance = math.dist(q, ref) if ref is not None else float(len(found))
            found.append(IKSolution(np.array(q), residual, branch, distance))
    if not reachable:
        _raise_unreachable(model, (x, y, z), phi)
    if not found:
        return IKResult(False, f"every solution violates the joint limits ({', '.join(rejected)})",
                        (), math.inf)
    if ref is not None:
        found.sort(key=lambda s: s.distance)
    return IKResult(True, "ok", tuple(found), found[0].residual)


@dataclass(frozen=True)
class IKBatch:
    """Closed-form IK of N targets: joints (N, 4) rad (NaN where none), success (N,) bool,
    branch (N,) index into BRANCHES (-1 where none)."""

    joints: np.ndarray
    success: np.ndarray
    branch: np.ndarray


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
    L1, L2, L3, L4 = model.lengths
    rho = np.hypot(P[:, 0], P[:, 1])
    yaw = np.arctan2(P[:, 1], P[:, 0])
    cphi, sphi = np.cos(phi), np.sin(phi)
    zw = P[:, 2] - L4 * sphi
    candidates = np.full((4, n, N_JOINTS), np.nan)
    for turned in (0, 1):
        r = -rho if turned else rho
        rw = r - L1 - L4 * cphi
        c3 = (rw * rw + zw * zw - L2 * L2 - L3 * L3) / (2.0 * L2 * L3)
        ok = np.abs(c3) <= 1.0 + 1e-12
        c3 = np.clip(c3, -1.0, 1.0)
        s3abs = np.sqrt(1.0 - c3 * c3)
        q1 = (yaw + math.pi * (1 + turned)) % _TWO_PI - math.pi
        base = np.arctan2(zw, rw)
        for elbow_down in (0, 1):
            s3 = np.where((rw >= 0.0) != bool(elbow_down), -s3abs, s3abs)
            q3 = np.arctan2(s3, c3)
            q2 = (base - np.arctan2(L3 * s3, L2 + L3 * c3) + math.pi) % _TWO_PI - math.pi
            q4 = (phi - q2 - q3 + math.pi) % _TWO_PI - math.pi
            sol = candidates[2 * turned + elbow_down]
            sol[:, 0], sol[:, 1], sol[:, 2], sol[:, 3] = q1, q2, q3, q4
            sol[~ok] = np.nan
    valid = ~np.isnan(candidates[..., 0])
    if within_limits:
        valid &= model.within_limits(candidates)
    if branch is not None:
        pick = np.full(n, branch)
        success = valid[branch]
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
    joints = candidates[pick, np.arange(n)]
    joints[~success] = np.nan
    return IKBatch(joints=joints, success=success, branch=np.where(success, pick, -1))


def ik_numeric(
    model: ArmModel,
    position: Sequence[float] | np.ndarray,
    pitch: float | None = None,
    *,
    q0: JointsLike | None = None,
    tolerance: float = 1e-9,
    max_iterations: int = 50,
    restarts: int = 20,
    seed: int = 0,
) -> IKResult:
    """Numeric IK from q0 (default: the `home` pose or mid-range): tool point at `position`
    (m), and tool pitch `pitch` (rad) when given. Converged when the position error is below
    `tolerance` (m) and the pitch error below `tolerance` (rad).

    Raises Unreachable for a target outside the workspace; a target inside it that the
    solver cannot reach within the limits (after `restarts` random starts) is a result with
    success False and the best residual found.
    """
    x, y, z = _point(position)
    phi = _pitch(pitch) if pitch is not None else None
    if _outside(model, math.hypot(x, y), z, phi) > 1e-12:
        _raise_unreachable(model, (x, y, z), phi)
    if max_iterations < 1 or restarts < 0 or not tolerance > 0:
        raise InvalidInput("max_iterations >= 1, restarts >= 0 and tolerance > 0 are required")
    lo, hi = model.limits.lower.tolist(), model.limits.upper.tolist()
    if q0 is not None:
        start = list(unpack(model, q0, check_limits=False))
        start = [min(max(v, a), b) for v, a, b in zip(start, lo, hi, strict=True)]
    elif "home" in model.named_poses:
        start = list(model.named_poses["home"])
    else:
        start = [(a + b) / 2 for a, b in zip(lo, hi, strict=True)]
    rng: np.random.Generator | None = None
    total = 0
    best: tuple[float, list[float]] = (math.inf, start)
    for search in range(restarts + 1):
        if search:
            rng = rng or np.random.default_rng(seed)
            start = rng.uniform(lo, hi).tolist()
        q, err, iterations, converged = _dls(model, (x, y, z), phi, start, lo, hi, tolerance,
                                             max_iterations)
        total += iterations
        if err < best[0]:
            best = (err, q)
        if converged:
            residual = _position_error(model, q, (x, y, z))
            solution = IKSolution(np.array(q), residual, "numeric", 0.0)
            return IKResult(True, "ok", (solution,), residual, total, search + 1)
    return IKResult(False, f"no convergence in {restarts + 1} searches ({total} iterations); "
                    f"best error {best[0]:.3g}", (), math.inf, total, restarts + 1)


def _position_error(model: ArmModel, q: list[float], target: tuple[float, float, float]) -> float:
    r, z = _planar(model, q[1], q[2], q[3])[:2]
    return math.sqrt((r * math.cos(q[0]) - target[0]) ** 2
                     + (r * math.sin(q[0]) - target[1]) ** 2 + (z - target[2]) ** 2)


def _residual(model: ArmModel, q: list[float], target: tuple[float, float, float],
              phi: float | None) -> tuple[list[float], list[list[float]], float]:
    """Task error e (3 or 4), Jacobian rows (3 or 4 x 4) and |e|^2 at q."""
    q1, q2, q3, q4 = q
    r, z, dr2, dr3, dr4, dz2, dz3, dz4 = _planar(model, q2, q3, q4)
    c1, s1 = math.cos(q1), math.sin(q1)
    e = [target[0] - r * c1, target[1] - r * s1, target[2] - z]
    J = [[-s1 * r, c1 * dr2, c1 * dr3, c1 * dr4],
         [c1 * r, s1 * dr2, s1 * dr3, s1 * dr4],
         [0.0, dz2, dz3, dz4]]
    if phi is not None:
        e.append(wrap_angle(phi - (q2 + q3 + q4)))
        J.append([0.0, 1.0, 1.0, 1.0])
    return e, J, sum(v * v for v in e)


def _dls(model: ArmModel, target: tuple[float, float, float], phi: float | None,
         q: list[float], lo: list[float], hi: list[float], tolerance: float,
         max_iterations: int) -> tuple[list[float], float, int, bool]:
    """One damped least squares search from q; returns (q, |e|, iterations, converged)."""
    e, J, err2 = _residual(model, q, target, phi)
    m = len(e)
    tol2 = tolerance * tolerance
    for iteration in range(1, max_iterations + 1):
        if max(abs(v) for v in e) < tolerance and err2 < tol2 * m:
            return q, math.sqrt(err2), iteration - 1, True
        # A = J J^T + lambda I, lambda = |e|^2 + bias (Levenberg-Marquardt, Sugihara)
        lam = err2 + 1e-9
        A = [[sum(a * b for a, b in zip(Ji, Jk, strict=True)) for Jk in J] for Ji in J]
        for i in range(m):
            A[i][i] += lam
        y = _solve_spd(A, e)
        dq = [sum(J[i][j] * y[i] for i in range(m)) for j in range(N_JOINTS)]
        step = 1.0
        for _ in range(4):
            trial = [min(max(v + step * d, a), b) for v, d, a, b in zip(q, dq, lo, hi, strict=True)]
            e_t, J_t, err2_t = _residual(model, trial, target, phi)
            if err2_t < err2:
                break
            step *= 0.5
        else:
            return q, math.sqrt(err2), iteration, False  # stuck at a limit or a local minimum
        q, e, J, err2 = trial, e_t, J_t, err2_t
    converged = max(abs(v) for v in e) < tolerance
    return q, math.sqrt(err2), max_iterations, converged


def _solve_spd(A: list[list[float]], b: list[float]) -> list[float]:
    """x with A x = b for a small symmetric positive definite A (Cholesky, in place)."""
    n = len(b)
    for j in range(n):
        row = A[j]
        d = row[j] - sum(v * v for v in row[:j])
        row[j] = d = math.sqrt(d)
        for i in range(j + 1, n):
            other = A[i]
            other[j] = (other[j] - sum(other[k] * row[k] for k in range(j))) / d
    x = list(b)
    for i in range(n):
        x[i] = (x[i] - sum(A[i][k] * x[k] for k in range(i))) / A[i][i]
    for i in reversed(range(n)):
        x[i] = (x[i] - sum(A[k][i] * x[k] for k in range(i + 1, n))) / A[i][i]
    return x
