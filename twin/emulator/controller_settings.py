"""The controller's settings: what a CONFIGURE frame sets (gains, the drives' clamps, the
soft limits, the feedback rate and the watchdog), and the same as plain floats for the tick."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from ..link.protocol import COUNTS_PER_RAD, N_JOINTS


@dataclass
class Settings:
    """Configurable at run time by a CONFIGURE frame; units as in `Configure`."""

    kp: np.ndarray = field(default_factory=lambda: np.full(N_JOINTS, 25.0))
    ki: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    kd: np.ndarray = field(default_factory=lambda: np.zeros(N_JOINTS))
    # the drives' clamps: the URDF's limits x DRIVE_HEADROOM (1.1), as the firmware's
    max_velocity: np.ndarray = field(default_factory=lambda: np.array([2.2, 1.65, 2.2, 3.3]))
    max_acceleration: np.ndarray = field(default_factory=lambda: np.array([5.5, 4.4, 5.5, 8.8]))
    lower: np.ndarray = field(default_factory=lambda: np.array([-2.96706, -1.5708, -2.61799,
                                                                -2.61799]))
    upper: np.ndarray = field(default_factory=lambda: np.array([2.96706, 2.61799, 2.61799,
                                                                2.61799]))
    feedback_hz: int = 250
    watchdog_ms: int = 200


@dataclass(frozen=True)
class Scalars:
    """A Settings' limits and gains as plain floats per joint, for the control tick; the
    soft limits in counts too, and the last whole counts inside them."""

    kp: list[float]
    ki: list[float]
    kd: list[float]
    max_velocity: list[float]
    max_acceleration: list[float]
    lower: list[float]
    upper: list[float]
    lower_counts: list[float]
    upper_counts: list[float]
    low: list[float]
    high: list[float]

    @classmethod
    def of(cls, s: Settings) -> Scalars:
        lower = [float(v) * COUNTS_PER_RAD for v in s.lower]
        upper = [float(v) * COUNTS_PER_RAD for v in s.upper]
        return cls([float(v) for v in s.kp], [float(v) for v in s.ki],
                   [float(v) for v in s.kd], [float(v) for v in s.max_velocity],
                   [float(v) for v in s.max_acceleration], [float(v) for v in s.lower],
                   [float(v) for v in s.upper], lower, upper,
                   [float(math.ceil(v)) for v in lower], [float(math.floor(v)) for v in upper])
