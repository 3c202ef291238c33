"""The one clock every part of the twin reads the time from and waits on.

Everything in `twin/` that reads the time or waits takes a `Clock` and uses nothing else
(tests/test_layers.py checks that no other module reads `time.monotonic`, `time.time`,
`time.perf_counter` or calls `time.sleep`). Live, every part gets `REAL`: the machine's
monotonic clock for durations and deadlines, its wall clock for records. A scenario hands
every part one virtual clock instead, so they all run in lockstep on it (DESIGN.md, time).

Two readings, two uses:
    now()   monotonic seconds: durations, deadlines, the loop's schedule; never goes back
    wall()  epoch seconds: what a record says happened when (the ledger, the recorder, the
            cell's status), derived from the same clock, so a virtual run's record is dated
            on its own time
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Clock(Protocol):
    """A source of time and a way to wait on it (seconds)."""

    def now(self) -> float:
        """Monotonic time, s (an arbitrary origin): for durations and deadlines."""
        ...

    def wall(self) -> float:
        """Wall-clock time, s since the epoch: for the record."""
        ...

    def sleep(self, seconds: float) -> None:
        """Wait `seconds` (nothing for zero or less)."""
        ...

    def wait(self, event: threading.Event, timeout: float) -> bool:
        """Wait until `event` is set or `timeout` (s) has passed; whether it is set."""
        ...


class RealClock:
    """The machine's clocks (stateless, so it pickles into the loop's process)."""

    def now(self) -> float:
        return time.monotonic()

    def wall(self) -> float:
        return time.time()

    def sleep(self, seconds: float) -> None:
        if seconds > 0:
            time.sleep(seconds)

    def wait(self, event: threading.Event, timeout: float) -> bool:
        return event.wait(max(0.0, timeout))

    def __eq__(self, other: object) -> bool:
        return isinstance(other, RealClock)

    def __hash__(self) -> int:
        return hash(RealClock)


#: the live twin's clock
REAL = RealClock()
