"""A joint's drive train as the plant models it: a hybrid stepper through a 20:1 reducer.

A stepper's rotor does not sit on its step. Its 50 teeth are held by the field with a torque
that grows as the rotor lags, T_h sin(2 pi lag / pitch), so it lags its step by the load
angle where that torque meets the load, asin(load / T_h) pitch / (2 pi): at most a quarter
of a tooth pitch, one full step. Past half a pitch the field pulls it on to the next tooth:
it slips a whole pitch (4 full steps, 16 encoder counts, 6.3 mrad at the joint) and the steps
are lost. The torque it can give falls with speed (the windings' inductance against the
drive's voltage): T_h / (1 + |speed| / corner), half the holding torque at the corner speed.
The reducer's friction is referred to the joint: Coulomb (smoothed through zero speed) plus
viscous; `factor` scales both (fault injection: a joint whose friction grows).

The plant drives each joint with a pybullet velocity motor (the joint's speed after a step is
the rate asked, within the force): the rotor's speed plus a share of its distance from where
the rotor is to be, with the pull-out torque less the friction as its force.

Units: N m, rad and rad/s at the joint (after the reducer); `holding_nm` is the URDF's effort.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..link.protocol import COUNTS_PER_RAD

#: counts a full step (quarter steps: twin/link/protocol.py), full steps a tooth pitch
MICROSTEPS, STEPS_PER_PITCH = 4, 4
#: a tooth pitch at the joint, rad: 4 full steps of 4 counts each
PITCH = MICROSTEPS * STEPS_PER_PITCH / COUNTS_PER_RAD
#: the speed (rad/s) under which the Coulomb friction is smoothed: tanh(speed / this)
STICTION_RAD_S = 0.01
#: the drive current's and the rotor's own smoothing of the load it feels, s (a microstep
#: is a step of the field: without it each count's jump would swing the load angle)
LOAD_TAU_S = 0.02
#: the rotor follows its steps smoothed over this (s): counts come whole (about three a
#: period at 1.1 rad/s, alternating 2 and 3), and a motor that followed each within a period
#: would swing the arm's whole inertia at each, where the field's spring and the rotor's
#: inertia smooth them (the plant's torques still swing +-35 N m on j1 at a steady speed,
#: +-54 before the drives were steppers: pybullet's motor is stiffer than a field)
RATE_TAU_S = 0.005
#: the share of a joint's distance from its rotor's place its motor takes up in a period
TAKE_UP = 0.5


@dataclass
class Stepper:
    """One joint's stepper and reducer (see the module's docstring)."""

    holding_nm: float
    corner_rad_s: float
    coulomb_nm: float
    viscous_nm_s: float
    factor: float = 1.0  # the friction's, over the new reducer's
    load_nm: float = 0.0  # the load the rotor feels, smoothed (LOAD_TAU_S)
    raw: float = 0.0  # the step rate, smoothed once (RATE_TAU_S), rad/s
    rate: float = 0.0  # ... and twice
    smoothed: float | None = None  # the steps' position, smoothed (RATE_TAU_S), rad
    step: float = 0.0  # where the rotor's steps put it (the drive's steps less `lost`), rad
    lost: float = 0.0  # steps that did not move the joint (rad): never made up

    def anchor(self, steps: float, at: float) -> None:
        """The drive's steps (rad) taken up where its joint is (`at`, rad): power on, or
        the brakes released; its field at rest there."""
        self.step, self.lost = at, steps - at
        self.smoothed, self.raw, self.rate, self.load_nm = None, 0.0, 0.0, 0.0

    def command(self, steps: float, stalled: bool, at: float, speed: float, torque: float,
                dt: float) -> tuple[float, float]:
        """The motor's rate (rad/s) and force (N m) for this period: the drive's `steps`
        (rad; all lost when `stalled`), its joint `at` rad turning at `speed` rad/s, and the
        torque (N m) its motor gave the last period; a rotor past half a pitch from its
        step slips to the tooth it is nearest."""
        before = self.step
        if stalled:  # the rotor slips: the steps sent to it are lost
            self.lost = steps - before
        else:
            self.step = steps - self.lost
        slip = slipped(self.step - at)
        self.lost += slip
        self.step -= slip
        if slip and self.smoothed is not None:
            self.smoothed -= slip  # (the rotor took another tooth: the field did not move)
        field, rate = self.follow(self.step, self.step + slip - before, dt)
        friction, pullout = self.friction_nm(speed), self.pullout_nm(speed)
        rotor = field - self.lag(torque + friction, pullout, dt)
        return rate + TAKE_UP * (rotor - at - rate * dt) / dt, max(0.0, pullout - abs(friction))

    def pullout_nm(self, speed: float) -> float:
        """The most torque the motor gives at `speed` (rad/s) before its rotor slips."""
        return self.holding_nm / (1.0 + abs(speed) / self.corner_rad_s)

    def friction_nm(self, speed: float) -> float:
        """The reducer's friction torque against `speed` (rad/s), as the motor must give it."""
        return self.factor * (self.coulomb_nm * math.tanh(speed / STICTION_RAD_S)
                              + self.viscous_nm_s * speed)

    def follow(self, step: float, stepped: float, dt: float) -> tuple[float, float]:
        """Where the rotor's field is at the end of this period (rad) and how fast it turns
        (rad/s), its step at `step` rad then after `stepped` rad of steps in the period's
        `dt` s: the rate smoothed twice (RATE_TAU_S; the field's spring and the rotor's
        inertia), the position drawn to the step, on it at a steady rate."""
        share = min(1.0, dt / RATE_TAU_S)
        self.raw += (stepped / dt - self.raw) * share
        self.rate += (self.raw - self.rate) * share
        if self.smoothed is None:
            self.smoothed = step
        speed = self.rate + (step - self.smoothed - self.rate * dt) * share / dt
        self.smoothed += speed * dt
        return self.smoothed, speed

    def lag(self, load_nm: float, pullout_nm: float, dt: float) -> float:
        """The rotor's lag behind its step (rad), the load (N m) it gave over the last `dt`
        s smoothed in: where the field's torque, `pullout_nm` at most, meets it."""
        self.load_nm += (load_nm - self.load_nm) * min(1.0, dt / LOAD_TAU_S)
        share = max(-1.0, min(1.0, self.load_nm / pullout_nm))
        return math.asin(share) * PITCH / (2.0 * math.pi)


def slipped(lag: float) -> float:
    """The steps (rad) a rotor `lag` rad behind its step has lost: whole pitches, once it is
    past half of one (the field then holds it a tooth further back)."""
    return PITCH * round(lag / PITCH) if abs(lag) > PITCH / 2 else 0.0


#: the new reducers' friction at each joint (Coulomb N m, viscous N m s/rad): a planetary
#: stage's running torque, about 3 % of the drive's holding torque, and 1 % of it per rad/s
FRICTION = ((2.4, 0.8), (3.6, 1.2), (1.8, 0.6), (0.45, 0.15))


def steppers(holding_nm: list[float], corner_rad_s: list[float]) -> list[Stepper]:
    """The arm's four drives: their holding torques (N m, the URDF's efforts) and corner
    speeds (rad/s), with the new reducers' FRICTION."""
    return [Stepper(h, c, coulomb, viscous) for h, c, (coulomb, viscous)
            in zip(holding_nm, corner_rad_s, FRICTION, strict=True)]
