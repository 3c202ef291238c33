"""The supervisor: watching the link, the controller, the estimate, the vacuum and the
shadow's clearance; raising faults on their rising edge and stopping the arm for them;
acknowledging, resolving and resetting; the commands that wait for the controller (enable,
reset) and their deadlines.

A stopping fault ends the motion or jog and brakes the arm (the executor's brake) from
where it is measured; FAULT and ESTOP latch until every fault is acknowledged and a reset
finds their causes gone and the arm at rest. The hold point after a reset is the measured
position, never a stale trajectory point.
"""

from __future__ import annotations

import contextlib
from collections import deque
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

import numpy as np

from ..arm.model import ArmModel
from ..errors import ArmtwinError, Conflict, LinkDown, LinkTimeout
from ..link.protocol import ControllerState, Enable, FaultCode, Inputs, Reset, State
from ..link.transport import LinkStats, SerialLink
from ..record.faults import Fault, FaultManager, FaultSpec, Severity
from ..record.store import Recorder
from ..sim.shadow import Clearance
from .commands import Acknowledge, RaiseFault, ResolveFault
from .estimator import Estimate, Estimator
from .executor import PENDING, Executor
from .lifecycle import COMMANDING, LATCHED, UNDER_WAY, Lifecycle, LifecycleTracker
from .settings import SyncSettings

#: while commanding, the drives (and the feedback) must stay on
DRIVING = (Lifecycle.ENABLED, *UNDER_WAY)



class Supervisor:
    """Faults and the lifecycle's latches; owns the FaultManager."""

    def __init__(self, model: ArmModel, settings: SyncSettings, link: SerialLink,
                 lifecycle: LifecycleTracker, executor: Executor, estimator: Estimator,
                 recorder: Recorder | None) -> None:
        self.model = model
        self.settings = settings
        self.link = link
        self.lifecycle = lifecycle
        self.executor = executor
        self.estimator = estimator
        self.recorder = recorder
        self.faults = FaultManager()
        self.suction = False  # commanded
        self.holding = False  # the vacuum says the cup holds a piece
        self.resetting = False  # a reset is under way: latched conditions may clear
        self._rest_since: float | None = None  # a reset's wait: the arm at rest since then
        self._stale_cycles = 0
        self._errors: deque[tuple[float, int]] = deque(maxlen=200)
        self._restarts_seen = 0
        self._implausible_seen = 0
        self._strayed = 0  # cycles a holding joint has been outside the standstill window
        self._pending: list[tuple[Callable[[], bool], Future[Any], float, str]] = []

    # -- raising -------------------------------------------------------------------------------

    def raise_fault(self, spec: str | FaultSpec, now: float, /, **details: Any) -> None:
        """Raise a fault (a catalogue code, or another part's spec) on its rising edge (a
        condition that persists is one occurrence); a stopping one stops the arm and latches
        FAULT (ESTOP for the e-stop). An advisory raised again while present is counted and
        says its new details (the condition monitor's latest estimate of the useful life)."""
        code = spec.code if isinstance(spec, FaultSpec) else spec
        advisory = isinstance(spec, FaultSpec) and spec.severity == Severity.ADVISORY
        if self.faults.present(code) and not advisory:
            return
        fault, new = self.faults.raise_fault(spec, now, **details)
        self._record(fault, "raised" if new else "repeated", **details)
        life = self.lifecycle.now
        if fault.stop_category is None or life == Lifecycle.ESTOP:
            return
        if code == "ESTOP":
            self.executor.halt(fault.message)
            self.lifecycle.set(Lifecycle.ESTOP, fault.message)
        elif life == Lifecycle.FAULT and self.executor.jog is not None:
            self.executor.end_relief()
        elif life != Lifecycle.FAULT:
            if life in COMMANDING:
                self.executor.brake_for_fault(fault.message)
            elif life == Lifecycle.HOMING:  # the controller's cycle takes no setpoints: end it
                with contextlib.suppress(LinkDown):  # (a controlled stop; drives off after)
                    self.link.send(Enable(False))
            self.lifecycle.set(Lifecycle.FAULT, fault.message)

    def _record(self, fault: Fault, what: str, /, **details: Any) -> None:
        """Record a fault's change with its details (any key: CONTROLLER_FAULT's is
        "fault", which crashed the control cycle as a keyword)."""
        if self.recorder is not None:
            self.recorder.fault(fault.id, fault.code, what, fault.severity.name, fault.count,
                                fault.message, **details)

    # -- watching (each cycle) -----------------------------------------------------------------

    def watch(self, now: float, state: State | None, stale: bool, age: float,
              estimate: Estimate | None, stats: LinkStats) -> None:
        """Faults from the link, the controller, the estimate and the vacuum."""
        self._watch_link(now, stale, age, stats)
        if state is None or stale or estimate is None:
            return
        self._follow_controller(now, state, estimate)
        self._watch_standstill(now, estimate)
        lo, hi = self.model.limits.lower - 0.01, self.model.limits.upper + 0.01
        # (while homing, the counts are from where the controller woke until each joint's
        # switch is found: the switches stop it at the limits, not this)
        outside = ((estimate.q < lo) | (estimate.q > hi)) & (self.lifecycle.now != Lifecycle.HOMING)
        if outside.any():
            j = int(np.argmax(outside))
            self.raise_fault("JOINT_LIMIT", now, joint=self.model.joint_names[j],
                             value=float(estimate.q[j]), lower=float(lo[j]), upper=float(hi[j]))
        else:
            self.faults.condition_cleared("JOINT_LIMIT")
        s = self.settings
        if state.force_n > s.force_limit_n and self.lifecycle.now in COMMANDING:
            self.raise_fault("OVERFORCE", now, force_n=state.force_n, limit_n=s.force_limit_n)
        elif state.force_n < s.force_limit_n:
            self.faults.condition_cleared("OVERFORCE")
        if self.suction and state.vacuum_kpa < s.vacuum_held_kpa:
            self.holding = True
        elif self.holding and state.vacuum_kpa > s.vacuum_released_kpa:
            self.holding = False
            if self.suction:
                self.raise_fault("VACUUM_LOST", now, vacuum_kpa=state.vacuum_kpa)

    def _watch_standstill(self, now: float, estimate: Estimate) -> None:
        """Holding (enabled, nothing commanded to move), a joint that strays from the hold
        point beyond the window for a few cycles is a fault: motion nobody commanded."""
        executor, s = self.executor, self.settings
        if self.lifecycle.now != Lifecycle.ENABLED or executor.motion is not None or \
                executor.jog is not None or executor.braking:
            self._strayed = 0
            return
        moved = estimate.q - executor.hold
        j = int(np.argmax(np.abs(moved)))
        self._strayed = self._strayed + 1 if abs(moved[j]) > s.standstill_window else 0
        if self._strayed >= s.standstill_cycles:
            self.raise_fault("STANDSTILL", now, joint=self.model.joint_names[j],
                             moved=float(moved[j]), window=s.standstill_window)

    def _watch_link(self, now: float, stale: bool, age: float, stats: LinkStats) -> None:
        """The link's health, the feedback's age, the recorder's, the controller's restarts."""
        self._stale_cycles = self._stale_cycles + 1 if stale else 0
        connected = self.link.connected
        if not connected and self.lifecycle.now != Lifecycle.DISCONNECTED:
            self.raise_fault("LINK_DOWN", now, reason=stats.last_error or "closed")
        elif connected:
            self.faults.condition_cleared("LINK_DOWN")
        if self._stale_cycles >= self.settings.stale_cycles and \
                self.lifecycle.now in (*DRIVING, Lifecycle.HOMING):
            # with the drives off a gap only makes the state stale; while commanding, it
            # is a fault and the arm holds
            self.raise_fault("FEEDBACK_TIMEOUT", now, age_ms=min(age, 1e6) * 1e3)
        if not stale:
            self.faults.condition_cleared("FEEDBACK_TIMEOUT")
        recorder = self.recorder
        if recorder is not None and recorder.failure:
            self.raise_fault("RECORD_FAILED", now, reason=recorder.failure, lost=recorder.lost,
                             dropped=recorder.dropped)
        elif recorder is not None:
            self.faults.condition_cleared("RECORD_FAILED")
        if stats.controller_restarts > self._restarts_seen:
            self._restarts_seen = stats.controller_restarts
            self.raise_fault("CONTROLLER_RESTARTED", now,
                             q=[round(float(v), 4) for v in self.executor.hold])
        if stats.implausible > self._implausible_seen:
            self._implausible_seen = stats.implausible
            self.raise_fault("FEEDBACK_IMPLAUSIBLE", now, why=stats.last_implausible)
        self._errors.append((now, stats.errors))
        t0, e0 = self._errors[0]
        if now - t0 >= 1.0:
            rate = (self._errors[-1][1] - e0) / (now - t0)
            if rate > self.settings.link_error_rate:
                self.raise_fault("LINK_ERRORS", now, rate=rate,
                                 limit=self.settings.link_error_rate)
            else:
                self.faults.condition_cleared("LINK_ERRORS")

    def _follow_controller(self, now: float, state: State, estimate: Estimate) -> None:
        """The lifecycle from the controller's state, and its ESTOP and FAULT."""
        controller = state.state
        if self.lifecycle.now == Lifecycle.DISCONNECTED:
            self.executor.hold_at(estimate.q)
            self.lifecycle.set(Lifecycle.CONNECTED, "feedback received")
        if self.lifecycle.now == Lifecycle.CONNECTED and controller == ControllerState.ENABLED:
            self.executor.hold_at(estimate.q)
            self.lifecycle.set(Lifecycle.ENABLED, "drives enabled")
        if self.lifecycle.now == Lifecycle.ENABLED and controller == ControllerState.HOMING:
            self.lifecycle.set(Lifecycle.HOMING, "homing")  # the controller moves the joints
        elif self.lifecycle.now == Lifecycle.HOMING and controller == ControllerState.ENABLED:
            # hold where the controller now knows the joints are (the counts moved by what
            # homing found, and the estimate with them), never the hold point of before
            self.executor.hold_at(estimate.q)
            self.lifecycle.set(Lifecycle.ENABLED, f"homed 0x{state.homed:x}")
        if controller == ControllerState.ESTOP:
            origin = ("the e-stop button" if state.fault == FaultCode.ESTOP_BUTTON
                      else "the controller")
            self.raise_fault("ESTOP", now, origin=origin)
        elif self.resetting and not state.inputs & Inputs.ESTOP_BUTTON:
            # only once the operator resets: the controller's ESTOP shows a frame or two
            # after an e-stop from here, and must count as the same occurrence
            self.faults.condition_cleared("ESTOP")
        if controller == ControllerState.FAULT:
            self.raise_fault("CONTROLLER_FAULT", now, fault=state.fault.name)
        elif (self.lifecycle.now in DRIVING and controller != ControllerState.ENABLED) or (
                self.lifecycle.now == Lifecycle.HOMING and controller != ControllerState.HOMING):
            self.raise_fault("CONTROLLER_FAULT", now, fault=f"drives {controller.name}")
        elif controller in (ControllerState.IDLE, ControllerState.ENABLED,
                            ControllerState.HOMING):
            self.faults.condition_cleared("CONTROLLER_FAULT")

    def watch_clearance(self, now: float, clearance: Clearance) -> None:
        """The shadow at the estimate: touching the cell or itself while under way faults."""
        touching = clearance.cell_m < 0.0 or clearance.self_m < 0.0
        if touching and self.lifecycle.now in UNDER_WAY:
            what = (f"{clearance.cell_link} touches the cell" if clearance.cell_m < 0
                    else f"{clearance.self_pair[0]} touches {clearance.self_pair[1]}")
            self.raise_fault("COLLISION_PREDICTED", now, what=what,
                             clearance=min(clearance.cell_m, clearance.self_m))
        elif not touching:
            self.faults.condition_cleared("COLLISION_PREDICTED")

    # -- commands (the loop's thread) ----------------------------------------------------------

    def unlatched(self) -> None:
        """Conflict while FAULT or ESTOP is latched."""
        life = self.lifecycle.now
        if life in LATCHED:
            raise Conflict(f"{life.value} is latched: acknowledge and reset first",
                           state=life.value)

    def acknowledge(self, command: Acknowledge, now: float) -> list[int]:
        if command.fault_id is None:
            acked = self.faults.acknowledge_all(command.by, now)
        else:
            acked = [self.faults.acknowledge(int(command.fault_id), command.by, now)]
        for fault in acked:
            self._record(fault, "acknowledged")
        return [f.id for f in acked]

    def raise_for(self, command: RaiseFault, now: float) -> Fault:
        self.raise_fault(command.spec, now, **command.details)
        return next(f for f in self.faults.active() if f.code == command.spec.code)

    def resolve(self, command: ResolveFault) -> bool:
        ended = self.faults.resolve(command.code)
        if ended is not None:
            self._record(ended, f"resolved: {command.how}")
        return ended is not None

    def reset(self, future: Future[Any], now: float) -> object:
        life = self.lifecycle.now
        unacknowledged = [f.code for f in self.faults.active()  # (an advisory stops nothing)
                          if not f.acknowledged and f.severity > Severity.ADVISORY]
        if unacknowledged:
            raise Conflict(f"acknowledge first: {', '.join(unacknowledged)}", state=life.value)
        latest = self.link.latest()
        if latest and latest[0].state in (ControllerState.FAULT, ControllerState.ESTOP):
            self.link.send(Reset())
        self.resetting, self._rest_since = True, None
        return self.wait(self._try_reset, future, now, "reset")

    def enable(self, future: Future[Any], now: float) -> object:
        life = self.lifecycle.now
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
            return self.lifecycle.now == Lifecycle.ENABLED

        return self.wait(enabled, future, now, "enable")

    def disable(self) -> str:
        life = self.lifecycle.now
        if life in UNDER_WAY:
            raise Conflict("stop the motion first", state=life.value)
        self.link.send(Enable(False))
        self.lifecycle.set(Lifecycle.CONNECTED, "disabled")
        return Lifecycle.CONNECTED.value

    def drives_on(self) -> bool:
        latest = self.link.latest()
        return bool(latest and latest[0].state == ControllerState.ENABLED)

    def _try_reset(self) -> bool:
        """Complete a reset once the causes of every stopping fault are gone (warnings and
        the cell's own faults, which stop nothing, stay listed) and the fault's brake has
        brought the arm to rest, for reset_settle (a reset never cuts a brake short: a
        hold point taken while the arm still crept at the end of its brake made it overshoot
        and come back at 0.24 rad/s, refusing the next plan); the hold point is the
        measured one."""
        now = self.settings.clock.now()
        if not self.executor.at_rest():
            self._rest_since = None
            return False
        if self._rest_since is None:
            self._rest_since = now
        if now - self._rest_since < self.settings.reset_settle:
            return False
        removed, remaining = self.faults.reset()
        for fault in removed:
            self._record(fault, "reset")
        if any(f.stop_category is not None for f in remaining):
            return False
        self.resetting = False
        estimate = self.estimator.update(now, np.zeros(4), None)
        self.executor.after_reset(estimate.q if estimate is not None else None)
        after = Lifecycle.ENABLED if self.drives_on() else Lifecycle.CONNECTED
        self.lifecycle.set(after, "reset")
        return True

    # -- waiting for the controller ------------------------------------------------------------

    def wait(self, predicate: Callable[[], bool], future: Future[Any], now: float,
             what: str, timeout: float | None = None) -> object:
        """Resolve `future` with the lifecycle once `predicate` holds (checked each cycle;
        an ArmtwinError it raises fails the future), or fail it after `timeout` s
        (command_timeout if None)."""
        limit = self.settings.command_timeout if timeout is None else timeout
        self._pending.append((predicate, future, now + limit, what))
        return PENDING

    def resolve_pending(self, now: float) -> None:
        for item in list(self._pending):
            predicate, future, deadline, what = item
            try:
                done = predicate()
            except ArmtwinError as exc:
                future.set_exception(exc)
                self._pending.remove(item)
                continue
            if done:
                future.set_result(self.lifecycle.now.value)
                self._pending.remove(item)
            elif now > deadline:
                remaining = "; ".join(f.message for f in self.faults.active())
                if remaining:  # the twin's state, not the link, holds it up
                    error: ArmtwinError = Conflict(f"{what} did not complete: {remaining}",
                                                   state=self.lifecycle.now.value)
                else:
                    error = LinkTimeout(f"{what} did not complete in time")
                future.set_exception(error)
                self._pending.remove(item)
