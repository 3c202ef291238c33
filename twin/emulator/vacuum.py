"""The suction cup's vacuum: the pump, the seal and the release valve as first-order
dynamics (the plant, twin/emulator/plant.py, decides whether the cup seals)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class VacuumModel:
    """Pressure in kPa gauge (negative is suction) with time constants in s.

    Pumping on a sealed cup tends to `sealed_kpa`, on an open cup to `open_kpa`; with the
    pump off the release valve vents towards 0. A leak (fault injection: a torn seal) raises
    the sealed level to `leak_kpa`, too weak to hold. A worn lip leaks too, in parallel with
    the pump: `wear` is the leak's conductance over the pump's, so a sealed cup tends to
    `sealed_kpa / (1 + wear)` with the time constant `tau_pump_s / (1 + wear)` (an orifice
    of fixed size against a pump of fixed flow, linearised: the held vacuum weakens and the
    evacuation slows as a cup wears, the trends a condition monitor watches).
    """

    sealed_kpa: float = -75.0
    open_kpa: float = -6.0
    leak_kpa: float = -22.0
    tau_pump_s: float = 0.15
    tau_vent_s: float = 0.08
    held_kpa: float = -40.0  # a part sticks below this
    released_kpa: float = -30.0  # ... and drops above this (hysteresis)

    def after(self, kpa: float, dt: float, pump: bool, sealed: bool, leak: bool,
              wear: float = 0.0) -> float:
        """The pressure `dt` s after `kpa`, with the `pump` on or off, on a `sealed` cup or
        an open one, a `leak` or not, its lip worn by `wear` (>= 0)."""
        if not pump:
            target, tau = 0.0, self.tau_vent_s
        elif not sealed:
            target, tau = self.open_kpa, self.tau_pump_s
        elif leak:
            target, tau = self.leak_kpa, self.tau_pump_s
        else:
            target, tau = self.sealed_kpa / (1.0 + wear), self.tau_pump_s / (1.0 + wear)
        return kpa + (target - kpa) * (1.0 - math.exp(-dt / tau))


@dataclass
class CupWear:
    """A cup that wears (set by the emulator's control channel, a scenario's [[fault]]):
    `wear` now (VacuumModel's), `wear_per_grip` added each time the cup seals on a piece,
    `tear_at` the wear at which the seal tears (0: never); `torn` from then on (a leak)."""

    wear: float = 0.0
    wear_per_grip: float = 0.0
    tear_at: float = 0.0
    torn: bool = False

    def sealed(self) -> None:
        """The cup sealed on a piece: it wears, and tears once worn through."""
        self.wear += self.wear_per_grip
        self.torn = self.torn or (self.tear_at > 0.0 and self.wear >= self.tear_at)


@dataclass
class GaugeDrift:
    """The vacuum gauge's zero drifting (set by the control channel, a scenario's [[fault]]):
    `rate_kpa_per_h`, and the offset it has reached, kPa (what the gauge reads at
    atmosphere): the sensor's reading is the pressure plus it."""

    rate_kpa_per_h: float = 0.0
    offset_kpa: float = 0.0

    def step(self, dt: float) -> None:
        """`dt` s pass."""
        self.offset_kpa += self.rate_kpa_per_h * dt / 3600.0

    def sensed(self, kpa: float) -> float:
        """What the gauge senses of a true pressure `kpa` (gauge): off by its drift."""
        return kpa + self.offset_kpa
