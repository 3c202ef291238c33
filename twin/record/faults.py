"""The fault model: the twin's catalogue of what can go wrong, and the latching, counting
manager (which takes other parts' specs too: the cell declares its own faults).

Each fault has a code, a severity, a stop category (IEC 60204-1: 0 = remove power at once,
1 = controlled stop then remove power, 2 = controlled stop, power kept; None = no stop), a
source, a message and the condition that clears it. A fault latches: it stays active after
its condition clears until the operator acknowledges it and resets. A fault raised again
while active is counted (count, last time), not added twice, so a flapping sensor cannot
flood the operator.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Any

from ..errors import InvalidInput


class Severity(IntEnum):
    """ISA-18.2's priorities, lowest first: an ADVISORY (the condition monitor's: an asset
    due for maintenance) is an alarm of its own, recorded and acknowledged, and never
    stops anything nor stands in a reset's way."""

    INFO = 0
    ADVISORY = 1
    WARNING = 2
    ERROR = 3
    CRITICAL = 4


@dataclass(frozen=True)
class FaultSpec:
    """One catalogue entry; `message` is a format string over the raise's details."""

    code: str
    severity: Severity
    stop_category: int | None
    source: str
    message: str
    clears_when: str
    event: bool = False  # an occurrence, not a lasting condition: only a reset clears it


CATALOGUE: dict[str, FaultSpec] = {spec.code: spec for spec in (
    FaultSpec("FEEDBACK_TIMEOUT", Severity.ERROR, 1, "sync",
              "no controller feedback for {age_ms:.0f} ms", "feedback arrives again"),
    FaultSpec("LINK_DOWN", Severity.ERROR, 1, "link", "serial link down: {reason}",
              "the port is open again"),
    FaultSpec("LOOP_SLOW", Severity.WARNING, None, "sync",
              "the control loop runs at {rate_hz:.0f} Hz of {target_hz:.0f}, its start "
              "jitter p99 {jitter_p99_ms:.1f} ms: the machine is too busy for it, and the "
              "twin's state lags the arm", "the rate and the jitter are back within bounds"),
    FaultSpec("LINK_ERRORS", Severity.WARNING, None, "link",
              "{rate:.1f} link errors/s, above {limit:.1f}/s", "the error rate falls below "
              "the limit"),
    FaultSpec("FOLLOWING_ERROR", Severity.ERROR, 1, "monitor",
              "{joint} following error {error:.4f} rad exceeds {limit:.4f} rad",
              "operator reset (the arm holds where it is)", event=True),
    FaultSpec("GOAL_TOLERANCE", Severity.ERROR, 2, "monitor",
              "{joint} missed its goal by {error:.4f} rad (tolerance {limit:.4f} rad) "
              "{late:.2f} s after the goal time", "operator reset", event=True),
    FaultSpec("STANDSTILL", Severity.ERROR, 1, "monitor",
              "{joint} moved {moved:+.4f} rad while holding (window {window:.3f} rad)",
              "operator reset", event=True),
    FaultSpec("FEEDBACK_IMPLAUSIBLE", Severity.ERROR, 1, "link",
              "feedback refused: {why}", "operator reset", event=True),
    FaultSpec("JOINT_LIMIT", Severity.ERROR, 1, "monitor",
              "{joint} at {value:.4f} rad is outside its limits [{lower:.4f}, {upper:.4f}]",
              "the joint is back inside its limits"),
    FaultSpec("COLLISION_PREDICTED", Severity.ERROR, 1, "shadow",
              "{what}: clearance {clearance:.4f} m", "clearance restored"),
    FaultSpec("VACUUM_LOST", Severity.ERROR, 2, "cell",
              "vacuum {vacuum_kpa:.1f} kPa while holding a part", "operator reset", event=True),
    FaultSpec("OVERFORCE", Severity.ERROR, 2, "cell",
              "contact force {force_n:.1f} N above the limit {limit_n:.1f} N",
              "the force falls below the limit"),
    FaultSpec("RECORD_FAILED", Severity.ERROR, None, "store",
              "the twin's record cannot be written: {reason} ({lost} rows lost, {dropped} "
              "dropped)", "the disk takes writes again (free space on the data folder)"),
    FaultSpec("CONTROLLER_RESTARTED", Severity.ERROR, 1, "controller",
              "the controller restarted: the arm's position is lost (the twin held "
              "{q} rad)", "the operator checks the arm's position (re-home it if in doubt) "
              "and resets; the twin then holds where the controller measures", event=True),
    FaultSpec("TWIN_ERROR", Severity.ERROR, 1, "sync",
              "the twin's control cycle failed: {error}", "cycles run again, then reset"),
    FaultSpec("CONTROLLER_FAULT", Severity.ERROR, 1, "controller",
              "the controller reports {fault}", "the controller's fault is reset"),
    FaultSpec("ESTOP", Severity.CRITICAL, 0, "operator", "emergency stop: {origin}",
              "the e-stop is released and the controller reset"),
)}


@dataclass(frozen=True)
class Fault:
    """An active fault as the API shows it (times in s on the twin's clock)."""

    id: int
    code: str
    severity: Severity
    stop_category: int | None
    source: str
    message: str
    clears_when: str
    first_time: float
    last_time: float
    count: int
    acknowledged: bool
    condition_active: bool
    details: dict[str, Any] = field(default_factory=dict)
    acknowledged_by: str = ""  # who acknowledged it first (a token's name), "" if not yet
    acknowledged_time: float | None = None  # when (s, the twin's clock)


class FaultManager:
    """Active faults. Not thread-safe: the control loop owns it; snapshots carry copies."""

    def __init__(self) -> None:
        self._active: dict[str, Fault] = {}
        self._ids = itertools.count(1)

    def raise_fault(self, what: str | FaultSpec, now: float, /,
                    **details: Any) -> tuple[Fault, bool]:
        """Raise (or count again) a fault: a code of the CATALOGUE, or the spec of a fault
        another part of the twin declares (the cell's, twin/cell/faults.py); returns it and
        whether it is new."""
        spec = what if isinstance(what, FaultSpec) else CATALOGUE.get(what)
        if spec is None:
            raise InvalidInput(f"unknown fault code {what!r}")
        code = spec.code
        message = spec.message.format(**details)
        current = self._active.get(code)
        if current is not None:
            fault = replace(current, last_time=now, count=current.count + 1, message=message,
                            condition_active=not spec.event, details=dict(details))
            self._active[code] = fault
            return fault, False
        fault = Fault(next(self._ids), code, spec.severity, spec.stop_category, spec.source,
                      message, spec.clears_when, now, now, 1, False, not spec.event,
                      dict(details))
        self._active[code] = fault
        return fault, True

    def condition_cleared(self, code: str) -> None:
        """The fault's cause is gone (it stays latched until acknowledged and reset)."""
        if code in self._active:
            self._active[code] = replace(self._active[code], condition_active=False)

    def acknowledge(self, fault_id: int, by: str = "", now: float | None = None) -> Fault:
        """The operator `by` has seen the fault at `now` (s, the twin's clock): the first
        acknowledgement is kept; InvalidInput for an unknown id."""
        for code, fault in self._active.items():
            if fault.id == fault_id:
                if not fault.acknowledged:
                    self._active[code] = replace(fault, acknowledged=True, acknowledged_by=by,
                                                 acknowledged_time=now)
                return self._active[code]
        raise InvalidInput(f"no active fault with id {fault_id}")

    def resolve(self, code: str) -> Fault | None:
        """An operator's decision ends the fault (the cell's faults): it goes at once."""
        return self._active.pop(code, None)

    def acknowledge_all(self, by: str = "", now: float | None = None) -> list[Fault]:
        """Acknowledge every fault not acknowledged yet; those it acknowledged."""
        fresh = [f for f in self._active.values() if not f.acknowledged]
        for fault in fresh:
            self.acknowledge(fault.id, by, now)
        return [self._active[f.code] for f in fresh]

    def reset(self) -> tuple[list[Fault], list[Fault]]:
        """Remove every acknowledged fault whose condition has cleared.

        Returns (removed, remaining): a reset leaves unacknowledged or still-present faults.
        """
        removed = [f for f in self._active.values() if f.acknowledged and not f.condition_active]
        for fault in removed:
            del self._active[fault.code]
        return removed, list(self._active.values())

    def active(self) -> tuple[Fault, ...]:
        return tuple(self._active.values())

    def present(self, code: str) -> bool:
        """Active with its condition still present (raising it again adds nothing)."""
        fault = self._active.get(code)
        return fault is not None and fault.condition_active

    def stop_category(self) -> int | None:
        """The most severe stop any active fault asks for (0 is the most severe)."""
        categories = [f.stop_category for f in self._active.values()
                      if f.stop_category is not None]
        return min(categories) if categories else None
