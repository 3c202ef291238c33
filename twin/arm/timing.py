"""Time laws: how a motion progresses along its path, s(tau) for tau = t / T in [0, 1].

Every law rises from s(0) = 0 to s(1) = 1. Derivatives are with respect to tau; for a motion
of duration T, ds/dt = s'(tau) / T and d2s/dt2 = s''(tau) / T^2, which is what makes the
minimum duration of a path a closed-form scaling (see `twin.arm.trajectory`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import InvalidInput

#: s(tau) as ascending polynomial coefficients: rest to rest, zero end accelerations (quintic)
QUINTIC = (0.0, 0.0, 0.0, 10.0, -15.0, 6.0)
#: rest to rest, free end accelerations (cubic)
CUBIC = (0.0, 0.0, 3.0, -2.0)
#: the polynomial laws by kind (s = tau for the constant one)
POLYNOMIALS: dict[str, tuple[float, ...]] = {"quintic": QUINTIC, "cubic": CUBIC,
                                             "constant": (0.0, 1.0)}
LAWS = ("quintic", "cubic", "trapezoid", "constant")


@dataclass(frozen=True)
class TimeLaw:
    """A normalised time law.

    kind: "quintic", "cubic", "trapezoid" (constant acceleration for blend * T, cruise,
    constant deceleration) or "constant" (s = tau: the seed's line, a velocity step at both
    ends). blend: the trapezoid's acceleration fraction of the duration, in (0, 0.5].
    """

    kind: str
    blend: float = 0.25

    def __post_init__(self) -> None:
        if self.kind not in LAWS:
            raise InvalidInput(f"unknown time law {self.kind!r}; choose one of {', '.join(LAWS)}")
        if self.kind == "trapezoid" and not 0.0 < self.blend <= 0.5:
            raise InvalidInput(f"trapezoid blend must be in (0, 0.5], got {self.blend}")

    @property
    def coefficients(self) -> tuple[float, ...] | None:
        """Ascending polynomial coefficients of s(tau), or None for piecewise laws."""
        return POLYNOMIALS.get(self.kind)

    @property
    def peak_rate(self) -> float:
        """max s'(tau): the peak speed of a unit motion of unit duration."""
        if self.kind == "quintic":
            return 1.875
        if self.kind == "cubic":
            return 1.5
        if self.kind == "trapezoid":
            return 1.0 / (1.0 - self.blend)
        return 1.0

    @property
    def peak_curvature(self) -> float:
        """max |s''(tau)|: the peak acceleration of a unit motion of unit duration (0 for the
        constant law, whose end steps are not counted)."""
        if self.kind == "quintic":
            return 10.0 / math.sqrt(3.0)
        if self.kind == "cubic":
            return 6.0
        if self.kind == "trapezoid":
            return 1.0 / (self.blend * (1.0 - self.blend))
        return 0.0

    def evaluate(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """s, s', s'' at tau (clipped to [0, 1])."""
        s, ds, dds = self.derivatives(tau)
        return s, ds, dds

    def straight(self, start: np.ndarray, goal: np.ndarray, duration: float,
                 t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """x = start + (goal - start) s(t / T), and its first and second time derivatives,
        (N, D) each at times t (N,) s, for points start, goal (D,) and duration T > 0 s."""
        rates = self.derivatives(t / duration)  # s, s', s'' -> d/dt: s' / T, s'' / T^2
        rates[1] /= duration
        rates[2] /= duration * duration
        x, xd, xdd = rates[:, :, None] * (goal - start)  # (3, N, D)
        x += start
        return x, xd, xdd

    def derivatives(self, tau: np.ndarray) -> np.ndarray:
        """s, s', s'' at tau (N,) (clipped to [0, 1]) as the rows of one (3, N) array."""
        # clipped by two ufuncs (np.clip's wrapper costs more than both on a short array)
        tau = np.minimum(np.maximum(np.asarray(tau, dtype=float), 0.0), 1.0)
        table = _TABLES.get(self.kind)
        if table is not None:
            # the powers 1, tau, tau^2, ... (K, N), times the law's coefficients and its
            # derivatives': one matrix product for all three
            return table @ (tau ** _POWERS[: table.shape[1], None])
        f = self.blend
        v = 1.0 / (1.0 - f)
        a = v / f
        rise, fall = tau < f, tau > 1.0 - f
        rest = 1.0 - tau
        s = np.where(rise, 0.5 * a * tau**2, np.where(fall, 1.0 - 0.5 * a * rest**2,
                                                       v * (tau - 0.5 * f)))
        ds = np.where(rise, a * tau, np.where(fall, a * rest, v))
        dds = np.where(rise, a, np.where(fall, -a, 0.0))
        return np.stack([s, ds, dds])


def _table(coefficients: tuple[float, ...]) -> np.ndarray:
    """(3, K): the ascending coefficients of s, s' and s'' (zero-padded to K)."""
    c = np.asarray(coefficients, dtype=float)
    d1 = c[1:] * np.arange(1, len(c))
    d2 = d1[1:] * np.arange(1, len(d1))
    table = np.zeros((3, len(c)))
    table[0], table[1, : len(d1)], table[2, : len(d2)] = c, d1, d2
    return table


#: the exponents of the polynomial laws' powers of tau
_POWERS = np.arange(len(QUINTIC), dtype=float)
#: the polynomial laws' coefficient tables (see _table)
_TABLES = {kind: _table(coefficients) for kind, coefficients in POLYNOMIALS.items()}


def trapezoid_for_limits(rate: float, curvature: float) -> tuple[float, TimeLaw]:
    """The time-optimal trapezoid for a unit motion with peak speed `rate` (1/s) and peak
    acceleration `curvature` (1/s^2): returns (duration T in s, its TimeLaw).

    A triangle (blend 0.5) when the speed limit is never reached.
    """
    if not (rate > 0 and curvature > 0 and math.isfinite(rate) and math.isfinite(curvature)):
        raise InvalidInput(f"trapezoid limits must be positive, got {rate}, {curvature}")
    if rate * rate / curvature >= 1.0:
        T = 2.0 / math.sqrt(curvature)
        return T, TimeLaw("trapezoid", 0.5)
    T = 1.0 / rate + rate / curvature
    return T, TimeLaw("trapezoid", (rate / curvature) / T)
