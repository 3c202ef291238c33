"""The tool pitches at which a position-only target has a closed-form solution within the
joint limits: the critical pitches that decide every pitch, and one scan over many pitches.

For a tool point p (m, base frame) and a pitch phi (rad), the closed form (twin.arm.ik) gives
up to four solutions: two base sides, two elbows. As phi turns, each solution moves
continuously, and whether it is within the limits changes only where a joint meets a limit
or where the wrist reaches full stretch or fold (there the elbows meet). Each such critical
pitch is a planar two-link solution, so a target is refused, or a pitch found, by the closed
form at the critical pitches and one pitch between each two neighbours: a proof over every
pitch in a few dozen evaluations. The base yaw does not depend on the pitch: a side whose
yaw is outside its limits is left out at once.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import NamedTuple

import numpy as np

from .model import LIMIT_ROUNDING, ArmModel

_TWO_PI = 2.0 * math.pi


class BaseSides(NamedTuple):
    """The base sides (front, turned) whose yaw is within its limits: their yaws (rad) and the
    target's radial coordinate from the shoulder on each (m); floor: the least yaw excess of
    a side left out (rad; inf when none is)."""

    yaws: list[float]
    radial: list[float]
    floor: float


def base_sides(model: ArmModel, target: tuple[float, float, float]) -> BaseSides:
    """The base sides of a tool point (m, base frame) whose yaw is within its limits."""
    x, y, _ = target
    lo, hi = model.limits.lower_floats[0], model.limits.upper_floats[0]
    rho, yaw = math.hypot(x, y), math.atan2(y, x)
    yaws, radial, floor = [], [], math.inf
    for q1, a in ((yaw, rho - model.lengths[0]),
                  ((yaw + _TWO_PI) % _TWO_PI - math.pi, -rho - model.lengths[0])):
        excess = max(lo - q1, q1 - hi)
        if excess <= LIMIT_ROUNDING:
            yaws.append(min(max(q1, lo), hi))
            radial.append(a)
        else:
            floor = min(floor, excess)
    return BaseSides(yaws, radial, floor)


def _two_link(d2: float, angle: float, near: float, far: float, out: list[float]) -> None:
    """Append the absolute angles (rad) of the far link of a planar two-link chain (link
    lengths near, far, m) reaching the point at squared distance d2 (m^2) and `angle` (rad)
    from its base, for both elbows; nothing when the point is out of its reach."""
    if near * far == 0.0:  # one link of no length: the point at the other's length
        if abs(math.sqrt(d2) - near - far) <= 1e-12:
            out.append(angle)
        return
    k = (d2 - near * near - far * far) / (2.0 * near * far)
    if not -1.0 - 1e-12 <= k <= 1.0 + 1e-12:
        return
    elbow = math.acos(1.0 if k > 1.0 else -1.0 if k < -1.0 else k)
    cos, sin = math.cos(elbow), math.sin(elbow)
    turn = math.atan2(far * sin, near + far * cos)
    out.append(angle - turn + elbow)
    out.append(angle + turn - elbow)


def critical_pitches(model: ArmModel, target: tuple[float, float, float],
                      radial: Sequence[float]) -> list[float]:
    """The tool pitches (rad, in [-pi, pi), sorted) at which a pitch joint is at a limit or
    the wrist at the arm's full stretch or fold, on the base sides at `radial` (m, the
    target's radial coordinate from the shoulder); then the midpoint between each two
    neighbours (and across pi).

    Between two critical pitches the closed form's solutions move continuously and none
    crosses a limit (a crossing is a joint held at its limit: a critical pitch), so each has
    one verdict throughout. Each critical pitch is a two-link solution in the arm's plane:
    the wrist at full stretch or fold (links 2 and 3 as one link of L2 + L3 or |L2 - L3|);
    q3 at a limit (links 2 and 3 one rigid link); q4 at a limit (links 3 and 4 one rigid
    link, at mu to link 3); q2 at a limit (links 3 and 4 from the elbow). The base yaw does
    not depend on the pitch."""
    _, L2, L3, L4 = model.lengths
    z = target[2]
    lo, hi = model.limits.lower_floats, model.limits.upper_floats
    found: list[float] = []
    for a in radial:
        d2, angle = a * a + z * z, math.atan2(z, a)
        for reach in (L2 + L3, abs(L2 - L3)):
            _two_link(d2, angle, reach, L4, found)
        for held in (lo[2], hi[2]):
            _two_link(d2, angle, math.hypot(L2 + L3 * math.cos(held), L3 * math.sin(held)), L4,
                      found)
        for held in (lo[3], hi[3]):
            mx, mz = L3 + L4 * math.cos(held), L4 * math.sin(held)
            rigid: list[float] = []  # its angle: q2 + q3 + mu
            _two_link(d2, angle, L2, math.hypot(mx, mz), rigid)
            shift = held - math.atan2(mz, mx)
            found += [t + shift for t in rigid]
        for held in (lo[1], hi[1]):
            vx, vz = a - L2 * math.cos(held), z - L2 * math.sin(held)
            _two_link(vx * vx + vz * vz, math.atan2(vz, vx), L3, L4, found)
    if not found:
        return [0.0]  # nothing changes with the pitch: one pitch decides
    found = sorted((phi + math.pi) % _TWO_PI - math.pi for phi in found)
    return found + [(u + v) / 2.0 for u, v in zip(found, [*found[1:], found[0] + _TWO_PI],
                                                   strict=True)]


def pitch_scan(model: ArmModel, target: tuple[float, float, float], sides: BaseSides,
               pitches: np.ndarray, ref: np.ndarray,
               preferred: int = 0) -> tuple[np.ndarray | None, float]:
    """Every closed-form branch at each tool pitch (rad) at once, on `sides`: the solution
    within the limits nearest `ref` (joint distance; at the first of the `preferred` leading
    pitches that has one, if any does), or None and the least limit violation over those
    branches and pitches (rad; inf where no branch reaches the target at any of them).

    The joints are one (joint, side, elbow, pitch) array, and elbow down is elbow up
    mirrored (q3 -> -q3, q2 -> base + offset): a few dozen array operations, whatever the
    sides and branches."""
    _, L2, L3, L4 = model.lengths
    z = target[2]
    cphi, sphi = np.cos(pitches), np.sin(pitches)
    rw = np.subtract.outer(sides.radial, L4 * cphi)  # (side, pitch): the wrist, arm's plane
    zw = z - L4 * sphi
    c3 = rw * rw
    c3 += zw * zw - (L2 * L2 + L3 * L3)
    c3 *= 0.5 / (L2 * L3)
    reached = (np.abs(c3) <= 1.0 + 1e-12)[:, None]
    np.minimum(c3, 1.0, out=c3)
    np.maximum(c3, -1.0, out=c3)
    q = np.empty((3, len(rw), 2, len(pitches)))  # q2, q3, q4
    up = q[1, :, 0]
    np.copysign(np.arccos(c3), rw, out=up)
    np.negative(up, out=up)  # elbow up: rw * sin(q3) < 0
    np.negative(up, out=q[1, :, 1])
    offset = np.arctan2(L3 * np.sin(up), L2 + L3 * c3)
    base = np.arctan2(zw, rw)
    base += math.pi
    np.subtract(base, offset, out=q[0, :, 0])
    np.add(base, offset, out=q[0, :, 1])
    np.subtract(pitches + math.pi, q[0], out=q[2])  # (base holds the pi that q2 is wrapped by)
    q[2] -= q[1]
    q[2] += math.pi
    np.remainder(q[::2], _TWO_PI, out=q[::2])
    q[::2] -= math.pi
    over = np.maximum(model.limits.lower[1:, None, None, None] - q,
                      q - model.limits.upper[1:, None, None, None]).max(axis=0)
    ok = (over <= LIMIT_ROUNDING) & reached
    if not ok.any():
        return None, max(0.0, float(np.where(reached, over, math.inf).min()))
    if preferred and ok[..., :preferred].any():
        ok[..., int(np.argmax(ok[..., :preferred].any(axis=(0, 1)))) + 1:] = False
    side = np.nonzero(ok)[0]
    candidates = np.column_stack((np.array(sides.yaws)[side], q[:, ok].T))
    np.clip(candidates, model.limits.lower, model.limits.upper, out=candidates)
    best = int(np.argmin(np.sum((candidates - ref) ** 2, axis=1)))
    return candidates[best], 0.0
