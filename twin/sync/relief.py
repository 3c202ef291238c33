"""The relief jog: a slow jog in FAULT that frees an arm pressing on something.

Allowed while every stopping fault is acknowledged and the only causes left are RELIEVABLE
(the arm pressing on something), with the drives on and the fault's brake done. It runs at
RELIEF_SPEED and stops if the contact force rises RELIEF_FORCE_RISE N above the least it
saw; a jog that way (within 60 degrees) is refused after that, so renewals cannot press on
in steps.
"""

from __future__ import annotations

import numpy as np

from ..errors import Conflict
from ..record.faults import Fault
from .jog import Jog

#: stopping faults whose cause only a motion removes
RELIEVABLE = ("OVERFORCE",)
#: a relief jog runs at this fraction of the jog speeds ...
RELIEF_SPEED = 0.1
#: ... and stops when the contact force rises this far (N) above the least it saw
RELIEF_FORCE_RISE = 5.0


def direction(jog: Jog) -> np.ndarray:
    """A jog's velocity as a unit vector (zero for a zero jog)."""
    way = np.array(jog.velocity)
    return way / (np.linalg.norm(way) or 1.0)


def _refused(why: str) -> Conflict:
    return Conflict(f"cannot jog while fault: {why}", state="fault")


class Relief:
    """One fault's relief jogs: the least force seen and the way that pressed harder."""

    def __init__(self) -> None:
        self.least_force: float | None = None  # N, since the relief jog began
        self.harder: tuple[str, np.ndarray] | None = None  # (mode, direction) that pressed

    def clear(self) -> None:
        """A reset: the next fault's relief starts afresh."""
        self.least_force, self.harder = None, None

    def admit(self, jog: Jog, faults: tuple[Fault, ...], drives_on: bool, braking: bool,
              running: bool, force: float) -> None:
        """Conflict (saying why) unless this relief jog may start or be renewed now;
        `running`: a relief jog is under way; `braking`: the fault's brake is not done."""
        stopping = [f for f in faults if f.stop_category is not None]
        unacknowledged = [f.code for f in stopping if not f.acknowledged]
        others = [f.code for f in stopping if f.condition_active and f.code not in RELIEVABLE]
        # (a relief jog under way is renewed until released, though its cause has cleared)
        pressing = any(f.condition_active for f in stopping) or running
        why = (f"acknowledge {', '.join(unacknowledged)} first" if unacknowledged else
               f"{', '.join(others)} must clear first" if others else
               "" if pressing else "nothing to relieve: reset")
        if why:
            raise _refused(f"{why} (a jog in fault only frees an arm pressing on something)")
        if not drives_on or (braking and not running):
            raise _refused("the drives are off or the arm is still braking")
        if self.harder is not None and self.harder[0] == jog.mode and \
                float(direction(jog) @ self.harder[1]) > 0.5:
            raise _refused("that way pressed harder; jog the arm another way")
        if not running:
            self.least_force = force

    def limit(self, jog: Jog, target: np.ndarray, force: float) -> tuple[np.ndarray, str]:
        """The relief jog's joint velocities (rad/s) at this force (N), and why it stopped
        ("" while it runs)."""
        least = force if self.least_force is None else min(self.least_force, force)
        self.least_force = least
        if force > least + RELIEF_FORCE_RISE:
            self.harder = (jog.mode, direction(jog))
            return np.zeros(4), (f"stopped: the contact force rose to {force:.1f} N "
                                 f"(from {least:.1f} N)")
        return target * RELIEF_SPEED, ""
