"""The control loop's pace: when each cycle started against its deadline, the statistics
over the last cycles (LoopStats, in every snapshot), and whether the loop keeps its rate
(LOOP_SLOW). It is told the times, on the loop's clock."""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import replace

from .snapshot import LoopStats

#: slow below this share of the set rate, or with a start jitter p99 above this share of a
#: period (at 100 Hz: under 90 Hz, or 1 % of the cycles starting 25 ms late; on an idle
#: machine here the loop keeps 100.0 Hz, p99 0.2-0.4 ms; at load 10-23 it ran 77 Hz, p99 75 ms;
#: at one period, 10 ms, a quiet shared VM's hiccups raised it with nothing wrong: p99 13.3 ms
#: in bench_load's quiet phase, and in 2 of 4 fresh-clone CI runs beside Chromium)
SLOW_RATE = 0.9
SLOW_JITTER = 2.5
#: how often (s) the statistics are recomputed: sorting the window every cycle would itself
#: cost cycles
STATS_PERIOD = 1.0


class Pace:
    """The starts and lateness of the last `window` cycles of a loop at `rate_hz`."""

    def __init__(self, rate_hz: float, window: int) -> None:
        self.rate_hz = rate_hz
        self.overruns = 0  # cycles that started a whole period late
        self._starts: deque[float] = deque(maxlen=window)
        self._late: deque[float] = deque(maxlen=window)
        self._stats: LoopStats | None = None
        self._stats_time = 0.0

    def started(self, start: float, deadline: float) -> bool:
        """A cycle began at `start` (s) for `deadline`; True for an overrun (a whole period
        late: the caller's schedule restarts from `start`)."""
        self._late.append(max(0.0, start - deadline))
        self._starts.append(start)
        overrun = start - deadline > 1.0 / self.rate_hz
        self.overruns += overrun
        return overrun

    def stats(self, now: float, cycles: int, cycle_ms: float, failed_cycles: int
              ) -> tuple[LoopStats, bool]:
        """The statistics with the counts given, and whether the window's figures were
        recomputed now (once per STATS_PERIOD)."""
        if self._stats is not None and now - self._stats_time < STATS_PERIOD:
            return replace(self._stats, cycles=cycles, overruns=self.overruns,
                           cycle_ms=cycle_ms, failed_cycles=failed_cycles), False
        self._stats_time = now
        starts = list(self._starts)
        rate = (len(starts) - 1) / (starts[-1] - starts[0]) if len(starts) > 1 and \
            starts[-1] > starts[0] else 0.0
        late = sorted(self._late) or [0.0]
        self._stats = LoopStats(cycles, rate, statistics.median(late) * 1e3,
                                late[min(len(late) - 1, int(0.99 * len(late)))] * 1e3,
                                late[-1] * 1e3, self.overruns, cycle_ms, failed_cycles)
        return self._stats, True

    def slow(self, stats: LoopStats) -> bool | None:
        """Whether the loop cannot keep its rate by `stats`: a rate under SLOW_RATE of the
        set one, or a start jitter p99 above SLOW_JITTER of a period; None while the window
        is less than half full (just started: too few cycles to judge)."""
        if len(self._starts) < (self._starts.maxlen or 0) // 2:
            return None
        return stats.rate_hz < SLOW_RATE * self.rate_hz or \
            stats.jitter_p99_ms > SLOW_JITTER * 1e3 / self.rate_hz
