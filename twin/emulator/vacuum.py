"""The suction cup's vacuum: the pump, the seal and the release valve as first-order
dynamics (the plant, twin/emulator/plant.py, decides whether the cup seals)."""

from __future__ import annotations

import math
from dataclasses import dataclass


@dataclass
class VacuumModel:
    """Pressure in kPa gauge (negative is suction) with time constants in s.

    Pumping on a sealed cup tends to `sealed_kpa`, on an open cup to `open_kpa`; with the
    pump off the release valve vents towards 0. A leak (fault injection) raises the sealed
    level to `leak_kpa`, too weak to hold.
    """

    sealed_kpa: float = -75.0
    open_kpa: float = -6.0
    leak_kpa: float = -22.0
    tau_pump_s: float = 0.15
    tau_vent_s: float = 0.08
    held_kpa: float = -40.0  # a part sticks below this
    released_kpa: float = -30.0  # ... and drops above this (hysteresis)

    def after(self, kpa: float, dt: float, pump: bool, sealed: bool, leak: bool) -> float:
        """The pressure `dt` s after `kpa`, with the `pump` on or off, on a `sealed` cup or
        an open one, a `leak` or not."""
        if not pump:
            target, tau = 0.0, self.tau_vent_s
        elif not sealed:
            target, tau = self.open_kpa, self.tau_pump_s
        else:
            target, tau = (self.leak_kpa if leak else self.sealed_kpa), self.tau_pump_s
        return kpa + (target - kpa) * (1.0 - math.exp(-dt / tau))
