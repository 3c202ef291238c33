"""The control loop: one thread at a fixed rate between the API and the controller.

Each cycle: apply queued commands; take the newest feedback; update the state estimate;
follow the lifecycle and raise or clear faults; sample the active motion, jog or brake and
send the setpoint (a heartbeat when not commanding); set the shadow to the estimate and
check its clearance; publish an immutable Snapshot and hand telemetry to the recorder.

Lifecycle, like ros2_control hardware:

    DISCONNECTED -> CONNECTED (feedback, drives off) -> ENABLED (holding) -> MOVING | JOGGING
    FAULT and ESTOP latch until every fault is acknowledged and reset() clears them; the
    hold point after a reset is the measured position, never a stale trajectory point.

Commands arrive through a queue and answer with a Future; `estop()` skips the queue and
writes the e-stop frame from the caller's thread at once. pybullet objects (the shadow)
belong to the loop's thread; plans are checked in a shadow of the caller's own thread.
"""

from __future__ import annotations

import contextlib
import math
import queue
import statistics
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np

from ..arm.kinematics import tool_pitch, tool_point
from ..arm.model import ArmModel
from ..arm.trajectory import JointTrajectory
from ..errors import ArmtwinError, Conflict, InvalidInput, LinkDown, LinkTimeout
from ..layout import CellLayout, load_layout
from ..link.protocol import (
    SETPOINT_HORIZON_US,
    BeltMode,
    ControllerState,
    Conveyor,
    Enable,
    EStop,
    FaultCode,
    Heartbeat,
    Inputs,
    PieceKind,
    Reset,
    Setpoint,
    Suction,
)
from ..link.transport import LinkStats, SerialLink
from ..record.faults import Fault, FaultManager
from ..record.store import Recorder
from ..sim.shadow import Clearance, Payload, Shadow
from .estimator import Estimator
from .jog import Jog, jog_velocity, make_jog
from .monitor import MotionMonitor, Outcome, Tolerances
from .station import Belt, Marking, PieceReport


class Lifecycle(StrEnum):
    DISCONNECTED = "disconnected"
    CONNECTED = "connected"
    ENABLED = "enabled"
    MOVING = "moving"
    JOGGING = "jogging"
    FAULT = "fault"
    ESTOP = "estop"


COMMANDING = (Lifecycle.ENABLED, Lifecycle.MOVING, Lifecycle.JOGGING, Lifecycle.FAULT)
#: stopping faults whose cause only a motion removes: while they are the only ones left, and
#: acknowledged, the operator may jog the arm free in FAULT (a relief jog)
RELIEVABLE = ("OVERFORCE",)
#: a relief jog runs at this fraction of the jog speeds ...
RELIEF_SPEED = 0.1
#: ... and stops when the contact force rises this far (N) above the least it saw
RELIEF_FORCE_RISE = 5.0
#: an unguarded motion whose contact force rises this far (N) above its start's warns: it
#: pressed on something it was not planned to touch (the lift off a piece starts in contact)
CONTACT_WARNING_RISE_N = 5.0



#: the station's types translated at the loop, the one place the wire's meet the twin's
BELT_ON_THE_WIRE = {Belt.STOP: BeltMode.STOP, Belt.INDEX: BeltMode.INDEX,
                    Belt.FLUSH: BeltMode.FLUSH}
MARKING_OFF_THE_WIRE = {PieceKind.UNKNOWN: Marking.UNKNOWN, PieceKind.BLANK: Marking.BLANK,
                        PieceKind.SCRAP: Marking.SCRAP}

class Braking(StrEnum):
    """Why the arm is braking to a stop (NONE: it is not): a motion that ended otherwise
    than succeeding, a fault, or a jog let go."""

    NONE = ""
    ABORTED = "aborted"
    TOUCHED = "touched"
    PREEMPTED = "preempted"
    CANCELLED = "cancelled"
    FAULT = "fault"
    JOG = "jog"

@dataclass(frozen=True)
class SyncSettings:
    """rate_hz: the loop rate; stale_after: feedback older than this (s) is stale;
    stale_cycles: that many stale cycles raise FEEDBACK_TIMEOUT; link_error_rate: errors/s
    that raise LINK_ERRORS; start_tolerance: how far (rad) a plan may start from the hold
    point; start_velocity_tolerance: the arm's speed (rad/s) under which it counts as at
    rest for a new plan and for a reset; vacuum thresholds (kPa) for "holding a part";
    command_timeout: how long enable and reset may take (s); force_limit_n: the load cell's
    limit (N) while commanding (OVERFORCE); jitter_window: cycles in the loop statistics;
    clock: s, monotonic."""

    rate_hz: float = 100.0
    stale_after: float = 0.05
    stale_cycles: int = 10
    link_error_rate: float = 5.0
    tolerances: Tolerances = field(default_factory=Tolerances)
    start_tolerance: float = 0.05
    start_velocity_tolerance: float = 0.2  # a holding stepper hunts at up to ~0.06
    vacuum_held_kpa: float = -40.0
    vacuum_released_kpa: float = -30.0
    force_limit_n: float = 20.0
    command_timeout: float = 2.0
    jitter_window: int = 1000  # cycles the loop statistics cover
    clock: Callable[[], float] = time.monotonic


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
class Snapshot:
    """Everything the twin knows at one cycle; immutable, safe to share across threads.

    q / qd: the estimate (rad, rad/s); q_measured: the last feedback; q_command: the last
    setpoint; tool: FK of the estimate (m, base frame); stale with feedback_age (s); part:
    the station's vision report of the piece lying there (None when none is fresh)."""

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


class SnapshotSource:
    """Waiting on published snapshots; the loop and its process proxy share it."""

    _changed: threading.Condition
    _snapshot: Snapshot | None
    _listeners: list[Callable[[], None]]
    _published_at: float = -math.inf

    def snapshot(self) -> Snapshot | None:
        return self._snapshot

    def snapshot_age(self) -> float:
        """Seconds (monotonic, this process) since the last snapshot arrived; inf if none."""
        return time.monotonic() - self._published_at

    def on_snapshot(self, callback: Callable[[], None]) -> None:
        """Call `callback` (from the publishing thread; keep it short) on every snapshot."""
        self._listeners.append(callback)

    def _published(self, snapshot: Snapshot) -> None:
        with self._changed:
            self._snapshot = snapshot
            self._published_at = time.monotonic()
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
            ok = self._changed.wait_for(
                lambda: self._snapshot is not None and predicate(self._snapshot), timeout)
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


class SyncLoop(SnapshotSource):
    """Owns the link's command stream, the estimate, the motions and the faults."""

    def __init__(self, model: ArmModel, link: SerialLink, settings: SyncSettings | None = None,
                 recorder: Recorder | None = None, layout: CellLayout | None = None) -> None:
        self.model = model
        self.link = link
        self.settings = settings or SyncSettings()
        if not 1.0 <= self.settings.rate_hz <= 1000.0:
            raise InvalidInput(f"rate_hz must be in [1, 1000], got {self.settings.rate_hz}")
        self.recorder = recorder
        self.layout = layout or load_layout()
        self.faults = FaultManager()
        self.estimator = Estimator()
        self._commands: queue.Queue[tuple[str, tuple[Any, ...], Future[Any]]] = queue.Queue()
        self._estop = threading.Event()
        self._changed = threading.Condition()
        self._thread: threading.Thread | None = None
        self._running = False
        self._shadow: Shadow | None = None
        self.lifecycle = Lifecycle.DISCONNECTED
        self._hold = np.zeros(4)
        self._q_cmd = np.zeros(4)
        self._qd_cmd = np.zeros(4)
        self._motion: tuple[int, JointTrajectory, MotionMonitor, float] | None = None  # elapsed s
        self._queued: tuple[int, JointTrajectory, float | None, Future[Any]] | None = None
        self._guard: float | None = None
        self._peak_force = 0.0
        self._start_force = 0.0  # N, the load cell when the running motion started
        self._warning = ""
        self._braking = Braking.NONE
        self._last_motion: MotionStatus | None = None
        self._motion_ids = 0
        self._jog: Jog | None = None
        self._jog_reason = ""
        self._relief_force: float | None = None  # N, the least since this relief jog began
        self._harder: tuple[str, np.ndarray] | None = None  # a relief jog's way that pressed
        self._pending: list[tuple[Callable[[], bool], Future[Any], float, str]] = []
        self._stale_cycles = 0
        self._holding = False
        self._suction = False
        self._errors: deque[tuple[float, int]] = deque(maxlen=200)
        self._starts: deque[float] = deque(maxlen=self.settings.jitter_window)
        self._jitter: deque[float] = deque(maxlen=self.settings.jitter_window)
        self._overruns = 0
        self._cycles = 0
        self._snapshot: Snapshot | None = None
        self._listeners = []
        self._estimate_q: np.ndarray | None = None
        self._estimate_qd: np.ndarray | None = None
        self._stats: LoopStats | None = None
        self._resetting = False  # a reset is under way: latched conditions may clear
        self._last_cycle = 0.0
        self._stats_time = 0.0
        self._estop_origin = "operator"
        self._failed_cycles = 0
        self._cycle_ms = 0.0
        self._restarts_seen = 0

    # -- thread --------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            self._running = True
            self._thread = threading.Thread(target=self._run, name="sync-loop", daemon=True)
            self._thread.start()

    def stop(self) -> None:
        self._running = False
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def _run(self) -> None:
        self._shadow = Shadow(self.model, self.layout, margin=0.0)
        period = 1.0 / self.settings.rate_hz
        clock = self.settings.clock
        deadline = clock()
        try:
            while self._running:
                start = clock()
                self._jitter.append(max(0.0, start - deadline))
                if start - deadline > period:
                    self._overruns += 1
                    deadline = start
                self._starts.append(start)
                try:
                    self.cycle(start)
                    self.faults.condition_cleared("TWIN_ERROR")
                except Exception as exc:  # one bad cycle must never end the loop
                    self._cycle_failed(start, exc)
                self._cycle_ms = (clock() - start) * 1e3
                deadline += period
                delay = deadline - clock()
                if delay > 0:
                    self._estop.wait(delay)  # an e-stop wakes the loop at once
        finally:
            self._shadow.close()

    # -- the API (any thread) ------------------------------------------------------------------

    def _submit(self, name: str, *args: Any) -> Future[Any]:
        future: Future[Any] = Future()
        self._commands.put((name, args, future))
        return future

    def enable(self) -> Future[Any]:
        """Enable the drives; resolves once the controller reports ENABLED."""
        return self._submit("enable")

    def disable(self) -> Future[Any]:
        return self._submit("disable")

    def execute(self, trajectory: JointTrajectory, check_dt: float = 0.01,
                guard_n: float | None = None, payload: Payload | None = None) -> Future[Any]:
        """Check the plan in a shadow of the caller's thread (TrajectoryRefused names the
        sample), then queue it; resolves with its motion id once accepted. A running motion is
        preempted: it brakes to a stop and the new one starts from there. With `guard_n` (N)
        it is a guarded move: it ends, outcome "touched", braking at once, in the first cycle
        the load cell reads at least that force. `payload`: the piece the cup holds, checked
        against the cell too."""
        check_plan(self.model, self.layout, trajectory, check_dt, payload)
        return self.submit(trajectory, guard_n)

    def submit(self, trajectory: JointTrajectory, guard_n: float | None = None) -> Future[Any]:
        """Queue a plan that `check_plan` has passed (execute() without the check)."""
        if guard_n is not None and not 0.0 < guard_n < self.settings.force_limit_n:
            raise InvalidInput(f"guard_n must be in (0, {self.settings.force_limit_n}) N, "
                               f"got {guard_n}")
        return self._submit("execute", trajectory, guard_n)

    def conveyor(self, mode: Belt | str) -> Future[Any]:
        """Set the input conveyor: stop (always allowed), index or flush."""
        try:
            belt = Belt(mode)
        except ValueError:
            raise InvalidInput(f"conveyor mode must be stop, index or flush, got {mode!r}") \
                from None
        return self._submit("conveyor", BELT_ON_THE_WIRE[belt])

    def stop_motion(self) -> Future[Any]:
        """Cancel the motion or jog: decelerate to a stop and hold. Always allowed."""
        return self._submit("stop")

    def jog(self, mode: str, velocity: list[float] | tuple[float, ...],
            pitch_rate: float = 0.0) -> Future[Any]:
        """Start or renew a jog (deadman: it expires 0.2 s after the last renewal)."""
        return self._submit("jog", make_jog(self.model, mode, velocity, pitch_rate,
                                            self.settings.clock()))

    def suction(self, on: bool) -> Future[Any]:
        return self._submit("suction", bool(on))

    def acknowledge(self, fault_id: int | None = None) -> Future[Any]:
        """Acknowledge one fault (or all with None)."""
        return self._submit("ack", fault_id)

    def raise_fault(self, code: str, details: dict[str, Any]) -> Future[Any]:
        """Raise a fault another part of the twin detected (the cell's); resolves with it."""
        return self._submit("raise", code, dict(details))

    def resolve_fault(self, code: str, how: str) -> Future[Any]:
        """End a cell fault by the operator's decision `how`; resolves with whether it was
        active."""
        return self._submit("resolve", code, how)

    def reset(self) -> Future[Any]:
        """Reset latched faults (all must be acknowledged and their causes gone); resets the
        controller too. Resolves once the twin is out of FAULT / ESTOP."""
        return self._submit("reset")

    def estop(self, origin: str = "operator") -> None:
        """Emergency stop: the frame is written now, from this thread; the loop latches."""
        # if the link is down the controller's own watchdog stops it; the twin still latches
        with contextlib.suppress(LinkDown):
            self.link.send(EStop())
        self._estop_origin = origin
        self._estop.set()

    # -- one cycle (the loop's thread) ---------------------------------------------------------

    def _cycle_failed(self, now: float, exc: Exception) -> None:
        """A cycle raised: latch TWIN_ERROR naming the cause, hold the arm where it was
        commanded, and publish what is known, so the API sees the fault at once."""
        self._failed_cycles += 1
        if self._failed_cycles == 1 or self._failed_cycles % 1000 == 0:
            print(f"armtwin control loop: cycle failed ({self._failed_cycles} so far):\n"
                  + "".join(traceback.format_exception(exc)), file=sys.stderr, flush=True)
        with contextlib.suppress(Exception):
            self._raise("TWIN_ERROR", now, error=f"{type(exc).__name__}: {exc}"[:300])
        if not np.all(np.isfinite(self._q_cmd)) and np.all(np.isfinite(self._hold)):
            self._q_cmd = self._hold.copy()
        self._qd_cmd = np.zeros(4)
        latest = None
        with contextlib.suppress(Exception):
            latest = self.link.latest()
            if latest is not None and latest[0].state == ControllerState.ENABLED and \
                    np.all(np.isfinite(self._q_cmd)):
                self.link.send(Setpoint(int(now * 1e6) & 0xFFFFFFFF,
                                        tuple(float(v) for v in self._q_cmd), (0.0,) * 4))
            else:
                self.link.send(Heartbeat(int(now * 1e6) & 0xFFFFFFFF))
        with contextlib.suppress(Exception):
            self._resolve_pending(now)
        self._last_cycle = now
        previous = self._snapshot
        if previous is not None:
            self._cycles += 1
            self._published(replace(
                previous, seq=self._cycles, time=now, lifecycle=self.lifecycle,
                faults=self.faults.active(), feedback_age=now - (latest[1] if latest else -1.0),
                loop=replace(previous.loop, cycles=self._cycles,
                             failed_cycles=self._failed_cycles)))

    def cycle(self, now: float) -> Snapshot:
        """Run one cycle at time `now` (s)."""
        if self._shadow is None:  # driven without the thread (tests): own the shadow here
            self._shadow = Shadow(self.model, self.layout, margin=0.0)
        dt = 1.0 / self.settings.rate_hz
        self._apply_commands(now)
        if self._estop.is_set():
            self._estop.clear()
            self._raise("ESTOP", now, origin=self._estop_origin)
        latest = self.link.latest()
        state, received = latest if latest else (None, -1.0)
        measurement = None
        if state is not None:
            measurement = (np.array(state.position), np.array(state.velocity),
                           state.device_time_us, received)
        estimate = self.estimator.update(now, self._qd_cmd, measurement)
        force = state.force_n if state is not None else 0.0
        self._estimate_q = estimate.q if estimate is not None else None
        self._estimate_qd = estimate.qd if estimate is not None else None
        age = now - received if state is not None else float("inf")
        stale = age > self.settings.stale_after
        link_stats = self.link.stats()
        self._watch(now, state, stale, age, estimate, link_stats)
        self._command(now, dt, estimate, force)
        self._send(now, state)
        clearance = None
        if estimate is not None:
            self._shadow.set_joints(estimate.q)
            clearance = self._shadow.clearance()
            touching = clearance.cell_m < 0.0 or clearance.self_m < 0.0
            if touching and self.lifecycle in (Lifecycle.MOVING, Lifecycle.JOGGING):
                what = (f"{clearance.cell_link} touches the cell" if clearance.cell_m < 0
                        else f"{clearance.self_pair[0]} touches {clearance.self_pair[1]}")
                self._raise("COLLISION_PREDICTED", now, what=what,
                            clearance=min(clearance.cell_m, clearance.self_m))
            elif not touching:
                self.faults.condition_cleared("COLLISION_PREDICTED")
        self._resolve_pending(now)
        self._last_cycle = now
        snapshot = self._publish(now, state, stale, age, estimate, clearance, link_stats)
        if self.recorder is not None and estimate is not None:
            self.recorder.telemetry(now, {
                "lifecycle": snapshot.lifecycle.value, "q": snapshot.q, "qd": snapshot.qd,
                "q_command": snapshot.q_command, "tool": snapshot.tool,
                "vacuum_kpa": snapshot.vacuum_kpa, "force_n": snapshot.force_n,
                "stale": stale})
        return snapshot

    def _event(self, kind: str, message: str, **data: Any) -> None:
        if self.recorder is not None:
            self.recorder.event(kind, "sync", message, **data)

    def _set_lifecycle(self, lifecycle: Lifecycle, now: float, why: str) -> None:
        if lifecycle != self.lifecycle:
            self._event("lifecycle", f"{self.lifecycle.value} -> {lifecycle.value}: {why}",
                        previous=self.lifecycle.value, current=lifecycle.value)
            self.lifecycle = lifecycle

    def _raise(self, code: str, now: float, **details: Any) -> None:
        """Raise a fault on its rising edge (a condition that persists is one occurrence)."""
        if self.faults.present(code):
            return
        fault, new = self.faults.raise_fault(code, now, **details)
        if self.recorder is not None:
            self.recorder.fault(fault.id, code, "raised" if new else "repeated",
                                fault.severity.name, fault.count, fault.message, **details)
        if fault.stop_category is None or self.lifecycle == Lifecycle.ESTOP:
            return
        if code == "ESTOP":
            self._end_motion(Outcome.ABORTED, fault.message)
            self._jog = None
            self._qd_cmd = np.zeros(4)
            self._set_lifecycle(Lifecycle.ESTOP, now, fault.message)
        elif self.lifecycle == Lifecycle.FAULT and self._jog is not None:
            self._jog = None  # a relief jog ends on any new stopping fault
            self._braking = Braking.FAULT
        elif self.lifecycle != Lifecycle.FAULT:
            if self.lifecycle in COMMANDING:
                self._end_motion(Outcome.ABORTED, fault.message)
                self._jog = None
                self._braking = Braking.FAULT
                if self._estimate_q is not None:  # brake from where the arm is, not the plan
                    self._q_cmd = self._estimate_q.copy()
            self._set_lifecycle(Lifecycle.FAULT, now, fault.message)

    def _watch(self, now: float, state: Any, stale: bool, age: float, estimate: Any,
               stats: LinkStats) -> None:
        """Faults from the link, the controller, the estimate and the vacuum."""
        self._stale_cycles = self._stale_cycles + 1 if stale else 0
        connected = self.link.connected
        if not connected and self.lifecycle != Lifecycle.DISCONNECTED:
            self._raise("LINK_DOWN", now, reason=stats.last_error or "closed")
        elif connected:
            self.faults.condition_cleared("LINK_DOWN")
        if self._stale_cycles >= self.settings.stale_cycles and \
                self.lifecycle in (Lifecycle.ENABLED, Lifecycle.MOVING, Lifecycle.JOGGING):
            # with the drives off a gap only makes the state stale; while commanding, it
            # is a fault and the arm holds
            self._raise("FEEDBACK_TIMEOUT", now, age_ms=min(age, 1e6) * 1e3)
        if not stale:
            self.faults.condition_cleared("FEEDBACK_TIMEOUT")
        recorder = self.recorder
        if recorder is not None and recorder.failure:
            self._raise("RECORD_FAILED", now, reason=recorder.failure, lost=recorder.lost,
                        dropped=recorder.dropped)
        elif recorder is not None:
            self.faults.condition_cleared("RECORD_FAILED")
        if stats.controller_restarts > self._restarts_seen:
            self._restarts_seen = stats.controller_restarts
            self._raise("CONTROLLER_RESTARTED", now, q=[round(v, 4) for v in self._hold])
        self._errors.append((now, stats.crc_errors + stats.malformed + stats.dropped
                             + stats.protocol_errors + stats.replayed))
        t0, e0 = self._errors[0]
        if now - t0 >= 1.0:
            rate = (self._errors[-1][1] - e0) / (now - t0)
            if rate > self.settings.link_error_rate:
                self._raise("LINK_ERRORS", now, rate=rate, limit=self.settings.link_error_rate)
            else:
                self.faults.condition_cleared("LINK_ERRORS")
        if state is None or stale or estimate is None:
            return
        controller = state.state
        if self.lifecycle == Lifecycle.DISCONNECTED:
            self._hold = estimate.q.copy()
            self._q_cmd = self._hold.copy()
            self._set_lifecycle(Lifecycle.CONNECTED, now, "feedback received")
        if self.lifecycle == Lifecycle.CONNECTED and controller == ControllerState.ENABLED:
            self._hold = estimate.q.copy()
            self._q_cmd = self._hold.copy()
            self._set_lifecycle(Lifecycle.ENABLED, now, "drives enabled")
        if controller == ControllerState.ESTOP:
            origin = ("the e-stop button" if state.fault == FaultCode.ESTOP_BUTTON
                      else "the controller")
            self._raise("ESTOP", now, origin=origin)
        elif self._resetting and not state.inputs & Inputs.ESTOP_BUTTON:
            # only once the operator resets: the controller's ESTOP shows a frame or two
            # after an e-stop from here, and must count as the same occurrence
            self.faults.condition_cleared("ESTOP")
        if controller == ControllerState.FAULT:
            self._raise("CONTROLLER_FAULT", now, fault=state.fault.name)
        elif self.lifecycle in (Lifecycle.ENABLED, Lifecycle.MOVING, Lifecycle.JOGGING) and \
                controller != ControllerState.ENABLED:
            self._raise("CONTROLLER_FAULT", now, fault=f"drives {controller.name}")
        elif controller in (ControllerState.IDLE, ControllerState.ENABLED):
            self.faults.condition_cleared("CONTROLLER_FAULT")
        lo, hi = self.model.limits.lower - 0.01, self.model.limits.upper + 0.01
        outside = (estimate.q < lo) | (estimate.q > hi)
        if outside.any():
            j = int(np.argmax(outside))
            self._raise("JOINT_LIMIT", now, joint=self.model.joint_names[j],
                        value=float(estimate.q[j]), lower=float(lo[j]), upper=float(hi[j]))
        else:
            self.faults.condition_cleared("JOINT_LIMIT")
        s = self.settings
        if state.force_n > s.force_limit_n and self.lifecycle in COMMANDING:
            self._raise("OVERFORCE", now, force_n=state.force_n, limit_n=s.force_limit_n)
        elif state.force_n < s.force_limit_n:
            self.faults.condition_cleared("OVERFORCE")
        if self._suction and state.vacuum_kpa < s.vacuum_held_kpa:
            self._holding = True
        elif self._holding and state.vacuum_kpa > s.vacuum_released_kpa:
            self._holding = False
            if self._suction:
                self._raise("VACUUM_LOST", now, vacuum_kpa=state.vacuum_kpa)

    def _command(self, now: float, dt: float, estimate: Any, force: float) -> None:
        """The setpoint for this cycle: motion, jog, braking or hold."""
        limits = self.model.limits
        if self._motion is not None:
            self._peak_force = max(self._peak_force, force)
            if self._guard is None and not self._warning and \
                    force > self._start_force + CONTACT_WARNING_RISE_N:
                self._warning = (f"pressed on something: contact force {force:.1f} N during an "
                                 f"unguarded motion (from {self._start_force:.1f} N)")
                self._event("contact", f"motion {self._motion[0]}: {self._warning}",
                            motion=self._motion[0], force_n=force)
            if self._guard is not None and force >= self._guard:
                self._end_motion(Outcome.TOUCHED, f"contact force {force:.2f} N >= {self._guard} N")
                return self._command(now, dt, estimate, force)  # brake from here
            motion_id, plan, monitor, elapsed = self._motion
            # the plan's clock runs with real time through a late cycle (machine busy) as far
            # as the controller carries the last setpoint on; a longer stall slows the
            # motion instead of jumping ahead
            elapsed += min(max(now - self._last_cycle, 0.0), SETPOINT_HORIZON_US * 1e-6)
            self._motion = (motion_id, plan, monitor, elapsed)
            q, qd, _ = plan.evaluate(np.array([min(elapsed, plan.duration)]))
            # past its end a plan holds its goal at rest (the constant timing ends at speed)
            self._q_cmd, self._qd_cmd = q[0], qd[0] if elapsed < plan.duration else np.zeros(4)
            if estimate is not None:
                verdict = monitor.check(elapsed, estimate.q, estimate.qd)
                if verdict.status == Outcome.SUCCEEDED:
                    self._hold = plan.evaluate(np.array([plan.duration]))[0][0]
                    self._q_cmd, self._qd_cmd = self._hold.copy(), np.zeros(4)
                    self._end_motion(Outcome.SUCCEEDED, "")
                    self._set_lifecycle(Lifecycle.ENABLED, now, f"motion {motion_id} done")
                elif verdict.status == Outcome.ABORTED:
                    self._raise(verdict.fault, now, **verdict.details)
            return
        if self._jog is not None or self._braking:
            target = np.zeros(4)
            if self._jog is not None:
                target, self._jog_reason = jog_velocity(self.model, self._jog, self._q_cmd, now)
                if self.lifecycle == Lifecycle.FAULT and self._relief_force is not None:
                    target *= RELIEF_SPEED  # freeing the arm: slowly, never pressing harder
                    self._relief_force = min(self._relief_force, force)
                    if force > self._relief_force + RELIEF_FORCE_RISE:
                        self._jog_reason = (f"stopped: the contact force rose to {force:.1f} N"
                                            f" (from {self._relief_force:.1f} N)")
                        self._event("jog", self._jog_reason, force_n=force)
                        self._harder = (self._jog.mode, _direction(self._jog))
                        self._jog, target = None, np.zeros(4)
                        self._braking = self._braking or Braking.JOG
                if self._jog_reason == "deadman expired":
                    self._jog = None
                    self._braking = self._braking or Braking.JOG
            step = limits.acceleration * dt
            self._qd_cmd = self._qd_cmd + np.clip(target - self._qd_cmd, -step, step)
            self._q_cmd = np.clip(self._q_cmd + self._qd_cmd * dt, limits.lower, limits.upper)
            if self._jog is None and not np.any(self._qd_cmd):
                self._hold = self._q_cmd.copy()
                self._finish_braking(now)
            return
        if self.lifecycle in (Lifecycle.ESTOP, Lifecycle.CONNECTED, Lifecycle.DISCONNECTED) \
                and estimate is not None:
            self._hold = estimate.q.copy()  # drives off: the arm is where it is measured
        self._q_cmd, self._qd_cmd = self._hold.copy(), np.zeros(4)

    def _finish_braking(self, now: float) -> None:
        outcome, self._braking = self._braking, Braking.NONE
        if self.lifecycle in (Lifecycle.JOGGING, Lifecycle.MOVING):
            self._set_lifecycle(Lifecycle.ENABLED, now, f"stopped ({outcome})")
        if self._queued is not None and self.lifecycle == Lifecycle.ENABLED:
            motion_id, plan, guard, future = self._queued
            self._queued = None
            try:
                self._start_motion(motion_id, plan, now, guard)
                future.set_result(motion_id)
            except ArmtwinError as exc:
                future.set_exception(exc)

    def _end_motion(self, outcome: Outcome, reason: str) -> None:
        if self._motion is None:
            return
        motion_id, plan, monitor, elapsed = self._motion
        self._motion = None
        self._last_motion = MotionStatus(motion_id, plan.profile, plan.duration,
                                         min(elapsed, plan.duration), outcome, reason,
                                         tuple(float(v) for v in monitor.worst), self._guard,
                                         self._peak_force, self._warning)
        if outcome != Outcome.SUCCEEDED:
            self._braking = Braking(outcome.value)
        if self.recorder is not None:
            self.recorder.motion(motion_id, plan.profile, plan.duration, outcome, reason, {
                "start": plan.evaluate(np.array([0.0]))[0][0].tolist(),
                "goal": plan.evaluate(np.array([plan.duration]))[0][0].tolist(),
                "worst_error": monitor.worst.tolist(), "guard_n": self._guard,
                "peak_force_n": self._peak_force, "warning": self._warning})

    def _start_motion(self, motion_id: int, plan: JointTrajectory, now: float,
                      guard_n: float | None = None) -> None:
        start = plan.evaluate(np.array([0.0]))[0][0]
        gap = float(np.max(np.abs(start - self._hold)))
        if gap > self.settings.start_tolerance:
            raise Conflict(f"the plan starts {gap:.4f} rad from the arm's position "
                           f"(tolerance {self.settings.start_tolerance} rad): plan from the "
                           f"current state", state=self.lifecycle.value)
        moving = self._moving_joint()  # a plan starts from rest: a moving arm fails its
        if moving is not None:  # first cycles
            j, speed = moving
            raise Conflict(f"the arm is still moving ({self.model.joint_names[j]} at "
                           f"{speed:.3f} rad/s): start when it has stopped",
                           state=self.lifecycle.value)
        monitor = MotionMonitor(plan, self.settings.tolerances, self.model.joint_names)
        self._motion = (motion_id, plan, monitor, 0.0)
        self._guard, self._peak_force, self._warning = guard_n, 0.0, ""
        latest = self.link.latest()
        self._start_force = latest[0].force_n if latest is not None else 0.0
        self._set_lifecycle(Lifecycle.MOVING, now, f"motion {motion_id} ({plan.profile}, "
                                                   f"{plan.duration:.3f} s)")

    def _send(self, now: float, state: Any) -> None:
        try:
            if state is not None and state.state == ControllerState.ENABLED and \
                    self.lifecycle in COMMANDING:
                self.link.send(Setpoint(int(now * 1e6) & 0xFFFFFFFF,
                                        tuple(float(v) for v in self._q_cmd),
                                        tuple(float(v) for v in self._qd_cmd)))
            elif self.link.connected:
                self.link.send(Heartbeat(int(now * 1e6) & 0xFFFFFFFF))
        except LinkDown:
            pass  # seen by _watch as LINK_DOWN on the next cycle

    # -- commands (the loop's thread) ----------------------------------------------------------

    def _apply_commands(self, now: float) -> None:
        while True:
            try:
                name, args, future = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                result = self._apply(name, args, future, now)
                if result is not _PENDING:
                    future.set_result(result)
            except ArmtwinError as exc:
                future.set_exception(exc)
            # (commands are recorded once, by whoever gave them: the API under the caller's
            # name, the cell as "cell"; the loop records what they caused)

    def _wait(self, predicate: Callable[[], bool], future: Future[Any], now: float,
              what: str) -> object:
        self._pending.append((predicate, future, now + self.settings.command_timeout, what))
        return _PENDING

    def _resolve_pending(self, now: float) -> None:
        for item in list(self._pending):
            predicate, future, deadline, what = item
            if predicate():
                future.set_result(self.lifecycle.value)
                self._pending.remove(item)
            elif now > deadline:
                remaining = "; ".join(f.message for f in self.faults.active())
                if remaining:  # the twin's state, not the link, holds it up
                    error: ArmtwinError = Conflict(f"{what} did not complete: {remaining}",
                                                   state=self.lifecycle.value)
                else:
                    error = LinkTimeout(f"{what} did not complete in "
                                        f"{self.settings.command_timeout} s")
                future.set_exception(error)
                self._pending.remove(item)

    def _apply(self, name: str, args: tuple[Any, ...], future: Future[Any],
               now: float) -> object:
        life = self.lifecycle
        if name == "stop":
            if self._motion is not None:
                self._end_motion(Outcome.CANCELLED, "stopped by the operator")
            elif self._jog is not None:
                self._jog = None
                self._braking = Braking.JOG
            return life.value
        if name == "ack":
            (fault_id,) = args
            if fault_id is None:
                self.faults.acknowledge_all()
                acked = list(self.faults.active())
            else:
                acked = [self.faults.acknowledge(int(fault_id))]
            for fault in acked:
                if self.recorder is not None:
                    self.recorder.fault(fault.id, fault.code, "acknowledged",
                                        fault.severity.name, fault.count, fault.message)
            return [f.id for f in acked]
        if name == "reset":
            unacknowledged = [f.code for f in self.faults.active() if not f.acknowledged]
            if unacknowledged:
                raise Conflict(f"acknowledge first: {', '.join(unacknowledged)}",
                               state=life.value)
            latest = self.link.latest()
            if latest and latest[0].state in (ControllerState.FAULT, ControllerState.ESTOP):
                self.link.send(Reset())
            self._resetting = True
            return self._wait(lambda: self._try_reset(), future, now, "reset")
        if name == "raise":
            code, details = args
            self._raise(code, now, **details)
            return next(f for f in self.faults.active() if f.code == code)
        if name == "resolve":
            code, how = args
            ended = self.faults.resolve(code)
            if ended is not None and self.recorder is not None:
                self.recorder.fault(ended.id, code, f"resolved: {how}", ended.severity.name,
                                    ended.count, ended.message)
            return ended is not None
        if name == "conveyor" and args[0] == BeltMode.STOP:
            self.link.send(Conveyor(BeltMode.STOP))
            return BeltMode.STOP.name.lower()
        if name == "jog" and life == Lifecycle.FAULT:
            return self._relief_jog(args[0])
        if life in (Lifecycle.FAULT, Lifecycle.ESTOP):
            raise Conflict(f"{life.value} is latched: acknowledge and reset first",
                           state=life.value)
        if name == "conveyor":
            self.link.send(Conveyor(args[0]))
            return args[0].name.lower()
        if name == "suction":
            (on,) = args
            self.link.send(Suction(on))
            self._suction = on
            if not on:
                self._holding = False
            return on
        if name == "enable":
            if life == Lifecycle.DISCONNECTED:
                raise Conflict("no feedback from the controller", state=life.value)
            if life != Lifecycle.CONNECTED:
                return life.value
            sent = [False]

            def enabled() -> bool:  # a booting controller is asked once it is IDLE
                latest = self.link.latest()
                if not sent[0] and latest and latest[0].state == ControllerState.IDLE:
                    self.link.send(Enable(True))
                    sent[0] = True
                return self.lifecycle == Lifecycle.ENABLED

            return self._wait(enabled, future, now, "enable")
        if name == "disable":
            if life in (Lifecycle.MOVING, Lifecycle.JOGGING):
                raise Conflict("stop the motion first", state=life.value)
            self.link.send(Enable(False))
            self._set_lifecycle(Lifecycle.CONNECTED, now, "disabled")
            return Lifecycle.CONNECTED.value
        if name == "execute":
            plan, guard = args
            if life not in (Lifecycle.ENABLED, Lifecycle.MOVING):
                raise Conflict(f"cannot execute while {life.value}", state=life.value)
            self._motion_ids += 1
            if self._motion is not None or self._braking:
                # preempt (or wait for a braking arm): brake, then start from the stop
                self._end_motion(Outcome.PREEMPTED, f"preempted by motion {self._motion_ids}")
                self._queued = (self._motion_ids, plan, guard, future)
                return _PENDING
            self._start_motion(self._motion_ids, plan, now, guard)
            return self._motion_ids
        if name == "jog":
            (jog,) = args
            if life not in (Lifecycle.ENABLED, Lifecycle.JOGGING):
                raise Conflict(f"cannot jog while {life.value}", state=life.value)
            self._jog = jog
            self._set_lifecycle(Lifecycle.JOGGING, now, f"{jog.mode} jog")
            return life.value
        raise InvalidInput(f"unknown command {name!r}")

    def _check_controller_enabled(self) -> bool:
        latest = self.link.latest()
        return bool(latest and latest[0].state == ControllerState.ENABLED)

    def _moving_joint(self) -> tuple[int, float] | None:
        """The fastest joint and its velocity (rad/s) if the estimate says the arm is not at
        rest (start_velocity_tolerance), else None."""
        if self._estimate_qd is None:
            return None
        j = int(np.argmax(np.abs(self._estimate_qd)))
        qd = float(self._estimate_qd[j])
        return (j, qd) if abs(qd) > self.settings.start_velocity_tolerance else None

    def _relief_jog(self, jog: Jog) -> str:
        """Start or renew a jog in FAULT that frees the arm from what it presses on: allowed
        while every stopping fault is acknowledged and the only causes left are RELIEVABLE
        (the arm pressing on something), with the drives on and the fault's brake done. It
        runs at RELIEF_SPEED and stops if the force rises RELIEF_FORCE_RISE N above the least
        it saw; a jog that way (within 60 degrees) is refused after that, so renewals cannot
        press on in steps."""
        stopping = [f for f in self.faults.active() if f.stop_category is not None]
        unacknowledged = [f.code for f in stopping if not f.acknowledged]
        others = [f.code for f in stopping if f.condition_active and f.code not in RELIEVABLE]
        # (a relief jog under way is renewed until released, though its cause has cleared)
        pressing = any(f.condition_active for f in stopping) or self._jog is not None
        why = (f"acknowledge {', '.join(unacknowledged)} first" if unacknowledged else
               f"{', '.join(others)} must clear first" if others else
               "" if pressing else "nothing to relieve: reset")
        if why:
            raise Conflict(f"cannot jog while fault: {why} (a jog in fault only frees an arm "
                           f"pressing on something)", state=Lifecycle.FAULT.value)
        latest = self.link.latest()
        if latest is None or latest[0].state != ControllerState.ENABLED or \
                (self._braking and self._jog is None):
            raise Conflict("cannot jog while fault: the drives are off or the arm is still "
                           "braking", state=Lifecycle.FAULT.value)
        if self._harder is not None and self._harder[0] == jog.mode and \
                float(_direction(jog) @ self._harder[1]) > 0.5:
            raise Conflict("cannot jog while fault: that way pressed harder; jog the arm "
                           "another way", state=Lifecycle.FAULT.value)
        if self._jog is None:
            self._relief_force = latest[0].force_n
        self._jog = jog
        return Lifecycle.FAULT.value

    def _try_reset(self) -> bool:
        """Complete a reset once the causes of every stopping fault are gone (warnings and
        the cell's own faults, which stop nothing, stay listed) and the fault's brake has
        brought the arm to rest (a reset never cuts a brake short); the hold point is the
        measured one."""
        if self._braking or self._jog is not None or self._moving_joint() is not None:
            return False
        removed, remaining = self.faults.reset()
        if self.recorder is not None:
            for fault in removed:
                self.recorder.fault(fault.id, fault.code, "reset", fault.severity.name,
                                    fault.count, fault.message)
        if any(f.stop_category is not None for f in remaining):
            return False
        self._resetting = False
        self._relief_force, self._harder = None, None
        estimate = self.estimator.update(self.settings.clock(), np.zeros(4), None)
        if estimate is not None:  # the arm stays where it stopped (a stalled joint too)
            self._hold = estimate.q.copy()
            self._q_cmd, self._qd_cmd = self._hold.copy(), np.zeros(4)
        self._braking = Braking.NONE
        after = Lifecycle.ENABLED if self._check_controller_enabled() else Lifecycle.CONNECTED
        self._set_lifecycle(after, self.settings.clock(), "reset")
        return True

    # -- publishing ----------------------------------------------------------------------------

    def _loop_stats(self, now: float) -> LoopStats:
        """The loop's statistics, recomputed once a second (sorting the window every cycle
        would itself cost cycles)."""
        if self._stats is not None and now - self._stats_time < 1.0:
            return replace(self._stats, cycles=self._cycles, overruns=self._overruns,
                           cycle_ms=self._cycle_ms, failed_cycles=self._failed_cycles)
        self._stats_time = now
        starts = list(self._starts)
        rate = (len(starts) - 1) / (starts[-1] - starts[0]) if len(starts) > 1 and \
            starts[-1] > starts[0] else 0.0
        jitter = sorted(self._jitter) or [0.0]
        self._stats = LoopStats(self._cycles, rate, statistics.median(jitter) * 1e3,
                                jitter[min(len(jitter) - 1, int(0.99 * len(jitter)))] * 1e3,
                                jitter[-1] * 1e3, self._overruns, self._cycle_ms,
                                self._failed_cycles)
        return self._stats

    def _fresh_part(self, now: float) -> PieceReport | None:
        """The station's last vision report, if it came within PART_FRESH_S, in the twin's
        terms."""
        latest = self.link.latest_part()
        if latest is None or now - latest[1] > PART_FRESH_S:
            return None
        part = latest[0]
        return PieceReport(part.part_id, MARKING_OFF_THE_WIRE[part.kind], part.size, part.x,
                           part.y, part.yaw)

    def _publish(self, now: float, state: Any, stale: bool, age: float, estimate: Any,
                 clearance: Clearance | None, link_stats: LinkStats) -> Snapshot:
        self._cycles += 1
        q = estimate.q if estimate is not None else self._hold
        qd = estimate.qd if estimate is not None else np.zeros(4)
        motion = self._last_motion
        if self._motion is not None:
            motion_id, plan, monitor, elapsed = self._motion
            motion = MotionStatus(motion_id, plan.profile, plan.duration,
                                  min(elapsed, plan.duration), Outcome.RUNNING, "",
                                  tuple(float(v) for v in monitor.worst), self._guard,
                                  self._peak_force, self._warning)
        elif self._braking in (Braking.PREEMPTED, Braking.CANCELLED, Braking.FAULT,
                               Braking.TOUCHED) and motion is not None:
            motion = replace(motion, outcome=Outcome.BRAKING)
        snapshot = Snapshot(
            seq=self._cycles, time=now, lifecycle=self.lifecycle,
            controller=state.state.name if state is not None else "UNKNOWN",
            controller_fault=state.fault.name if state is not None else "NONE",
            q=tuple(float(v) for v in q), qd=tuple(float(v) for v in qd),
            q_measured=tuple(state.position) if state is not None else (),
            q_command=tuple(float(v) for v in self._q_cmd),
            tool=tuple(float(v) for v in tool_point(self.model, q, check_limits=False)),
            pitch=tool_pitch(self.model, q, check_limits=False), stale=stale,
            feedback_age=age, latency=estimate.latency if estimate is not None else 0.0,
            motion=motion, jog_reason=self._jog_reason if self._jog is not None else "",
            vacuum_kpa=state.vacuum_kpa if state is not None else 0.0,
            force_n=state.force_n if state is not None else 0.0,
            part_present=bool(state is not None and state.inputs & Inputs.PART_PRESENT),
            estop_button=bool(state is not None and state.inputs & Inputs.ESTOP_BUTTON),
            part=self._fresh_part(now),
            suction=self._suction, holding=self._holding, faults=self.faults.active(),
            clearance=clearance, loop=self._loop_stats(now), link=link_stats)
        self._published(snapshot)
        return snapshot


#: a vision report older than this (s) no longer says a piece lies at the station
PART_FRESH_S = 0.35
_PENDING = object()
_CHECKERS = threading.local()


def check_plan(model: ArmModel, layout: CellLayout, trajectory: JointTrajectory,
               check_dt: float = 0.01, payload: Payload | None = None) -> None:
    """Check a plan every check_dt s in a shadow owned by the calling thread."""
    checker = getattr(_CHECKERS, "shadow", None)
    if checker is None or checker.layout != layout or checker.model is not model:
        checker = _CHECKERS.shadow = Shadow(model, layout)
    samples = trajectory.sample(check_dt)
    checker.check_plan(samples.t, samples.q, payload)


def _direction(jog: Jog) -> np.ndarray:
    """A jog's velocity as a unit vector (zero for a zero jog)."""
    way = np.array(jog.velocity)
    return way / (np.linalg.norm(way) or 1.0)
