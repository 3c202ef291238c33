"""The cell as a machine of the line: its PackML state (ISA-TR88.00.02) and this shift's
OEE, what the upstream cutter's PLC and the MES read from every machine on a line.

The PackML state is derived from the twin's lifecycle and the cell's run state and phase
(`packml_state`; docs/plant-floor.md has the table). The states the twin passes in one step
(Starting, Clearing, Aborting, Unholding, Suspending, Unsuspending, Completing, Complete)
are never shown: nothing in the cell lasts between them.

OEE per shift (`ShiftLedger`): the time in each state is summed as the twin's snapshots
arrive (its clock, s), and the shift's pieces come from the cell's ledger:

    availability = Execute's time / the shift's time observed (its planned production time)
    performance  = ideal cycle time x pieces handled / Execute's time (at most 1)
    quality      = good pieces (placed or sorted to scrap, each where it belongs)
                   / pieces handled (good, and failed: dropped, or left for the operator)
    oee          = availability x performance x quality

Shifts start at fixed local times of day (`Shifts`); a shift's figures are kept when the
next begins (`previous`).
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import datetime, timedelta
from enum import IntEnum

from ..errors import InvalidInput
from ..sync.lifecycle import LATCHED, UNDER_WAY, Lifecycle
from .status import Phase, RunState


class PackML(IntEnum):
    """PackML's states, by their PackTags StateCurrent numbers."""

    CLEARING = 1
    STOPPED = 2
    STARTING = 3
    IDLE = 4
    SUSPENDED = 5
    EXECUTE = 6
    STOPPING = 7
    ABORTING = 8
    ABORTED = 9
    HOLDING = 10
    HELD = 11
    UNHOLDING = 12
    SUSPENDING = 13
    UNSUSPENDING = 14
    RESETTING = 15
    COMPLETING = 16
    COMPLETE = 17

    @property
    def label(self) -> str:
        """The state's name as ISA-TR88 writes it ("Execute")."""
        return self.name.capitalize()


def packml_state(lifecycle: Lifecycle, unacknowledged: bool, run_state: RunState,
                 phase: Phase) -> PackML:
    """The cell's PackML state: a latched fault not yet acknowledged is Aborted, and
    acknowledged (cleared, waiting for its reset) Stopped; drives off Stopped; homing
    Resetting; the cell stopped with the drives on Idle; running Execute, or Suspended
    while it waits for a piece from the line; paused Holding while the arm still moves,
    then Held, as it is while a prompt waits for the operator; stopping Stopping."""
    if lifecycle in LATCHED:
        return PackML.ABORTED if unacknowledged else PackML.STOPPED
    if lifecycle in (Lifecycle.DISCONNECTED, Lifecycle.CONNECTED):
        return PackML.STOPPED
    if lifecycle == Lifecycle.HOMING:
        return PackML.RESETTING
    if run_state == RunState.RUNNING:
        return PackML.SUSPENDED if phase == Phase.WAIT_PART and lifecycle not in UNDER_WAY \
            else PackML.EXECUTE
    if run_state == RunState.PAUSED:
        return PackML.HOLDING if lifecycle in UNDER_WAY else PackML.HELD
    if run_state == RunState.OPERATOR:
        return PackML.HELD
    if run_state == RunState.STOPPING:
        return PackML.STOPPING
    return PackML.IDLE


@dataclass(frozen=True)
class Shifts:
    """The shifts' start times of day (local, "HH:MM"), e.g. ("06:00", "14:00", "22:00")."""

    starts: tuple[str, ...] = ("06:00", "14:00", "22:00")

    def __post_init__(self) -> None:
        if not self.starts:
            raise InvalidInput("shifts: at least one start time, HH:MM")
        for start in self.starts:
            try:
                datetime.strptime(start, "%H:%M")
            except ValueError:
                raise InvalidInput(f"shifts: {start!r} is not a time of day HH:MM") from None
        if len(set(self.starts)) != len(self.starts):
            raise InvalidInput("shifts: a start time is given twice")

    def start_of(self, wall: float) -> float:
        """When the shift under way at `wall` (epoch s) began (epoch s, local time of day)."""
        now = datetime.fromtimestamp(wall)
        times = sorted(datetime.strptime(s, "%H:%M").time() for s in self.starts)
        candidates = [datetime.combine(now.date() - timedelta(days=back), t)
                      for back in (0, 1) for t in times]
        return max(c for c in candidates if c <= now).timestamp()


@dataclass
class ShiftFigures:
    """One shift's time per PackML state (s, as observed) and its OEE."""

    start: float  # when the shift began (epoch s)
    observed_from: float  # when the twin first saw it (epoch s): the server's start, or start
    state_s: dict[str, float] = field(default_factory=dict)  # label -> s
    planned_s: float = 0.0
    handled: int = 0
    good: int = 0
    failed: int = 0
    ideal_cycle_s: float = 0.0
    availability: float | None = None
    performance: float | None = None
    quality: float | None = None
    oee: float | None = None
    end: float | None = None  # when it ended (epoch s); None while under way


@dataclass(frozen=True)
class LineStatus:
    """The cell as a line machine: its PackML state and unit mode, this shift's figures and
    the last shift's."""

    state: str  # PackML's name of it ("Execute")
    state_current: int  # PackTags StateCurrent (PackML's numbers)
    unit_mode: str  # "Production" (the operating mode auto) or "Manual" (manual)
    unit_mode_current: int  # PackTags UnitModeCurrent: 1 Production, 3 Manual
    shift: ShiftFigures
    previous: ShiftFigures | None


#: the operating mode as PackML's unit mode: name, PackTags number
UNIT_MODES = {"auto": ("Production", 1), "manual": ("Manual", 3)}


class ShiftLedger:
    """The time in each PackML state this shift and the last (thread-safe: the twin's
    publishing thread observes, the API reads)."""

    def __init__(self, shifts: Shifts, ideal_cycle_s: float) -> None:
        if not 0.0 < ideal_cycle_s < 3600.0:
            raise InvalidInput(f"ideal cycle time {ideal_cycle_s} s: (0, 3600)")
        self.shifts = shifts
        self.ideal_cycle_s = ideal_cycle_s
        self._lock = threading.Lock()
        self._state: PackML | None = None
        self._last: float | None = None  # the clock's now() at the last observation
        self._last_wall = 0.0  # and the wall's (epoch s)
        self._current: ShiftFigures | None = None
        self.previous: ShiftFigures | None = None

    def observe(self, state: PackML, now: float, wall: float) -> None:
        """The state at `now` (s, the twin's clock; `wall` the same instant, epoch s): the
        time since the last observation goes to the state seen then, split at a shift's
        start between the two shifts."""
        with self._lock:
            start = self.shifts.start_of(wall)
            current, seen = self._current, self._state
            elapsed = max(0.0, now - self._last) if self._last is not None else 0.0
            if current is not None and start != current.start:
                before = min(elapsed, max(0.0, start - self._last_wall))
                _add(current, seen, before)
                current.end = start
                self.previous, elapsed = current, elapsed - before
                current = self._current = ShiftFigures(start, start)
            elif current is None:
                current = self._current = ShiftFigures(start, wall)
            _add(current, seen, elapsed)
            self._state, self._last, self._last_wall = state, now, wall

    @property
    def state(self) -> PackML | None:
        return self._state

    def status(self, counts_between: Callable[[float, float | None], dict[str, int]],
               mode: str) -> LineStatus:
        """The cell as a line machine now: `counts_between(since, until)` the pieces finished
        in a time span by status (the ledger's), `mode` the operating mode (manual, auto).
        InvalidInput before the first observation."""
        with self._lock:
            state, current = self._state, self._current
        if state is None or current is None:
            raise InvalidInput("the twin has no state yet")
        last = self.previous
        unit, number = UNIT_MODES[mode]
        return LineStatus(state.label, int(state), unit, number,
                          self.figures(counts_between(current.start, None)),
                          self.previous_figures(counts_between(last.start, last.end))
                          if last is not None else None)

    def figures(self, counts: dict[str, int]) -> ShiftFigures:
        """This shift's figures, with `counts` the pieces finished in it by status."""
        with self._lock:
            if self._current is None:
                raise InvalidInput("no shift observed yet")
            current = self._current
            figures = ShiftFigures(current.start, current.observed_from, dict(current.state_s))
        return oee(figures, counts, self.ideal_cycle_s)

    def previous_figures(self, counts: dict[str, int]) -> ShiftFigures | None:
        """The last shift's figures (None before one ended), `counts` its pieces."""
        with self._lock:
            last = self.previous
            if last is None:
                return None
            figures = ShiftFigures(last.start, last.observed_from, dict(last.state_s),
                                   end=last.end)
        return oee(figures, counts, self.ideal_cycle_s)


def _add(figures: ShiftFigures, state: PackML | None, seconds: float) -> None:
    if state is not None and seconds > 0.0:
        figures.state_s[state.label] = figures.state_s.get(state.label, 0.0) + seconds


def oee(figures: ShiftFigures, counts: dict[str, int], ideal_cycle_s: float) -> ShiftFigures:
    """`figures` with its OEE from its state times and `counts` (pieces by status)."""
    planned = sum(figures.state_s.values())
    execute = figures.state_s.get(PackML.EXECUTE.label, 0.0)
    good = counts.get("placed", 0) + counts.get("scrapped", 0)
    failed = counts.get("failed", 0)
    handled = good + failed
    availability = execute / planned if planned > 0 else None
    performance = min(1.0, ideal_cycle_s * handled / execute) if execute > 0 else None
    quality = good / handled if handled else None
    figures.planned_s, figures.good, figures.failed, figures.handled = planned, good, failed, \
        handled
    figures.ideal_cycle_s = ideal_cycle_s
    figures.availability, figures.performance, figures.quality = availability, performance, \
        quality
    if availability is not None and performance is not None and quality is not None:
        figures.oee = availability * performance * quality
    return figures
