"""The control loop: one thread at a fixed rate between the API and the controller.

Each cycle: apply queued commands; take the newest feedback; update the state estimate;
let the supervisor follow the lifecycle and raise or clear faults (supervisor.py); let the
executor sample the active motion, jog or brake (executor.py) and send the setpoint (a
heartbeat when not commanding); set the shadow to the estimate and check its clearance;
publish an immutable Snapshot (snapshot.py) and hand telemetry to the recorder.

Commands (commands.py) arrive through a queue and answer with a Future; each type has one
handler in `SyncLoop._handlers`. `estop()` skips the queue and writes the e-stop frame from
the caller's thread at once. pybullet objects (the shadow) belong to the loop's thread;
plans are checked in a shadow of the caller's own thread.
"""

from __future__ import annotations

import contextlib
import queue
import sys
import threading
import traceback
from collections.abc import Callable
from concurrent.futures import Future
from dataclasses import replace
from typing import Any

import numpy as np

from ..arm.kinematics import tool_pitch, tool_point
from ..arm.model import ArmModel
from ..errors import ArmtwinError, InvalidInput, LinkDown
from ..layout import CellLayout, load_layout
from ..link.plausibility import Plausibility
from ..link.protocol import (
    BeltMode,
    ControllerState,
    Conveyor,
    EStop,
    Heartbeat,
    Inputs,
    PieceKind,
    Setpoint,
    State,
    Suction,
)
from ..link.transport import LinkStats, SerialLink
from ..record.store import Recorder
from ..sim.shadow import Clearance, Shadow
from .commands import (
    Acknowledge,
    Command,
    DisableDrives,
    EnableDrives,
    HomeArm,
    RaiseFault,
    RanPlans,
    RenewJog,
    ResetFaults,
    ResolveFault,
    RunPlan,
    SetBelt,
    SetSuction,
    StopMotion,
    TwinCommands,
)
from .estimator import Estimate, Estimator
from .executor import PENDING, Executor
from .homing import home, park
from .lifecycle import COMMANDING, Lifecycle, LifecycleTracker
from .pace import Pace
from .settings import SyncSettings
from .snapshot import ControllerOutputs, LoopStats, Snapshot, SnapshotSource
from .station import Belt, Marking, PieceReport
from .supervisor import Supervisor

#: a vision report older than this (s) no longer says a piece lies at the station
PART_FRESH_S = 0.35
#: the station's types translated at the loop, the one place the wire's meet the twin's
BELT_ON_THE_WIRE = {Belt.STOP: BeltMode.STOP, Belt.INDEX: BeltMode.INDEX,
                    Belt.FLUSH: BeltMode.FLUSH}
MARKING_OFF_THE_WIRE = {PieceKind.UNKNOWN: Marking.UNKNOWN, PieceKind.BLANK: Marking.BLANK,
                        PieceKind.SCRAP: Marking.SCRAP}


class SyncLoop(TwinCommands, SnapshotSource):
    """Owns the link's command stream, the estimate, the executor and the supervisor."""

    def __init__(self, model: ArmModel, link: SerialLink, settings: SyncSettings | None = None,
                 recorder: Recorder | None = None, layout: CellLayout | None = None) -> None:
        self.model = model
        self.link = link
        if link.plausibility is None:  # the loop takes only feedback this arm could give
            link.plausibility = Plausibility.of(model.limits)
        self.settings = settings or SyncSettings()
        if not 1.0 <= self.settings.rate_hz <= 1000.0:
            raise InvalidInput(f"rate_hz must be in [1, 1000], got {self.settings.rate_hz}")
        self.recorder = recorder
        self.layout = layout or load_layout()
        self.estimator = Estimator()
        self.life = LifecycleTracker(recorder)
        self.executor = Executor(model, self.settings, self.life, recorder)
        self.supervisor = Supervisor(model, self.settings, link, self.life, self.executor,
                                     self.estimator, recorder)
        self.faults = self.supervisor.faults
        self._handlers: dict[type, Callable[[Any, Future[Any], float], object]] = {
            StopMotion: lambda c, f, now: self._stop_motion(),
            Acknowledge: lambda c, f, now: self.supervisor.acknowledge(c, now),
            ResetFaults: lambda c, f, now: self.supervisor.reset(f, now),
            RaiseFault: lambda c, f, now: self.supervisor.raise_for(c, now),
            ResolveFault: lambda c, f, now: self.supervisor.resolve(c),
            SetBelt: lambda c, f, now: self._belt(c.belt),
            RenewJog: lambda c, f, now: self._jog(c, now),
            SetSuction: lambda c, f, now: self._suction(c.on),
            EnableDrives: lambda c, f, now: self._unlatched(self.supervisor.enable, f, now),
            DisableDrives: lambda c, f, now: self._unlatched(self.supervisor.disable),
            HomeArm: lambda c, f, now: self._unlatched(home, self.supervisor, f, now,
                                                      self._park),
            RunPlan: lambda c, f, now: self._unlatched(
                self.executor.run, c.trajectory, c.guard_n, f, now, self._force()),
        }
        self._commands: queue.Queue[tuple[Command, Future[Any]]] = queue.Queue()
        self.ran = RanPlans()  # the latest motions' plans, by motion id
        self._estop = threading.Event()
        self._estop_origin = "operator"
        self._changed = threading.Condition()
        self._thread: threading.Thread | None = None
        self._running = False
        self._shadow: Shadow | None = None
        self._snapshot: Snapshot | None = None
        self._listeners = []
        self._pace = Pace(self.settings.rate_hz, self.settings.jitter_window)
        self._cycles = 0
        self._last_cycle = 0.0
        self._failed_cycles = 0
        self._cycle_ms = 0.0

    @property
    def lifecycle(self) -> Lifecycle:
        return self.life.now

    # -- thread --------------------------------------------------------------------------------

    def start(self) -> None:
        if self._thread is None:
            self._running = True
            self._thread = self.settings.clock.thread(self._run, "sync-loop")
            self._thread.start()

    def stop(self) -> None:
        """End the loop's thread (the loop, not the arm: a StopMotion command stops that)."""
        self._running = False
        if self._thread is not None:
            self.settings.clock.join(self._thread, 5.0)
            self._thread = None

    def _run(self) -> None:
        self._shadow = Shadow(self.model, self.layout, margin=0.0)
        period = 1.0 / self.settings.rate_hz
        clock = self.settings.clock
        deadline = clock.now()
        try:
            while self._running:
                start = clock.now()
                if self._pace.started(start, deadline):
                    deadline = start
                try:
                    self.cycle(start)
                    self.faults.condition_cleared("TWIN_ERROR")
                except Exception as exc:  # one bad cycle must never end the loop
                    self._cycle_failed(start, exc)
                self._cycle_ms = (clock.now() - start) * 1e3
                deadline += period
                delay = deadline - clock.now()
                if delay > 0:
                    clock.wait(self._estop, delay)  # an e-stop wakes the loop at once
        finally:
            self._shadow.close()

    # -- the API (any thread) ------------------------------------------------------------------

    def dispatch(self, command: Command) -> Future[Any]:
        """Queue a command for the next cycle."""
        future: Future[Any] = Future()
        self.ran.track(command, future)
        self._commands.put((command, future))
        return future

    def estop(self, origin: str = "operator") -> None:
        """Emergency stop: the frame is written now, from this thread; the loop latches."""
        # if the link is down the controller's own watchdog stops it; the twin still latches
        with contextlib.suppress(LinkDown):
            self.link.send(EStop())
        self._estop_origin = origin
        self._estop.set()

    # -- commands (the loop's thread) ----------------------------------------------------------

    def _apply_commands(self, now: float) -> None:
        while True:
            try:
                command, future = self._commands.get_nowait()
            except queue.Empty:
                return
            try:
                handler = self._handlers.get(type(command))
                if handler is None:
                    raise InvalidInput(f"unknown command {command!r}")
                result = handler(command, future, now)
                if result is not PENDING:
                    future.set_result(result)
            except ArmtwinError as exc:
                future.set_exception(exc)
            # (commands are recorded once, by whoever gave them: the API under the caller's
            # name, the cell as "cell"; the loop records what they caused)

    def _unlatched(self, handler: Callable[..., object], *args: Any) -> object:
        """Run a handler that FAULT and ESTOP refuse."""
        self.supervisor.unlatched()
        return handler(*args)

    def _force(self) -> float:
        """The load cell's newest reading, N (0 before any feedback)."""
        latest = self.link.latest()
        return latest[0].force_n if latest is not None else 0.0

    def _park(self) -> int:
        assert self._shadow is not None  # (the loop's thread owns it from its start)
        return park(self.model, self._shadow, self.executor, self.settings.clock.now(),
                    self._force())

    def _stop_motion(self) -> str:
        """StopMotion: the move or jog braked to rest (homing: the drives off)."""
        life = self.lifecycle
        if life == Lifecycle.HOMING:  # the controller's cycle: a controlled stop, drives off
            return self.supervisor.disable()
        self.executor.stop()
        return life.value

    def _belt(self, belt: Belt) -> str:
        if belt != Belt.STOP:  # stopping the belt is always allowed
            self.supervisor.unlatched()
        self.link.send(Conveyor(BELT_ON_THE_WIRE[belt]))
        return belt.value

    def _jog(self, command: RenewJog, now: float) -> str:
        life = self.lifecycle
        jog = replace(command.jog, issued=now)  # the deadman runs on the loop's clock
        if life == Lifecycle.FAULT:
            self.executor.relief_jog(jog, self.faults.active(), self.supervisor.drives_on(),
                                     self._force())
            return life.value
        self.supervisor.unlatched()
        self.executor.start_jog(jog)
        return life.value

    def _suction(self, on: bool) -> bool:
        self.supervisor.unlatched()
        self.link.send(Suction(on))
        self.supervisor.suction = on
        if not on:
            self.supervisor.holding = False
        return on

    # -- one cycle (the loop's thread) ---------------------------------------------------------

    def _cycle_failed(self, now: float, exc: Exception) -> None:
        """A cycle raised: latch TWIN_ERROR naming the cause, hold the arm where it was
        commanded, and publish what is known, so the API sees the fault at once."""
        self._failed_cycles += 1
        if self._failed_cycles == 1 or self._failed_cycles % 1000 == 0:
            print(f"armtwin control loop: cycle failed ({self._failed_cycles} so far):\n"
                  + "".join(traceback.format_exception(exc)), file=sys.stderr, flush=True)
        with contextlib.suppress(Exception):
            self.supervisor.raise_fault("TWIN_ERROR", now,
                                        error=f"{type(exc).__name__}: {exc}"[:300])
        executor = self.executor
        if not np.all(np.isfinite(executor.q_cmd)) and np.all(np.isfinite(executor.hold)):
            executor.q_cmd = executor.hold.copy()
        executor.qd_cmd = np.zeros(4)
        latest = None
        with contextlib.suppress(Exception):
            latest = self.link.latest()
            if latest is not None and latest[0].state == ControllerState.ENABLED and \
                    np.all(np.isfinite(executor.q_cmd)):
                self.link.send(Setpoint(int(now * 1e6) & 0xFFFFFFFF,
                                        tuple(float(v) for v in executor.q_cmd), (0.0,) * 4))
            else:
                self.link.send(Heartbeat(int(now * 1e6) & 0xFFFFFFFF))
        with contextlib.suppress(Exception):
            self.supervisor.resolve_pending(now)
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
            self.supervisor.raise_fault("ESTOP", now, origin=self._estop_origin)
        latest = self.link.latest()
        state, received = latest if latest else (None, -1.0)
        measurement = None
        if state is not None:
            measurement = (np.array(state.position), np.array(state.velocity),
                           state.device_time_us, received)
        estimate = self.estimator.update(now, self.executor.qd_cmd, measurement)
        force = state.force_n if state is not None else 0.0
        self.executor.estimate = estimate
        age = now - received if state is not None else float("inf")
        stale = age > self.settings.stale_after
        link_stats = self.link.stats()
        self.supervisor.watch(now, state, stale, age, estimate, link_stats)
        verdict = self.executor.step(now, dt, now - self._last_cycle, force)
        if verdict is not None:  # the motion left its tolerances: the fault brakes it
            self.supervisor.raise_fault(verdict.fault, now, **verdict.details)
        self._send(now, state)
        clearance = None
        if estimate is not None:
            self._shadow.set_joints(estimate.q)
            clearance = self._shadow.clearance()
            self.supervisor.watch_clearance(now, clearance)
        self.supervisor.resolve_pending(now)
        self._last_cycle = now
        snapshot = self._publish(now, state, stale, age, estimate, clearance, link_stats)
        if self.recorder is not None and estimate is not None:
            self.recorder.telemetry(self.recorder.clock.wall(), {  # the record's clock (wall)
                "lifecycle": snapshot.lifecycle.value, "q": snapshot.q, "qd": snapshot.qd,
                "q_command": snapshot.q_command, "tool": snapshot.tool,
                "vacuum_kpa": snapshot.vacuum_kpa, "force_n": snapshot.force_n,
                "stale": stale})
        return snapshot

    def _send(self, now: float, state: State | None) -> None:
        try:
            if state is not None and state.state == ControllerState.ENABLED and \
                    self.lifecycle in COMMANDING:
                self.link.send(Setpoint(int(now * 1e6) & 0xFFFFFFFF,
                                        tuple(float(v) for v in self.executor.q_cmd),
                                        tuple(float(v) for v in self.executor.qd_cmd)))
            elif self.link.connected:
                self.link.send(Heartbeat(int(now * 1e6) & 0xFFFFFFFF))
        except LinkDown:
            pass  # seen by the supervisor as LINK_DOWN on the next cycle

    # -- publishing ----------------------------------------------------------------------------

    def _loop_stats(self, now: float) -> LoopStats:
        """The loop's statistics; judged each time the window's figures are recomputed:
        LOOP_SLOW (a warning, it stops nothing) while the loop cannot keep its rate. The
        machine is starved then (other load, no real-time class), and the twin's state, its
        timeouts and the jog's renewals lag."""
        stats, fresh = self._pace.stats(now, self._cycles, self._cycle_ms, self._failed_cycles)
        slow = self._pace.slow(stats) if fresh else None
        if slow:
            self.supervisor.raise_fault("LOOP_SLOW", now, rate_hz=stats.rate_hz,
                                        target_hz=self.settings.rate_hz,
                                        jitter_p99_ms=stats.jitter_p99_ms)
        elif slow is not None:
            self.faults.condition_cleared("LOOP_SLOW")
        return stats

    def _fresh_part(self, now: float) -> PieceReport | None:
        """The station's last vision report, if it came within PART_FRESH_S, in the twin's
        terms."""
        latest = self.link.latest_part()
        if latest is None or now - latest[1] > PART_FRESH_S:
            return None
        part = latest[0]
        return PieceReport(part.part_id, MARKING_OFF_THE_WIRE[part.kind], part.size, part.x,
                           part.y, part.yaw)

    def _publish(self, now: float, state: State | None, stale: bool, age: float,
                 estimate: Estimate | None, clearance: Clearance | None,
                 link_stats: LinkStats) -> Snapshot:
        self._cycles += 1
        executor = self.executor
        q = estimate.q if estimate is not None else executor.hold
        qd = estimate.qd if estimate is not None else np.zeros(4)
        snapshot = Snapshot(
            seq=self._cycles, time=now, lifecycle=self.lifecycle,
            controller=state.state.name if state is not None else "UNKNOWN",
            controller_fault=state.fault.name if state is not None else "NONE",
            q=tuple(float(v) for v in q), qd=tuple(float(v) for v in qd),
            q_measured=tuple(state.position) if state is not None else (),
            q_command=tuple(float(v) for v in executor.q_cmd),
            tool=tuple(float(v) for v in tool_point(self.model, q, check_limits=False)),
            pitch=tool_pitch(self.model, q, check_limits=False), stale=stale,
            feedback_age=age, latency=estimate.latency if estimate is not None else 0.0,
            motion=executor.status(),
            jog_reason=executor.jog_reason if executor.jog is not None else "",
            vacuum_kpa=state.vacuum_kpa if state is not None else 0.0,
            force_n=state.force_n if state is not None else 0.0,
            part_present=bool(state is not None and state.inputs & Inputs.PART_PRESENT),
            estop_button=bool(state is not None and state.inputs & Inputs.ESTOP_BUTTON),
            part=self._fresh_part(now), suction=self.supervisor.suction,
            holding=self.supervisor.holding, faults=self.faults.active(),
            clearance=clearance, loop=self._loop_stats(now), link=link_stats,
            homed=tuple(bool(state is not None and state.homed >> j & 1) for j in range(4)),
            moving=executor.moving_joint() is not None,
            outputs=ControllerOutputs.of(state.outputs) if state is not None
            else ControllerOutputs())
        self._published(snapshot)
        return snapshot
