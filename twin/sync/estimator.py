"""The joint state estimate: the controller's measurements, latency-compensated with its
device timestamps, fused with the prediction from what the twin commanded.

The device clock (u32 microseconds, wrapping) is unwrapped and mapped onto the host's clock
by the smallest (receive time - device time) over the last OFFSET_WINDOW_S of device time:
the least-delayed frame bounds the offset, so a measurement's age is
`now - (device_time + offset)`, transport delay included. The window lets the offset follow
a device clock that runs slow (a board's ceramic resonator is good to about 0.5 %); with
the minimum over all time, a clock 0.5 % slow made every frame look 0.5 s older per 100 s
run, and the estimate ran that far ahead at the measured velocity.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

WRAP = 1 << 32
#: the span of device time (s) over which the least-delayed frame sets the offset
OFFSET_WINDOW_S = 2.0


class DeviceClock:
    """Maps the controller's wrapping microsecond clock onto the host clock (s)."""

    def __init__(self) -> None:
        self._last_raw: int | None = None
        self._epochs = 0
        #: (device s, receive - device s), increasing in both: the window's minimum first
        self._candidates: deque[tuple[float, float]] = deque()

    @property
    def offset(self) -> float | None:
        """host time - device time (s), from the least-delayed frame of the window."""
        return self._candidates[0][1] if self._candidates else None

    def host_time(self, raw_us: int, received: float) -> float:
        """The host time (s) at which the controller stamped `raw_us`."""
        if self._last_raw is not None and raw_us < self._last_raw:
            if self._last_raw - raw_us > WRAP // 2:
                self._epochs += 1  # a wrap
            else:  # the controller restarted: its clock began again
                self._epochs = 0
                self._candidates.clear()
        self._last_raw = raw_us
        device = (self._epochs * WRAP + raw_us) * 1e-6
        candidate = received - device
        window = self._candidates
        while window and window[-1][1] >= candidate:
            window.pop()  # a later frame with less delay: the older one can never be the min
        window.append((device, candidate))
        while window[0][0] < device - OFFSET_WINDOW_S:
            window.popleft()
        return device + window[0][1]


@dataclass(frozen=True)
class Estimate:
    """q (rad) and qd (rad/s) at the estimate's time; age: of the newest measurement (s);
    latency: of that measurement when it arrived (s)."""

    q: np.ndarray
    qd: np.ndarray
    age: float
    latency: float


class Estimator:
    """Per joint: x <- x + qd_cmd dt (prediction), then x <- x + gain (z - x) with z the
    measurement moved forward by its age at its measured velocity."""

    def __init__(self, gain: float = 0.8) -> None:
        self.gain = gain
        self.clock = DeviceClock()
        self._q: np.ndarray | None = None
        self._qd = np.zeros(4)
        self._last_received = -1.0
        self._measured_at = -float("inf")
        self._latency = 0.0
        self._time: float | None = None

    def update(self, now: float, commanded_qd: np.ndarray,
               measurement: tuple[np.ndarray, np.ndarray, int, float] | None) -> Estimate | None:
        """Advance to `now` (s). measurement: (q, qd, device_time_us, received) of the
        newest state frame, or None; one with a non-finite value is never taken. Returns None
        until a first measurement arrives."""
        dt = 0.0 if self._time is None else now - self._time
        self._time = now
        if self._q is not None:
            self._q = self._q + commanded_qd * dt
        if measurement is not None and measurement[3] > self._last_received and \
                np.all(np.isfinite(measurement[0])) and np.all(np.isfinite(measurement[1])):
            q, qd, device_us, received = measurement
            self._last_received = received
            self._measured_at = self.clock.host_time(device_us, received)
            self._latency = received - self._measured_at
            z = q + qd * max(0.0, now - self._measured_at)
            self._q = z.copy() if self._q is None else self._q + self.gain * (z - self._q)
            self._qd = qd.copy()
        if self._q is None:
            return None
        return Estimate(self._q.copy(), self._qd.copy(), now - self._measured_at,
                        self._latency)
