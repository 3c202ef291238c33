"""Jogging: joint or Cartesian velocity commands held alive by a deadman.

A jog command expires DEADMAN s after its last renewal. Cartesian jogs are capped at
CARTESIAN_SPEED (250 mm/s, ISO 10218-1's reduced speed), mapped to joint velocities by damped
least squares and scaled onto the joint velocity limits; they slow down as manipulability
falls and every jog stops LIMIT_MARGIN short of a joint limit, saying why.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..arm.kinematics import joint_velocity, manipulability
from ..arm.model import ArmModel
from ..errors import InvalidInput

DEADMAN = 0.2  # s
CARTESIAN_SPEED = 0.25  # m/s
LIMIT_MARGIN = 0.05  # rad
#: below this manipulability (m^3) a Cartesian jog slows down in proportion
SLOW_MANIPULABILITY = 0.02


@dataclass(frozen=True)
class Jog:
    """mode "joint": velocity (4,) rad/s; mode "cartesian": velocity (3,) m/s of the tool
    point in the base frame and pitch_rate rad/s. issued: the renewal time (s); hold: the
    press it renews ("" for none: then a renewal after the deadman starts it again)."""

    mode: str
    velocity: tuple[float, ...]
    pitch_rate: float
    issued: float
    hold: str = ""


def make_jog(model: ArmModel, mode: str, velocity: list[float] | tuple[float, ...],
             pitch_rate: float, now: float, hold: str = "") -> Jog:
    """A validated jog command; InvalidInput names the bad field."""
    values = tuple(float(v) for v in velocity)
    if mode == "joint":
        if len(values) != 4:
            raise InvalidInput("a joint jog needs 4 joint velocities (rad/s)")
    elif mode == "cartesian":
        if len(values) != 3:
            raise InvalidInput("a Cartesian jog needs 3 velocities (m/s)")
    else:
        raise InvalidInput(f"jog mode must be 'joint' or 'cartesian', got {mode!r}")
    if not all(math.isfinite(v) for v in (*values, pitch_rate)):
        raise InvalidInput("jog velocities must be finite")
    if mode == "joint":
        over = np.abs(values) > model.limits.velocity
        if over.any():
            j = int(np.argmax(over))
            raise InvalidInput(f"{model.joint_names[j]} jog {values[j]} rad/s exceeds its "
                               f"limit {model.limits.velocity[j]} rad/s")
    return Jog(mode, values, float(pitch_rate), now, hold)


def jog_velocity(model: ArmModel, jog: Jog, q: np.ndarray,
                 now: float) -> tuple[np.ndarray, str]:
    """Joint velocities (rad/s) for the jog at configuration q, and why they are reduced
    ("" if not): "deadman expired", "slowed near a singularity", "j2 at its upper limit"."""
    if now - jog.issued > DEADMAN:
        return np.zeros(4), "deadman expired"
    reason = ""
    if jog.mode == "joint":
        qd = np.array(jog.velocity)
    else:
        v = np.array(jog.velocity)
        speed = float(np.linalg.norm(v))
        if speed > CARTESIAN_SPEED:
            v *= CARTESIAN_SPEED / speed
            reason = "capped at 250 mm/s"
        w = manipulability(model, q, check_limits=False)
        if w < SLOW_MANIPULABILITY:
            v *= max(w / SLOW_MANIPULABILITY, 0.0)
            reason = "slowed near a singularity"
        qd = joint_velocity(model, q, v, jog.pitch_rate, check_limits=False).qd
    lo, hi = model.limits.lower + LIMIT_MARGIN, model.limits.upper - LIMIT_MARGIN
    for j in range(4):
        if (qd[j] > 0 and q[j] >= hi[j]) or (qd[j] < 0 and q[j] <= lo[j]):
            side = "upper" if qd[j] > 0 else "lower"
            reason = f"{model.joint_names[j]} at its {side} limit"
            qd = np.zeros(4) if jog.mode == "cartesian" else np.where(np.arange(4) == j, 0, qd)
    return qd, reason
