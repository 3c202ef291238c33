"""The executor: what the arm is commanded to do each cycle (a motion, a jog, a brake or a
hold), with preemption, guarded moves and the relief jog.

A motion samples its plan on the loop's clock and is judged by its MotionMonitor; a new
plan preempts a running one (it brakes to a stop, then the new one starts from there); a
guarded move ends "touched" at its force; every motion that ends otherwise than succeeding
brakes at the drives' acceleration limits before the arm holds. The executor changes the
lifecycle only between ENABLED, MOVING and JOGGING; faults are the supervisor's, which
calls `brake_for_fault` and `halt`.
"""

from __future__ import annotations

from concurrent.futures import Future
from dataclasses import dataclass, field, replace
from enum import StrEnum
from typing import Any

import numpy as np

from ..arm.model import ArmModel
from ..arm.trajectory import JointTrajectory
from ..errors import ArmtwinError, Conflict
from ..link.plausibility import TRAVEL_MARGIN_RAD
from ..link.protocol import SETPOINT_HORIZON_US
from ..record.faults import Fault
from ..record.store import Recorder
from .estimator import Estimate
from .jog import DEADMAN, Jog, jog_velocity
from .lifecycle import Lifecycle, LifecycleTracker
from .monitor import MotionMonitor, Outcome, Verdict
from .relief import Relief
from .settings import SyncSettings
from .snapshot import MotionStatus

#: an unguarded motion whose contact force rises this far (N) above its start's warns: it
#: pressed on something it was not planned to touch (the lift off a piece starts in contact)
CONTACT_WARNING_RISE_N = 5.0
#: what a command that completes later returns instead of its result
PENDING = object()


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


@dataclass
class Motion:
    """The running motion: its plan's clock (elapsed, s) and the contact it met, N."""

    id: int
    plan: JointTrajectory
    monitor: MotionMonitor
    guard_n: float | None
    start_force: float
    elapsed: float = 0.0
    peak_force: float = 0.0
    warning: str = ""

    def status(self, outcome: Outcome, reason: str) -> MotionStatus:
        return MotionStatus(self.id, self.plan.profile, self.plan.duration,
                            min(self.elapsed, self.plan.duration), outcome, reason,
                            tuple(float(v) for v in self.monitor.worst), self.guard_n,
                            self.peak_force, self.warning)


@dataclass(frozen=True)
class Queued:
    """A plan waiting for the preempted motion's brake; its Future gets the motion id."""

    id: int
    plan: JointTrajectory
    guard_n: float | None
    future: Future[Any] = field(compare=False)


class Executor:
    """The setpoint (q_cmd, qd_cmd; rad, rad/s) and the hold point, cycle by cycle."""

    def __init__(self, model: ArmModel, settings: SyncSettings, lifecycle: LifecycleTracker,
                 recorder: Recorder | None) -> None:
        self.model = model
        self.settings = settings
        self.lifecycle = lifecycle
        self.recorder = recorder
        self.hold = np.zeros(4)
        self.q_cmd = np.zeros(4)
        self.qd_cmd = np.zeros(4)
        self.estimate: Estimate | None = None  # this cycle's, set by the loop
        self.motion: Motion | None = None
        self.queued: Queued | None = None
        self.braking = Braking.NONE
        self.last_motion: MotionStatus | None = None
        self.jog: Jog | None = None
        self.jog_reason = ""
        self.expired_hold = ""  # the last press whose jog its deadman ended
        self.relief = Relief()
        self._ids = 0
        self._rested_at: float | None = None  # when a brake's command came to rest (s)

    # -- what the snapshot shows ---------------------------------------------------------------

    def status(self) -> MotionStatus | None:
        """The running motion's status, else the last one's (BRAKING while its brake runs)."""
        if self.motion is not None:
            return self.motion.status(Outcome.RUNNING, "")
        if self.braking in (Braking.PREEMPTED, Braking.CANCELLED, Braking.FAULT,
                            Braking.TOUCHED) and self.last_motion is not None:
            return replace(self.last_motion, outcome=Outcome.BRAKING)
        return self.last_motion

    def moving_joint(self) -> tuple[int, float] | None:
        """The fastest joint and its velocity (rad/s) if the estimate says the arm is not at
        rest (start_velocity_tolerance), else None."""
        if self.estimate is None:
            return None
        j = int(np.argmax(np.abs(self.estimate.qd)))
        qd = float(self.estimate.qd[j])
        return (j, qd) if abs(qd) > self.settings.start_velocity_tolerance else None

    def at_rest(self) -> bool:
        """No motion, jog or brake commanded, and the arm measured at rest."""
        return self.motion is None and not self.braking and self.jog is None and \
            self.moving_joint() is None

    # -- commands (the loop's thread) ----------------------------------------------------------

    def run(self, plan: JointTrajectory, guard_n: float | None, future: Future[Any],
            now: float, force: float) -> object:
        """Start a plan (its motion id), or queue it behind the brake of the motion it
        preempts (PENDING: the future gets the id when it starts)."""
        life = self.lifecycle.now
        if life not in (Lifecycle.ENABLED, Lifecycle.MOVING):
            raise Conflict(f"cannot execute while {life.value}", state=life.value)
        self._ids += 1
        if self.motion is not None or self.braking:
            self.end_motion(Outcome.PREEMPTED, f"preempted by motion {self._ids}")
            self.queued = Queued(self._ids, plan, guard_n, future)
            return PENDING
        self._start(self._ids, plan, guard_n, force)
        return self._ids

    def stop(self) -> None:
        """Cancel the motion or let go of the jog: brake to a stop."""
        if self.motion is not None:
            self.end_motion(Outcome.CANCELLED, "stopped by the operator")
        elif self.jog is not None:
            self.jog = None
            self.braking = Braking.JOG

    def start_jog(self, jog: Jog) -> None:
        life = self.lifecycle.now
        if life not in (Lifecycle.ENABLED, Lifecycle.JOGGING):
            raise Conflict(f"cannot jog while {life.value}", state=life.value)
        self._refuse_expired(jog)
        self.jog = jog
        self.lifecycle.set(Lifecycle.JOGGING, f"{jog.mode} jog")

    def relief_jog(self, jog: Jog, faults: tuple[Fault, ...], drives_on: bool,
                   force: float) -> None:
        """Start or renew a jog in FAULT (see relief.py); Conflict says why not."""
        self._refuse_expired(jog)
        self.relief.admit(jog, faults, drives_on, bool(self.braking), self.jog is not None,
                          force)
        self.jog = jog

    def _refuse_expired(self, jog: Jog) -> None:
        """A press whose jog its deadman ended does not start again on a late renewal (the
        arm would stop and go): the operator presses again."""
        if jog.hold and jog.hold == self.expired_hold:
            raise Conflict(f"this jog stopped: its renewals came more than {DEADMAN} s apart "
                           f"(a slow network or a busy machine): release and press again",
                           state="expired")

    # -- the supervisor's stops ----------------------------------------------------------------

    def halt(self, reason: str) -> None:
        """E-stop: the motion aborts, the jog ends, the setpoint stops where it is."""
        self.end_motion(Outcome.ABORTED, reason)
        self.jog = None
        self.qd_cmd = np.zeros(4)

    def brake_for_fault(self, reason: str) -> None:
        """A stopping fault: the motion aborts and the arm brakes from where it is measured,
        not from the plan; from an estimate outside the joints' travel (which the link's
        plausibility bounds should never let through) it holds the last command instead,
        at rest: a brake never starts from a position the twin cannot believe. Holding at
        rest, it keeps the hold point."""
        holding = self.motion is None and self.jog is None and not self.braking and \
            not np.any(self.qd_cmd)
        self.end_motion(Outcome.ABORTED, reason)
        self.jog = None
        self.braking = Braking.FAULT
        if holding:  # at rest there is nothing to brake: the hold point stays (a joint that
            return   # strayed from it, STANDSTILL, is not followed)
        estimate = self.estimate
        lim = self.model.limits
        if estimate is not None and np.all(estimate.q >= lim.lower - TRAVEL_MARGIN_RAD) and \
                np.all(estimate.q <= lim.upper + TRAVEL_MARGIN_RAD):
            self.q_cmd = estimate.q.copy()
        else:
            self.qd_cmd = np.zeros(4)

    def end_relief(self) -> None:
        """A new stopping fault ends a relief jog."""
        self.jog = None
        self.braking = Braking.FAULT

    def hold_at(self, q: np.ndarray) -> None:
        """Hold (and command) q, at rest; the brake, if any, is over."""
        self.hold = q.copy()
        self.q_cmd, self.qd_cmd = q.copy(), np.zeros(4)

    def after_reset(self, q: np.ndarray | None) -> None:
        """A reset: hold where the arm stopped (a stalled joint too), no brake, no relief."""
        self.relief.clear()
        if q is not None:
            self.hold_at(q)
        self.braking = Braking.NONE

    # -- each cycle ----------------------------------------------------------------------------

    def step(self, now: float, dt: float, elapsed: float, force: float) -> Verdict | None:
        """The setpoint for this cycle; `elapsed`: s since the last cycle. Returns the
        monitor's verdict when it aborts the motion (the supervisor raises its fault)."""
        if self.motion is not None:
            return self._follow(now, dt, elapsed, force)
        if self.jog is not None or self.braking:
            self._ramp(now, dt, force)
            return None
        if self.lifecycle.now in (Lifecycle.ESTOP, Lifecycle.CONNECTED,
                                  Lifecycle.DISCONNECTED) and self.estimate is not None:
            self.hold = self.estimate.q.copy()  # drives off: the arm is where it is measured
        self.q_cmd, self.qd_cmd = self.hold.copy(), np.zeros(4)
        return None

    def _follow(self, now: float, dt: float, elapsed: float, force: float) -> Verdict | None:
        motion = self.motion
        assert motion is not None
        motion.peak_force = max(motion.peak_force, force)
        if motion.guard_n is None and not motion.warning and \
                force > motion.start_force + CONTACT_WARNING_RISE_N:
            motion.warning = (f"pressed on something: contact force {force:.1f} N during an "
                              f"unguarded motion (from {motion.start_force:.1f} N)")
            self.lifecycle.event("contact", f"motion {motion.id}: {motion.warning}",
                                 motion=motion.id, force_n=force)
        if motion.guard_n is not None and force >= motion.guard_n:
            self.end_motion(Outcome.TOUCHED, f"contact force {force:.2f} N >= {motion.guard_n} N")
            return self.step(now, dt, elapsed, force)  # brake from here
        plan = motion.plan
        # the plan's clock runs with real time through a late cycle (machine busy) as far
        # as the controller carries the last setpoint on; a longer stall slows the
        # motion instead of jumping ahead
        motion.elapsed += min(max(elapsed, 0.0), SETPOINT_HORIZON_US * 1e-6)
        q, qd, _ = plan.evaluate(np.array([min(motion.elapsed, plan.duration)]))
        # past its end a plan holds its goal at rest (the constant timing ends at speed)
        self.q_cmd = q[0]
        self.qd_cmd = qd[0] if motion.elapsed < plan.duration else np.zeros(4)
        if self.estimate is None:
            return None
        verdict = motion.monitor.check(motion.elapsed, self.estimate.q, self.estimate.qd)
        if verdict.status == Outcome.SUCCEEDED:
            self.hold_at(plan.evaluate(np.array([plan.duration]))[0][0])
            self.end_motion(Outcome.SUCCEEDED, "")
            self.lifecycle.set(Lifecycle.ENABLED, f"motion {motion.id} done")
        elif verdict.status == Outcome.ABORTED:
            return verdict
        return None

    def _ramp(self, now: float, dt: float, force: float) -> None:
        """A jog, or a brake: the commanded velocity ramps towards the jog's (or zero) at
        the acceleration limits; once at rest after a brake, the arm holds."""
        limits = self.model.limits
        target = np.zeros(4)
        if self.jog is not None:
            target, self.jog_reason = jog_velocity(self.model, self.jog, self.q_cmd, now)
            if self.lifecycle.now == Lifecycle.FAULT and self.relief.least_force is not None:
                # freeing the arm: slowly, never pressing harder
                target, stopped = self.relief.limit(self.jog, target, force)
                if stopped:
                    self.jog_reason = stopped
                    self.lifecycle.event("jog", stopped, force_n=force)
                    self.jog = None
                    self.braking = self.braking or Braking.JOG
            if self.jog is not None and self.jog_reason == "deadman expired":
                self.expired_hold = self.jog.hold
                self.lifecycle.event("jog", f"deadman expired: no renewal for {DEADMAN} s",
                                     hold=self.jog.hold)
                self.jog = None
                self.braking = self.braking or Braking.JOG
        step = limits.acceleration * dt
        self.qd_cmd = self.qd_cmd + np.clip(target - self.qd_cmd, -step, step)
        self.q_cmd = np.clip(self.q_cmd + self.qd_cmd * dt, limits.lower, limits.upper)
        if self.jog is None and not np.any(self.qd_cmd):
            self.hold = self.q_cmd.copy()
            # the brake is over when the arm is measured at rest, not its command: the
            # lifecycle never says "enabled" (READY) while a joint still moves; an arm still
            # moving brake_settle s after its command stopped is the standstill watch's
            if self._rested_at is None:
                self._rested_at = now
            if self.moving_joint() is None or now - self._rested_at >= \
                    self.settings.brake_settle:
                self._finish_braking(force)
        else:
            self._rested_at = None

    def _finish_braking(self, force: float) -> None:
        outcome, self.braking = self.braking, Braking.NONE
        self._rested_at = None
        if self.lifecycle.now in (Lifecycle.JOGGING, Lifecycle.MOVING):
            self.lifecycle.set(Lifecycle.ENABLED, f"stopped ({outcome})")
        if self.queued is not None and self.lifecycle.now == Lifecycle.ENABLED:
            queued, self.queued = self.queued, None
            try:
                self._start(queued.id, queued.plan, queued.guard_n, force)
                queued.future.set_result(queued.id)
            except ArmtwinError as exc:
                queued.future.set_exception(exc)

    def end_motion(self, outcome: Outcome, reason: str) -> None:
        """End the running motion (if any) with `outcome`; all but success brake."""
        motion = self.motion
        if motion is None:
            return
        self.motion = None
        self.last_motion = motion.status(outcome, reason)
        if outcome != Outcome.SUCCEEDED:
            self.braking = Braking(outcome.value)
        if self.recorder is not None:
            plan = motion.plan
            self.recorder.motion(motion.id, plan.profile, plan.duration, outcome, reason, {
                "start": plan.evaluate(np.array([0.0]))[0][0].tolist(),
                "goal": plan.evaluate(np.array([plan.duration]))[0][0].tolist(),
                "worst_error": motion.monitor.worst.tolist(), "guard_n": motion.guard_n,
                "peak_force_n": motion.peak_force, "warning": motion.warning})

    def _start(self, motion_id: int, plan: JointTrajectory, guard_n: float | None,
               force: float) -> None:
        start = plan.evaluate(np.array([0.0]))[0][0]
        gap = float(np.max(np.abs(start - self.hold)))
        life = self.lifecycle.now.value
        if gap > self.settings.start_tolerance:
            raise Conflict(f"the plan starts {gap:.4f} rad from the arm's position "
                           f"(tolerance {self.settings.start_tolerance} rad): plan from the "
                           f"current state", state=life)
        moving = self.moving_joint()  # a plan starts from rest: a moving arm fails its
        if moving is not None:  # first cycles
            j, speed = moving
            raise Conflict(f"the arm is still moving ({self.model.joint_names[j]} at "
                           f"{speed:.3f} rad/s): start when it has stopped", state=life)
        monitor = MotionMonitor(plan, self.settings.tolerances, self.model.joint_names)
        self.motion = Motion(motion_id, plan, monitor, guard_n, force)
        self.lifecycle.set(Lifecycle.MOVING, f"motion {motion_id} ({plan.profile}, "
                                             f"{plan.duration:.3f} s)")
