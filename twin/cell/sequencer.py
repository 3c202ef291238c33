"""The pick-and-place cell: the operator's and the MES's side of it (start, pause, resume,
stop at the end of the cycle, single steps, the answers to its prompts), and the thread that
runs one PieceCycle (cycle.py) after another.

Every move goes through the twin's `execute`, which checks it in the shadow first. Which
piece is scrap comes from the MES job when one lists it, else from the line's marking that
the vision reports; an unreadable marking is sorted as scrap and flagged. Pause (at the next
phase boundary), resume, stop at the end of the cycle and single-step are always possible.

The sequencer runs in a thread of the process that owns the twin's API (the control loop
stays in its own process); it only reads snapshots and sends commands.
"""

from __future__ import annotations

import contextlib
import threading
from collections.abc import Callable
from typing import Any

from ..errors import ArmtwinError, Conflict, InvalidInput, StorageError
from ..sync.lifecycle import Lifecycle
from ..sync.station import Belt
from .cycle import Aborted, PieceCycle, Stopped
from .faults import CELL_FAULTS
from .ledger import Ledger
from .mover import Mover, Twin
from .piece import Piece
from .settings import CellSettings
from .status import CellStatus, Phase, Prompt, RackSlot, RunState

#: how long an answer to a prompt waits for the cell's thread to take it, s
RESOLVE_WAIT = 2.0


class Cell:
    """The pick-and-place cell's sequencer (its own thread)."""

    def __init__(self, twin: Twin, ledger: Ledger, settings: CellSettings | None = None,
                 on_racks_emptied: Callable[[], None] | None = None) -> None:
        self.twin = twin
        self.clock = twin.settings.clock
        self.settings = settings or CellSettings()
        self.model = twin.model.scaled(self.settings.speed)
        self.layout = twin.layout
        self.ledger = ledger
        self.cycle = PieceCycle(twin, ledger, self.settings,
                                Mover(twin, self.model, self.settings, self), self,
                                on_racks_emptied)
        self._lock = threading.Condition()
        self._state = RunState.STOPPED
        self._phase = Phase.IDLE
        self._resume = RunState.RUNNING
        self._steps = 0
        self._prompt: Prompt | None = None
        self._answer: str | None = None
        self._piece: Piece | None = None
        self._message = ""
        self._cycles = 0
        self._listeners: list[Callable[[CellStatus], None]] = []
        self._thread: threading.Thread | None = None
        self._closing = False
        self._ran_s = 0.0  # running time of the runs that ended (s)
        self._run_started: float | None = None  # the clock's now(), while a run is under way

    # -- the operator's and the MES's commands ---------------------------------------------------

    def start(self) -> CellStatus:
        """Start (or restart after a stop): enables the drives if needed, runs the belt."""
        with self._lock:
            if self._state != RunState.STOPPED:
                raise Conflict(f"the cell is {self._state.value}", state=self._state.value)
            thread = self._thread
        if thread is not None:
            self.clock.join(thread, 10)  # a stop's last steps (the belt, the fault) finish first
            if thread.is_alive():
                raise Conflict("the cell is still stopping", state=self._state.value)
        snapshot = self.twin.snapshot()
        life = snapshot.lifecycle if snapshot else Lifecycle.DISCONNECTED
        if life in (Lifecycle.FAULT, Lifecycle.ESTOP, Lifecycle.DISCONNECTED):
            raise Conflict(f"the twin is {life.value}: acknowledge and reset first",
                           state=life.value)
        if life in (Lifecycle.MOVING, Lifecycle.JOGGING, Lifecycle.HOMING):
            raise Conflict(f"the arm is {life.value}: stop it first", state=life.value)
        if snapshot is not None and not all(snapshot.homed):
            # after power-up, a restart, a limit switch or an e-stop while moving, the
            # controller's counts may not be where the joints are: the cell's moves near the
            # racks and the belt are planned on them
            raise Conflict("the arm is not homed: enable the drives and home it first",
                           state="not homed")
        if snapshot is not None and (snapshot.suction or snapshot.holding):
            raise Conflict("the cup holds a piece (suction on): set it down and release it "
                           "(manual suction off) before starting", state="holding")
        if self.ledger.pending:
            try:  # what the last run could not write comes first
                self.ledger.retry()
            except StorageError as exc:
                raise Conflict(f"{exc}: free space on the data folder first",
                               state="storage") from None
            with contextlib.suppress(ArmtwinError):
                self.clock.result(
                    self.twin.resolve_fault("CELL_RECORD_FAILED", "written"), 5)
        if life == Lifecycle.CONNECTED:
            self.clock.result(self.twin.enable(), 5)
        with self._lock:
            self._state = RunState.RUNNING
            self._message = "started"
            self._run_started = self.clock.now()
            self._thread = self.clock.thread(self._main, "cell")
            self._thread.start()
            self._lock.notify_all()
        self._publish()
        return self.status()

    def pause(self) -> CellStatus:
        """Pause at the next phase boundary (the running move ends first)."""
        with self._lock:
            if self._state in (RunState.RUNNING, RunState.STOPPING):
                self._resume, self._state = self._state, RunState.PAUSED
                self._message = "paused"
            elif self._state != RunState.PAUSED:
                raise Conflict(f"cannot pause while {self._state.value}", state=self._state.value)
            self._lock.notify_all()
        self._publish()
        return self.status()

    def resume(self) -> CellStatus:
        with self._lock:
            if self._state != RunState.PAUSED:
                raise Conflict(f"cannot resume while {self._state.value}", state=self._state.value)
            self._state, self._message = self._resume, "resumed"
            self._lock.notify_all()
        self._publish()
        return self.status()

    def stop(self) -> CellStatus:
        """Stop at the end of the cycle (at once if waiting for a piece)."""
        with self._lock:
            if self._state in (RunState.RUNNING, RunState.PAUSED):
                self._state, self._message = RunState.STOPPING, "stopping at the end of the cycle"
            elif self._state == RunState.OPERATOR:
                raise Conflict("answer the operator prompt first (abort stops the cell)",
                               state=self._state.value)
            self._lock.notify_all()
        self._publish()
        return self.status()

    def step(self) -> CellStatus:
        """While paused: run one phase, then pause again."""
        with self._lock:
            if self._state != RunState.PAUSED:
                raise Conflict("single steps are taken while paused", state=self._state.value)
            self._steps += 1
            self._lock.notify_all()
        return self.status()

    def resolve(self, action: str) -> CellStatus:
        """The operator's answer to the prompt; Conflict when there is none or the twin must
        be reset first, InvalidInput for an answer the prompt does not offer."""
        with self._lock:
            prompt = self._prompt
            if prompt is None:
                raise Conflict("nothing to resolve", state=self._state.value)
            if action not in prompt.actions:
                raise InvalidInput(f"{prompt.code}: answer one of {', '.join(prompt.actions)}")
            snapshot = self.twin.snapshot()
            if action != "abort" and snapshot is not None and \
                    snapshot.lifecycle in (Lifecycle.FAULT, Lifecycle.ESTOP):
                raise Conflict(f"the twin is {snapshot.lifecycle.value}: acknowledge and reset "
                               f"it first", state=snapshot.lifecycle.value)
            self._answer = action
            self._lock.notify_all()
            # the answer carries the state after it: the cell's thread has taken the answer
            # (the prompt gone, the mode back), not the prompt still up
            self.clock.wait_for(self._lock, lambda: self._prompt is not prompt or self._closing,
                                RESOLVE_WAIT)
        return self.status()

    def close(self) -> None:
        with self._lock:
            self._closing = True
            self._lock.notify_all()
        if self._thread is not None:
            self.clock.join(self._thread, 10)

    def configure(self, settings: CellSettings) -> None:
        """Run the next start on `settings`; Conflict unless the cell is stopped (its last
        cycle ended), ArmtwinError for a speed the arm cannot take (nothing changes)."""
        model = self.twin.model.scaled(settings.speed)
        with self._lock:
            if self._state != RunState.STOPPED or (self._thread is not None and
                                              self._thread.is_alive()):
                raise Conflict(f"the cell is {self._state.value}: its settings change only "
                               "while it is stopped", state=self._state.value)
            self.settings, self.model = settings, model
            self.cycle = PieceCycle(self.twin, self.ledger, settings,
                                    Mover(self.twin, model, settings, self), self,
                                    self.cycle.on_racks_emptied)

    def on_change(self, callback: Callable[[CellStatus], None]) -> None:
        self._listeners.append(callback)

    def activity(self) -> tuple[RunState, Phase]:
        """The run state and the phase, without the lock (for a caller that must not wait,
        the twin's publishing thread: each read is whole, the pair may be a step apart)."""
        return self._state, self._phase

    def status(self) -> CellStatus:
        stacks = self.ledger.rack_stacks()
        racks = []
        for rack in self.layout.racks:
            for i in range(len(rack.slots)):
                count, height = stacks.get((rack.name, i), (0, 0.0))
                racks.append(RackSlot(rack.name, i, count, rack.capacity, height))
        with self._lock:
            running = self._ran_s + (self.clock.now() - self._run_started
                                     if self._run_started is not None else 0.0)
            rate = 60.0 * self._cycles / running if self._cycles and running > 0 else None
            return CellStatus(self._state, self._phase, self._piece, self._prompt,
                              self._cycles, self.ledger.metrics(), tuple(racks),
                              self._message, running, rate, self.clock.wall())

    # -- the thread ------------------------------------------------------------------------------

    def _publish(self) -> None:
        if self._listeners:
            status = self.status()
            for callback in self._listeners:
                callback(status)

    def _main(self) -> None:
        try:
            self.cycle.reconcile()
            self.clock.result(self.twin.conveyor(Belt.INDEX), 5)
            while True:
                with self._lock:
                    if self._closing:
                        return
                    stopping = self._state in (RunState.STOPPING, RunState.STOPPED)
                if stopping:
                    # the last cycle's retreat, if left: "stopped" once the arm is away and
                    # at rest (the operator's motion and the mode selector wait for that)
                    self.cycle.leave(phase=False)
                    with self._lock:
                        self._state = RunState.STOPPED
                        self._phase, self._piece = Phase.IDLE, None
                    break
                self._publish()
                try:
                    self.cycle.run()
                    self._job_end()
                except Aborted:
                    with self._lock:
                        self._state = RunState.STOPPED
                        self._message = "closed" if self._closing else "aborted by the operator"
                except Stopped:
                    pass
        except StorageError as exc:
            # the belt stops, the cup keeps what it holds, the operator is told: start()
            # refuses until the record can be written and the cup is empty
            kept = self._piece
            with self._lock:
                self._state = RunState.STOPPED
                self._message = (f"stopped: {exc}" + (f"; piece {kept.id} was in hand "
                                 f"during {self._phase.value}" if kept else ""))
            with contextlib.suppress(ArmtwinError):
                self.clock.result(self.twin.raise_fault(
                    CELL_FAULTS["CELL_RECORD_FAILED"], {"reason": exc.reason or str(exc)}), 5)
        except ArmtwinError as exc:
            with self._lock:
                self._state, self._message = RunState.STOPPED, f"stopped: {exc}"
        except Exception as exc:  # a bug must not leave the cell "running" with no thread
            with self._lock:
                self._state, self._message = RunState.STOPPED, f"stopped by an internal error: " \
                                                          f"{type(exc).__name__}: {exc}"
            raise
        finally:
            with self._lock:
                if self._run_started is not None:
                    self._ran_s += self.clock.now() - self._run_started
                    self._run_started = None
                self._phase, self._piece = Phase.IDLE, None
                if self._state != RunState.STOPPED and not self._closing:
                    self._state = RunState.STOPPED
            # if the twin is gone, its controller's watchdog stops the belt
            with contextlib.suppress(ArmtwinError):
                self.clock.result(self.twin.conveyor(Belt.STOP), 5)
            self._publish()

    # -- the cycle's side (its thread) ----------------------------------------------------------

    def enter(self, phase: Phase) -> None:
        """A phase boundary: honour pause and single steps; publish."""
        with self._lock:
            self._phase = phase
            while True:
                if self._closing:
                    raise Aborted()
                if self._state != RunState.PAUSED:
                    break
                if self._steps > 0:
                    self._steps -= 1
                    break
                self.clock.wait_for(self._lock, lambda: self._closing or self._steps > 0
                                    or self._state != RunState.PAUSED, 0.5)
        self._publish()

    def ask(self, code: str, piece_id: int | None, message: str, actions: tuple[str, ...],
             details: dict[str, Any]) -> str:
        """Raise the cell fault, wait for the operator's answer, resolve the fault."""
        self.clock.result(self.twin.raise_fault(CELL_FAULTS[code], details), 5)
        with self._lock:
            before = self._state if self._state != RunState.OPERATOR else RunState.RUNNING
            self._prompt = Prompt(code, piece_id, message, actions)
            self._answer = None
            self._state, self._message = RunState.OPERATOR, message
        self._publish()
        with self._lock:
            while not self.clock.wait_for(
                    self._lock, lambda: self._answer is not None or self._closing, 0.5):
                pass
            answer = self._answer or "abort"
            self._prompt, self._answer = None, None
            self._state = before
            self._message = f"{code}: {answer}"
        self.clock.result(self.twin.resolve_fault(code, answer), 5)
        self._publish()
        if answer == "abort":
            raise Aborted()
        return answer

    # -- one cycle -------------------------------------------------------------------------------

    def piece_id(self) -> int | None:
        """The piece the cycle works on."""
        with self._lock:
            return self._piece.id if self._piece else None

    def running(self) -> bool:
        """Running on (not pausing, stopping or asking the operator)."""
        with self._lock:
            return self._state == RunState.RUNNING

    def keep_waiting(self) -> None:
        """While waiting for a piece: Aborted when closing, Stopped when stopping."""
        with self._lock:
            if self._closing:
                raise Aborted()
            if self._state == RunState.STOPPING:
                self._state = RunState.STOPPED
                raise Stopped()

    def working_on(self, record: Piece) -> None:
        with self._lock:
            self._piece = record

    def placed(self, record: Piece) -> None:
        """The cycle put its piece down: one more cycle done."""
        with self._lock:
            self._cycles += 1
            self._piece = record
        self._publish()

    def _job_end(self) -> None:
        """Stop after this piece if it completed a job that says "stop" at its end."""
        piece = self._piece.id if self._piece else None
        jobs = self.ledger.stopping_jobs(piece) if piece is not None else []
        if jobs:
            with self._lock:
                if self._state in (RunState.RUNNING, RunState.PAUSED, RunState.STOPPING):
                    self._state = RunState.STOPPING
                    self._message = f"job {', '.join(jobs)} complete: the cell stops"
