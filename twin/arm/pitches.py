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

from ._scalar import critical, scan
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
    return critical(model.lengths, model.limits.lower_floats, model.limits.upper_floats,
                    target[2], list(radial))


def pitch_scan(model: ArmModel, target: tuple[float, float, float], sides: BaseSides,
               pitches: Sequence[float], ref: Sequence[float],
               preferred: int = 0) -> tuple[np.ndarray | None, float]:
    """Every closed-form branch at each tool pitch (rad) at once, on `sides`: the solution
    within the limits nearest `ref` (joint distance; at the first of the `preferred` leading
    pitches that has one, if any does), or None and the least limit violation over those
    branches and pitches (rad; inf where no branch reaches the target at any of them).

    Elbow down is elbow up mirrored (q3 -> -q3, q2 -> base + offset).
    Compiled (`_scalar.scan`: ~0.1 us a branch and pitch; the numpy arrays it replaced cost
    1.5 us an operation, a few dozen of them)."""
    return scan(model.lengths, model.limits.lower_floats, model.limits.upper_floats, target[2],
                sides.yaws, sides.radial, list(pitches), list(ref), preferred, LIMIT_ROUNDING)
