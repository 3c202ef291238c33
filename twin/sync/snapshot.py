"""What the control loop publishes every cycle: the Snapshot (with the motion's status and
the loop's statistics), and the waiting on it that the loop and its process proxy share.
The cell, the server and the process import these, never the loop itself."""

from __future__ import annotations

import math
import sys
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

from ..errors import LinkTimeout
from ..link.protocol import Outputs
from ..link.transport import LinkStats
from ..record.faults import Fault
from ..sim.shadow import Clearance
from .lifecycle import Lifecycle
from .monitor import Outcome
from .settings import SyncSettings
from .station import Belt, PieceReport


@dataclass(frozen=True)
class MotionStatus:
    """The running (or last) motion: elapsed of duration s, worst path error per joint (rad);
    the guard and the peak contact force, N."""

    id: int
    profile: str
    duration: float
    elapsed: float
    outcome: Outcome
    reason: str
    worst_error: tuple[float, ...]
    guard_n: float | None = None  # a guarded move ends ("touched") when the force passes it
    peak_force_n: float = 0.0  # the load cell's highest reading during the motion
    warning: str = ""  # e.g. an unguarded motion that pressed on something


@dataclass(frozen=True)
class LoopStats:
    """cycles run; measured rate (Hz) and start-time jitter (ms) over the last cycles;
    overruns: cycles that started a full period late; cycle_ms: how long the last cycle's
    work took; failed_cycles: cycles that raised (each latches TWIN_ERROR)."""

    cycles: int
    rate_hz: float
    jitter_p50_ms: float
    jitter_p99_ms: float
    jitter_max_ms: float
    overruns: int
    cycle_ms: float = 0.0
    failed_cycles: int = 0


@dataclass(frozen=True)
class ControllerOutputs:
    """The controller's outputs as its last STATE says it drives them (its pins, not what the
    twin asked): the drives powered, the brakes released, the vacuum pump on, and the input
    conveyor's mode as it runs."""

    drives: bool = False
    brakes_released: bool = False
    pump: bool = False
    belt: Belt = Belt.STOP

    @staticmethod
    def of(bits: Outputs) -> ControllerOutputs:
        """From STATE's outputs bits."""
        return ControllerOutputs(bool(bits & Outputs.DRIVES), bool(bits & Outputs.BRAKES_RELEASED),
                                 bool(bits & Outputs.PUMP), Belt(bits.belt.name.lower()))


@dataclass(frozen=True)
class Snapshot:
    """Everything the twin knows at one cycle; immutable, safe to share across threads.

    q / qd: the estimate (rad, rad/s); q_measured: the last feedback; q_command: the last
    setpoint; tool: FK of the estimate (m, base frame); stale with feedback_age (s); part:
    the station's vision report of the piece lying there (None when none is fresh); homed:
    per joint, whether the controller knows its position from its limit switch (until then
    q counts from where the controller woke, and the cell does not run in auto); moving:
    the arm is measured moving (a joint of the estimate faster than the settings'
    start_velocity_tolerance), whatever it was commanded: a stop is never pointless then;
    suction: what the twin commanded, outputs: what the controller drives."""

    seq: int
    time: float
    lifecycle: Lifecycle
    controller: str
    controller_fault: str
    q: tuple[float, ...]
    qd: tuple[float, ...]
    q_measured: tuple[float, ...]
    q_command: tuple[float, ...]
    tool: tuple[float, ...]
    pitch: float
    stale: bool
    feedback_age: float
    latency: float
    motion: MotionStatus | None
    jog_reason: str
    vacuum_kpa: float
    force_n: float
    part_present: bool
    estop_button: bool
    part: PieceReport | None
    suction: bool
    holding: bool
    faults: tuple[Fault, ...]
    clearance: Clearance | None
    loop: LoopStats
    link: LinkStats
    homed: tuple[bool, ...] = (False,) * 4
    moving: bool = False
    outputs: ControllerOutputs = field(default_factory=ControllerOutputs)


class SnapshotSource:
    """Waiting on published snapshots; the loop and its process proxy share it."""

    settings: SyncSettings  # its clock times the snapshots' arrival
    _changed: threading.Condition
    _snapshot: Snapshot | None
    _listeners: list[Callable[[], None]]
    _published_at: float = -math.inf

    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    def snapshot_age(self) -> float:
        """Seconds (the twin's clock, this process) since the last snapshot arrived; inf if
        none."""
        return self.settings.clock.now() - self._published_at

    def on_snapshot(self, callback: Callable[[], None]) -> None:
        """Call `callback` (from the publishing thread; keep it short) on every snapshot."""
        self._listeners.append(callback)

    def _published(self, snapshot: Snapshot) -> None:
        with self._changed:
            self._snapshot = snapshot
            self._published_at = self.settings.clock.now()
            self._changed.notify_all()
        for callback in self._listeners:
            try:
                callback()
            except Exception as exc:  # a listener's failure must not stop the publishing
                print(f"armtwin: a snapshot listener failed: {exc!r}", file=sys.stderr,
                      flush=True)

    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float) -> Snapshot:
        """The first snapshot (from now on) satisfying predicate; LinkTimeout otherwise."""
        with self._changed:
            ok = self.settings.clock.wait_for(
                self._changed, lambda: self._snapshot is not None and predicate(self._snapshot),
                timeout)
            if not ok or self._snapshot is None:
                raise LinkTimeout(f"the twin did not reach the expected state in {timeout} s")
            return self._snapshot

    def wait_motion(self, motion_id: int, timeout: float) -> MotionStatus:
        """The final status of motion `motion_id` (succeeded, aborted, cancelled, ...)."""
        snapshot = self.wait_for(lambda s: s.motion is not None and s.motion.id == motion_id
                                 and s.motion.outcome not in (Outcome.RUNNING, Outcome.BRAKING),
                                 timeout)
        assert snapshot.motion is not None
        return snapshot.motion
