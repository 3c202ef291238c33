"""The pick-and-place sequencer: one state machine cycle per piece.

    wait for a piece -> approach above it (time-optimal joint move) -> descend on a straight
    line until the load cell reads the touch force -> suction on -> verify held (after a
    settle time) -> lift on a line -> transfer (joint move) -> place: down on a line to the
    stack's height -> release and verify released -> retreat -> next

Every move goes through the twin's `execute`, which checks it in the shadow first. Which
piece is scrap comes from the MES job when one lists it, else from the line's marking that
the vision reports; an unreadable marking is sorted as scrap and flagged.

A pick that does not hold is retried beside the first point (a search pattern), then the
cell asks the operator (retry, scrap: flush the piece into the reject chute, abort). A full
rack, a piece gone from the station and a piece dropped on the way each raise their own
fault and wait for the operator. Pause (at the next phase boundary), resume, stop at the end
of the cycle and single-step are always possible.

The sequencer runs in a thread of the process that owns the twin's API (the control loop
stays in its own process); it only reads snapshots and sends commands.
"""

from __future__ import annotations

import contextlib
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any, Protocol

import numpy as np

from ..arm.ik import ik_closed_form
from ..arm.kinematics import tool_pitch, tool_point
from ..arm.line import plan_line
from ..arm.model import ArmModel
from ..arm.trajectory import JointTrajectory, plan_joint, plan_waypoints
from ..errors import (
    ArmtwinError,
    Conflict,
    InvalidInput,
    LinkTimeout,
    StorageError,
    TrajectoryRefused,
)
from ..layout import CellLayout, Cup
from ..sim.shadow import Payload
from ..sync.lifecycle import Lifecycle
from ..sync.monitor import Outcome
from ..sync.snapshot import MotionStatus, Snapshot
from ..sync.station import Belt, Marking, PieceReport
from .ledger import Ledger, Metrics

DOWN = -math.pi / 2
#: how far (rad) from cup-down a line may start: beyond it a joint move squares up first
PITCH_SLACK = 0.005
#: a piece at the station that the record says is done already is asked about after it has
#: lain there this long (s): the vision repeats its report every 0.1 s
REPEATED_AFTER_S = 1.0
#: the arm counts as at rest for the next plan below this joint speed, rad/s (the twin
#: refuses a plan above its start_velocity_tolerance, 0.2)
REST_RAD_S = 0.1


class Mode(StrEnum):
    STOPPED = "stopped"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"  # finishing the cycle, then stopped
    OPERATOR = "operator"  # waiting for the operator's decision


class Phase(StrEnum):
    IDLE = "idle"
    WAIT_PART = "wait_part"
    APPROACH = "approach"
    DESCEND = "descend"
    GRIP = "grip"
    LIFT = "lift"
    TRANSFER = "transfer"
    PLACE = "place"
    RELEASE = "release"
    RETREAT = "retreat"


@dataclass(frozen=True)
class Destination:
    """Where a piece is put down: a scrap rack's slot (rack, slot), or the output conveyor
    (both None); the spot (x, y) and the surface's height there, m (base frame)."""

    rack: str | None
    slot: int | None
    spot: tuple[float, float]
    surface: float

    @property
    def name(self) -> str:
        """As the ledger records it: "output", or "rack:slot"."""
        return "output" if self.rack is None else f"{self.rack}:{self.slot}"


class Twin(Protocol):
    """What the sequencer needs of the twin (SyncLoop and SyncProcess both are)."""

    model: ArmModel
    layout: CellLayout

    def snapshot(self) -> Snapshot | None: ...
    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float) -> Snapshot: ...
    def wait_motion(self, motion_id: int, timeout: float) -> MotionStatus: ...
    def execute(self, trajectory: JointTrajectory, check_dt: float = 0.01,
                guard_n: float | None = None, payload: Payload | None = None) -> Any: ...
    def enable(self) -> Any: ...
    def suction(self, on: bool) -> Any: ...
    def conveyor(self, mode: Belt) -> Any: ...
    def raise_fault(self, code: str, details: dict[str, Any]) -> Any: ...
    def resolve_fault(self, code: str, how: str) -> Any: ...


@dataclass(frozen=True)
class CellSettings:
    """Heights in m (base frame), speeds m/s, forces N, times s.

    speed: moves are planned minimum-time at this fraction of the joints' limits (exact time
    scaling: 1 / speed as long), the drives' headroom to follow them;
    approach_clearance: the lip's height above the belt before the descent (above the
    thickest piece); transfer_z: the lip's height for moves between stations; retract_radius:
    how far from the base axis a transfer passes when the direct way would take the piece
    into the cell's objects; overtravel:
    how far below the belt's top the descent aims (it ends on touch long before);
    touch_speed / touch_force: the guarded descent; settle: wait before judging the vacuum;
    grip_timeout / release_timeout: how long the vacuum may take; search_offset: how far
    beside the first point a retry goes; retries: search points before asking the operator;
    place_gap: the piece's height above the surface when it is let go; place_guarded:
    the last part of the way down to it, run guarded at the touch speed; released_kpa: the
    vacuum (kPa) above which a piece counts as let go (the held threshold, -40 kPa, is the
    twin's: hysteresis); profile: joint moves
    (time-optimal: "jerk" is ruckig's, "trapezoid" the velocity/acceleration one) and
    line_timing; joint_duration / line_duration: fixed move times instead of the minimum
    (the seed's 5 s and 3 s are the benchmark's baseline; a fixed line time also sets the
    descent's speed)."""

    speed: float = 0.96
    approach_clearance: float = 0.04
    transfer_z: float = 0.10
    retract_radius: float = 0.6
    overtravel: float = 0.004
    touch_speed: float = 0.04
    touch_force: float = 4.0
    settle: float = 0.1
    grip_timeout: float = 0.6
    release_timeout: float = 0.6
    search_offset: float = 0.02
    retries: int = 4
    place_gap: float = 0.002
    place_guarded: float = 0.01
    released_kpa: float = -30.0
    profile: str = "jerk"
    line_timing: str = "trapezoid"
    joint_duration: float | None = None
    line_duration: float | None = None


@dataclass(frozen=True)
class Prompt:
    """A question to the operator: the fault, the piece, and the answers allowed."""

    code: str
    piece_id: int | None
    message: str
    actions: tuple[str, ...]


@dataclass(frozen=True)
class RackSlot:
    rack: str
    slot: int
    pieces: int
    capacity: int
    height_m: float


@dataclass(frozen=True)
class CellStatus:
    """The cell as the API and the dashboard show it."""

    mode: Mode
    phase: Phase
    piece: dict[str, Any] | None
    prompt: Prompt | None
    cycles: int
    metrics: Metrics
    racks: tuple[RackSlot, ...]
    message: str
    running_s: float = 0.0  # how long the cell has run since this server started (s)
    picks_per_minute_running: float | None = None  # cycles done / running_s, per minute
    time: float = field(default_factory=time.time)


def sort_piece(part: PieceReport, expected: str | None) -> tuple[str, list[str]]:
    """"blank" or "scrap", and flags: the MES job's word (`expected`) decides, else the
    line's marking; an unreadable marking is scrap, flagged "unknown"; a job that contradicts
    the marking is flagged "mismatch"."""
    flags: list[str] = []
    marked = {Marking.BLANK: "blank", Marking.SCRAP: "scrap"}.get(part.kind)
    if marked is None:
        flags.append("unknown")
    if expected is not None:
        if marked is not None and marked != expected:
            flags.append("mismatch")
        return expected, flags
    return marked or "scrap", flags


def search_points(part: PieceReport, cup: Cup, offset: float,
                  retries: int) -> list[tuple[float, float]]:
    """The pick points (x, y) m: the vision's centre, then up to `retries` points `offset`
    beside it along the piece's own axes and diagonals, never so far that the lip would
    leave the piece."""
    reach = max(0.0, min(offset, part.size / 2 - cup.radius + cup.seal_overhang - 0.002))
    c, s = math.cos(part.yaw), math.sin(part.yaw)
    points = [(part.x, part.y)]
    for ox, oy in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)):
        if len(points) > retries:
            break
        norm = reach / math.hypot(ox, oy)
        points.append((part.x + norm * (c * ox - s * oy), part.y + norm * (s * ox + c * oy)))
    return points


class _Abort(Exception):
    """The operator aborted: the cycle ends, the cell stops."""


class _Stopped(Exception):
    """The cell was stopped while waiting for a piece."""


class Cell:
    """The pick-and-place cell's sequencer (its own thread)."""

    def __init__(self, twin: Twin, ledger: Ledger, settings: CellSettings | None = None,
                 on_racks_emptied: Callable[[], None] | None = None) -> None:
        self.twin = twin
        self.settings = settings or CellSettings()
        self.model = twin.model.scaled(self.settings.speed)
        self.layout = twin.layout
        self.ledger = ledger
        self.on_racks_emptied = on_racks_emptied
        self._lock = threading.Condition()
        self._mode = Mode.STOPPED
        self._phase = Phase.IDLE
        self._resume_mode = Mode.RUNNING
        self._steps = 0
        self._prompt: Prompt | None = None
        self._answer: str | None = None
        self._piece: dict[str, Any] | None = None
        self._message = ""
        self._cycles = 0
        self._listeners: list[Callable[[CellStatus], None]] = []
        self._thread: threading.Thread | None = None
        self._closing = False
        self._ran_s = 0.0  # running time of the runs that ended (s)
        self._run_started: float | None = None  # monotonic, while a run is under way

    # -- the operator's and the MES's commands ---------------------------------------------------

    def start(self) -> CellStatus:
        """Start (or restart after a stop): enables the drives if needed, runs the belt."""
        with self._lock:
            if self._mode != Mode.STOPPED:
                raise Conflict(f"the cell is {self._mode.value}", state=self._mode.value)
            thread = self._thread
        if thread is not None:
            thread.join(10)  # a stop's last steps (the belt, the fault) finish first
            if thread.is_alive():
                raise Conflict("the cell is still stopping", state=self._mode.value)
        snapshot = self.twin.snapshot()
        life = snapshot.lifecycle if snapshot else Lifecycle.DISCONNECTED
        if life in (Lifecycle.FAULT, Lifecycle.ESTOP, Lifecycle.DISCONNECTED):
            raise Conflict(f"the twin is {life.value}: acknowledge and reset first",
                           state=life.value)
        if life in (Lifecycle.MOVING, Lifecycle.JOGGING):
            raise Conflict(f"the arm is {life.value}: stop it first", state=life.value)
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
                self.twin.resolve_fault("CELL_RECORD_FAILED", "written").result(5)
        if life == Lifecycle.CONNECTED:
            self.twin.enable().result(5)
        with self._lock:
            self._mode = Mode.RUNNING
            self._message = "started"
            self._run_started = time.monotonic()
            self._thread = threading.Thread(target=self._main, name="cell", daemon=True)
            self._thread.start()
            self._lock.notify_all()
        self._publish()
        return self.status()

    def pause(self) -> CellStatus:
        """Pause at the next phase boundary (the running move ends first)."""
        with self._lock:
            if self._mode in (Mode.RUNNING, Mode.STOPPING):
                self._resume_mode, self._mode = self._mode, Mode.PAUSED
                self._message = "paused"
            elif self._mode != Mode.PAUSED:
                raise Conflict(f"cannot pause while {self._mode.value}", state=self._mode.value)
            self._lock.notify_all()
        self._publish()
        return self.status()

    def resume(self) -> CellStatus:
        with self._lock:
            if self._mode != Mode.PAUSED:
                raise Conflict(f"cannot resume while {self._mode.value}", state=self._mode.value)
            self._mode, self._message = self._resume_mode, "resumed"
            self._lock.notify_all()
        self._publish()
        return self.status()

    def stop(self) -> CellStatus:
        """Stop at the end of the cycle (at once if waiting for a piece)."""
        with self._lock:
            if self._mode in (Mode.RUNNING, Mode.PAUSED):
                self._mode, self._message = Mode.STOPPING, "stopping at the end of the cycle"
            elif self._mode == Mode.OPERATOR:
                raise Conflict("answer the operator prompt first (abort stops the cell)",
                               state=self._mode.value)
            self._lock.notify_all()
        self._publish()
        return self.status()

    def step(self) -> CellStatus:
        """While paused: run one phase, then pause again."""
        with self._lock:
            if self._mode != Mode.PAUSED:
                raise Conflict("single steps are taken while paused", state=self._mode.value)
            self._steps += 1
            self._lock.notify_all()
        return self.status()

    def resolve(self, action: str) -> CellStatus:
        """The operator's answer to the prompt; Conflict when there is none or the twin must
        be reset first, InvalidInput for an answer the prompt does not offer."""
        with self._lock:
            prompt = self._prompt
            if prompt is None:
                raise Conflict("nothing to resolve", state=self._mode.value)
            if action not in prompt.actions:
                raise InvalidInput(f"{prompt.code}: answer one of {', '.join(prompt.actions)}")
            snapshot = self.twin.snapshot()
            if action != "abort" and snapshot is not None and \
                    snapshot.lifecycle in (Lifecycle.FAULT, Lifecycle.ESTOP):
                raise Conflict(f"the twin is {snapshot.lifecycle.value}: acknowledge and reset "
                               f"it first", state=snapshot.lifecycle.value)
            self._answer = action
            self._lock.notify_all()
        return self.status()

    def close(self) -> None:
        with self._lock:
            self._closing = True
            self._lock.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=10)

    def on_change(self, callback: Callable[[CellStatus], None]) -> None:
        self._listeners.append(callback)

    def status(self) -> CellStatus:
        stacks = self.ledger.rack_stacks()
        racks = []
        for rack in self.layout.racks:
            for i in range(len(rack.slots)):
                count, height = stacks.get((rack.name, i), (0, 0.0))
                racks.append(RackSlot(rack.name, i, count, rack.capacity, height))
        with self._lock:
            running = self._ran_s + (time.monotonic() - self._run_started
                                     if self._run_started is not None else 0.0)
            rate = 60.0 * self._cycles / running if self._cycles and running > 0 else None
            return CellStatus(self._mode, self._phase, self._piece, self._prompt, self._cycles,
                              self.ledger.metrics(), tuple(racks), self._message, running,
                              rate)

    # -- the thread ------------------------------------------------------------------------------

    def _publish(self) -> None:
        if self._listeners:
            status = self.status()
            for callback in self._listeners:
                callback(status)

    def _main(self) -> None:
        try:
            self._reconcile()
            self.twin.conveyor(Belt.INDEX).result(5)
            while True:
                with self._lock:
                    if self._closing:
                        return
                    if self._mode == Mode.STOPPING:
                        self._mode = Mode.STOPPED
                    if self._mode == Mode.STOPPED:
                        self._phase, self._piece = Phase.IDLE, None
                        break
                self._publish()
                try:
                    self._cycle()
                    self._job_end()
                except _Abort:
                    with self._lock:
                        self._mode = Mode.STOPPED
                        self._message = "closed" if self._closing else "aborted by the operator"
                except _Stopped:
                    pass
        except StorageError as exc:
            # the belt stops, the cup keeps what it holds, the operator is told: start()
            # refuses until the record can be written and the cup is empty
            kept = self._piece
            with self._lock:
                self._mode = Mode.STOPPED
                self._message = (f"stopped: {exc}" + (f"; piece {kept['id']} was in hand "
                                 f"during {self._phase.value}" if kept else ""))
            with contextlib.suppress(ArmtwinError):
                self.twin.raise_fault("CELL_RECORD_FAILED", {"reason": exc.reason or str(exc)}
                                      ).result(5)
        except ArmtwinError as exc:
            with self._lock:
                self._mode, self._message = Mode.STOPPED, f"stopped: {exc}"
        except Exception as exc:  # a bug must not leave the cell "running" with no thread
            with self._lock:
                self._mode, self._message = Mode.STOPPED, f"stopped by an internal error: " \
                                                          f"{type(exc).__name__}: {exc}"
            raise
        finally:
            with self._lock:
                if self._run_started is not None:
                    self._ran_s += time.monotonic() - self._run_started
                    self._run_started = None
                self._phase, self._piece = Phase.IDLE, None
                if self._mode != Mode.STOPPED and not self._closing:
                    self._mode = Mode.STOPPED
            # if the twin is gone, its controller's watchdog stops the belt
            with contextlib.suppress(ArmtwinError):
                self.twin.conveyor(Belt.STOP).result(5)
            self._publish()

    def _enter(self, phase: Phase) -> None:
        """A phase boundary: honour pause and single steps; publish."""
        with self._lock:
            self._phase = phase
            while True:
                if self._closing:
                    raise _Abort()
                if self._mode != Mode.PAUSED:
                    break
                if self._steps > 0:
                    self._steps -= 1
                    break
                self._lock.wait(0.5)
        self._publish()

    def _ask(self, code: str, piece_id: int | None, message: str, actions: tuple[str, ...],
             details: dict[str, Any]) -> str:
        """Raise the cell fault, wait for the operator's answer, resolve the fault."""
        self.twin.raise_fault(code, details).result(5)
        with self._lock:
            before = self._mode if self._mode != Mode.OPERATOR else Mode.RUNNING
            self._prompt = Prompt(code, piece_id, message, actions)
            self._answer = None
            self._mode, self._message = Mode.OPERATOR, message
        self._publish()
        with self._lock:
            while self._answer is None and not self._closing:
                self._lock.wait(0.5)
            answer = self._answer or "abort"
            self._prompt, self._answer = None, None
            self._mode = before
            self._message = f"{code}: {answer}"
        self.twin.resolve_fault(code, answer).result(5)
        self._publish()
        if answer == "abort":
            raise _Abort()
        return answer

    # -- one cycle -------------------------------------------------------------------------------

    def _job_end(self) -> None:
        """Stop after this piece if it completed a job that says "stop" at its end."""
        piece = self._piece["id"] if self._piece else None
        jobs = self.ledger.stopping_jobs(piece) if piece is not None else []
        if jobs:
            with self._lock:
                if self._mode in (Mode.RUNNING, Mode.PAUSED, Mode.STOPPING):
                    self._mode = Mode.STOPPING
                    self._message = f"job {', '.join(jobs)} complete: the cell stops"

    def _cycle(self) -> None:
        part = self._wait_part()
        s = self.settings
        record = self.ledger.enter(part.part_id, part.kind.value, part.size)
        if record["status"] == "failed":  # a dropped piece back at the station: again
            record = self.ledger.update(part.part_id, status="in_cell", finished=None)
        sorted_as, flags = sort_piece(part, record.get("expected"))
        record = self.ledger.update(part.part_id, sorted_as=sorted_as, flags=",".join(flags))
        with self._lock:
            self._piece = record
        started = time.monotonic()
        destination = self._destination(sorted_as, part)
        grip = self._pick(part)
        if grip is None:
            return  # flushed, missing or skipped: accounted for already
        thickness, compression, peak, attempts, off_centre = grip
        self.ledger.update(part.part_id, thickness=thickness, peak_force=peak,
                           attempts=attempts, retries=attempts - 1)
        (x, y), surface = destination.spot, destination.surface
        place_z = surface + s.place_gap + thickness - compression
        travel = self._travel_z(thickness)
        above = (x, y, max(travel, place_z + 0.04))
        # the piece hangs off the cup's axis by how far beside its centre it was gripped
        payload = Payload(part.size / math.sqrt(2.0) + off_centre, thickness, -compression)
        self._enter(Phase.LIFT)
        here = self._lip()
        # the lift and the place are vertical lines that start (end) with the piece on its
        # surface: the shadow checks the held piece on the transfer between them
        if not self._carry(part, "the lift", lambda: self._line((here[0], here[1], travel))):
            return
        self._enter(Phase.TRANSFER)
        if not self._carry(part, "the transfer", lambda: self._transfer(above, payload)):
            return
        self._enter(Phase.PLACE)
        # down fast to just above the release height, the rest guarded: a piece that meets
        # the surface early (a stack higher than recorded) stops at the touch force
        if not self._carry(part, "the place",
                           lambda: self._line((x, y, place_z + s.place_guarded))):
            return
        if not self._carry(part, "the place", lambda: self._line(
                (x, y, place_z), s.touch_speed, guard=s.touch_force)):
            return
        self._enter(Phase.RELEASE)
        self._release()
        self._enter(Phase.RETREAT)
        self._line(above)
        record = self.ledger.update(
            part.part_id, status="placed" if destination.rack is None else "scrapped",
            destination=destination.name, rack=destination.rack, slot=destination.slot,
            cycle_time=time.monotonic() - started)
        with self._lock:
            self._cycles += 1
            self._piece = record
        self._publish()

    def _travel_z(self, thickness: float) -> float:
        """The lip's height for moves between stations: transfer_z, or higher so that the
        held piece clears the tallest scrap stack in the racks by 30 mm."""
        stacks = self.ledger.rack_stacks()
        tops = [rack.box.top + stacks.get((rack.name, i), (0, 0.0))[1]
                for rack in self.layout.racks for i in range(len(rack.slots))]
        return max([self.settings.transfer_z] + [top + thickness + 0.03 for top in tops])

    def _reconcile(self) -> None:
        """Before the first cycle: every piece still recorded as in the cell (the last run
        ended in a crash, a kill or an abort) is the operator's to account for: still on the
        line (continue) or taken out (scrap: recorded as failed)."""
        for record in self.ledger.history(limit=1000, status="in_cell"):
            piece = record["id"]
            answer = self._ask("PIECE_UNACCOUNTED", piece, f"piece {piece} was in the cell "
                               f"when it last stopped: is it still on the line (continue) or "
                               f"was it taken out (scrap)?", ("continue", "scrap", "abort"),
                               {"part_id": piece})
            if answer == "scrap":
                self.ledger.update(piece, status="failed", reason="unaccounted for after a "
                                   "restart: taken out of the cell (operator)")

    def _wait_part(self) -> PieceReport:
        """The next piece the station's vision reports. One recorded as done already (the
        line's numbering restarted, or a piece came back) is the operator's call once it has
        lain there for REPEATED_AFTER_S: a new piece with that id (retry), into the reject
        chute (scrap), or abort."""
        self._enter(Phase.WAIT_PART)
        known_since: tuple[int, float] | None = None
        while True:
            with self._lock:
                if self._closing:
                    raise _Abort()
                if self._mode == Mode.STOPPING:
                    self._mode = Mode.STOPPED
                    raise _Stopped()
            snapshot = self.twin.snapshot()
            part = snapshot.part if snapshot is not None else None
            if part is not None:
                try:
                    status = self.ledger.piece(part.part_id)["status"]
                except InvalidInput:
                    status = "new"
                if status in ("new", "in_cell", "failed"):
                    return part
                now = time.monotonic()
                if known_since is None or known_since[0] != part.part_id:
                    known_since = (part.part_id, now)
                elif now - known_since[1] > REPEATED_AFTER_S:
                    answer = self._ask(
                        "PIECE_REPEATED", part.part_id, f"piece {part.part_id} at the station "
                        f"is recorded as {status} already: a new piece with that id (retry), "
                        f"into the reject chute (scrap), or abort?", ("retry", "scrap", "abort"),
                        {"part_id": part.part_id, "status": status})
                    note = f"id reused: an earlier piece {part.part_id} was {status}"
                    if answer == "scrap":
                        self._flush(part, note, 0, 0.0)
                        known_since = None
                        continue
                    self.ledger.update(part.part_id, status="in_cell", finished=None,
                                       reason=note, destination="", rack=None, slot=None,
                                       cycle_time=None)
                    return part
            time.sleep(0.02)

    def _destination(self, sorted_as: str, part: PieceReport) -> Destination:
        """Where the piece goes (the output conveyor, or a scrap rack's slot); a full set of
        racks asks the operator to empty them first."""
        if sorted_as == "blank":
            return Destination(None, None, self.layout.output.spot, self.layout.output.box.top)
        while True:
            stacks = self.ledger.rack_stacks()
            for rack in self.layout.racks:
                for i, spot in enumerate(rack.slots):
                    count, height = stacks.get((rack.name, i), (0, 0.0))
                    if count < rack.capacity:
                        return Destination(rack.name, i, spot, rack.box.top + height)
            capacity = sum(r.capacity * len(r.slots) for r in self.layout.racks)
            self._ask("RACK_FULL", part.part_id, f"every scrap rack slot is full ({capacity} "
                      "pieces): empty the racks", ("emptied", "abort"),
                      {"capacity": capacity})
            self.ledger.empty_racks()
            if self.on_racks_emptied is not None:
                self.on_racks_emptied()

    # -- picking ---------------------------------------------------------------------------------

    def _pick(self, part: PieceReport) -> tuple[float, float, float, int, float] | None:
        """Approach, descend to touch, grip; retries, then the operator. Returns (thickness,
        bellows compression, peak force, attempts, grip point's distance from the piece's
        centre) once held, None if the piece went elsewhere (flushed, missing)."""
        s, belt = self.settings, self.layout.belt
        attempts, peak, vacuum = 0, 0.0, 0.0
        while True:
            for x, y in search_points(part, self.layout.cup, self.settings.search_offset,
                                      self.settings.retries):
                attempts += 1
                self._enter(Phase.APPROACH)
                approach = (x, y, belt.top + s.approach_clearance)
                self._joint_to(approach)
                if not self._snapshot().part_present:
                    self._missing(part, attempts)
                    return None
                self._enter(Phase.DESCEND)
                touch = self._line((x, y, belt.top - s.overtravel), s.touch_speed,
                                   guard=s.touch_force)
                peak = max(peak, touch.peak_force_n)
                snapshot = self._snapshot()
                compression = snapshot.force_n / self.layout.cup.rate
                thickness = snapshot.tool[2] + compression - belt.top
                if touch.outcome != Outcome.TOUCHED or thickness < 0.001:
                    self._line(approach)
                    self._missing(part, attempts)
                    return None
                self._enter(Phase.GRIP)
                failed = self._grip()
                if failed is None:
                    return (thickness, compression, peak, attempts,
                            math.hypot(x - part.x, y - part.y))
                vacuum = failed
                self._line(approach)
            answer = self._ask(
                "PICK_FAILED", part.part_id, f"piece {part.part_id}: no seal after {attempts} "
                "attempts", ("retry", "scrap", "abort"),
                {"part_id": part.part_id, "attempts": attempts, "vacuum_kpa": vacuum})
            if answer == "scrap":
                self._flush(part, f"no seal after {attempts} attempts; flushed into the "
                                  "reject chute by the operator", attempts, peak)
                return None

    def _grip(self) -> float | None:
        """Suction on; None once held, else the vacuum reached (kPa), suction off again."""
        s = self.settings
        self.twin.suction(True).result(5)
        time.sleep(s.settle)
        try:
            self.twin.wait_for(lambda snap: snap.holding, s.grip_timeout)
            return None
        except LinkTimeout:
            vacuum = self._snapshot().vacuum_kpa
            self.twin.suction(False).result(5)
            self.twin.wait_for(lambda snap: snap.vacuum_kpa > -5.0, s.release_timeout + 1.0)
            return vacuum

    def _release(self) -> None:
        """Suction off; verified once the vacuum is above the released threshold."""
        s = self.settings
        self.twin.suction(False).result(5)
        self.twin.wait_for(lambda snap: snap.vacuum_kpa > s.released_kpa, s.release_timeout)
        time.sleep(s.settle)

    def _missing(self, part: PieceReport, attempts: int) -> None:
        self.ledger.update(part.part_id, status="failed", attempts=attempts,
                           reason="missing: no piece under the cup at the station")
        self._ask("PART_MISSING", part.part_id, f"piece {part.part_id} is not at the pick "
                  "station", ("continue", "abort"), {"part_id": part.part_id})

    def _flush(self, part: PieceReport, reason: str, attempts: int, peak: float) -> None:
        """Run the piece into the reject chute and account it as scrap there."""
        self.twin.conveyor(Belt.FLUSH).result(5)
        try:
            self.twin.wait_for(lambda snap: not snap.part_present, 10.0)
        finally:
            self.twin.conveyor(Belt.INDEX).result(5)
        self.ledger.update(part.part_id, status="scrapped", destination="reject chute",
                           reason=reason, attempts=attempts, retries=attempts - 1,
                           peak_force=peak)

    def _carry(self, part: PieceReport, phase: str, move: Callable[[], Any]) -> bool:
        """A move with the piece held; False when the piece was dropped (accounted for and
        resolved with the operator)."""
        failure: _MoveFailed | None = None
        try:
            move()
        except _MoveFailed as exc:
            failure = exc
        snapshot = self._snapshot()
        if snapshot.holding and failure is None:
            return True
        if snapshot.holding and failure is not None:
            raise failure
        self.ledger.update(part.part_id, status="failed",
                           reason=f"dropped during {phase} (vacuum {snapshot.vacuum_kpa:.1f} kPa)")
        self._ask("PART_DROPPED", part.part_id, f"piece {part.part_id} dropped during {phase}: "
                  "acknowledge and reset the twin, fix the vacuum, take the piece out of the "
                  "cell, then continue",
                  ("continue", "abort"),
                  {"part_id": part.part_id, "phase": phase, "vacuum_kpa": snapshot.vacuum_kpa})
        self.twin.suction(False).result(5)
        self._joint_to((*self._lip()[:2], self._travel_z(0.0)))
        return False

    # -- moves -----------------------------------------------------------------------------------

    def _snapshot(self) -> Snapshot:
        snapshot = self.twin.snapshot()
        if snapshot is None:
            raise Conflict("no state from the twin yet", state="disconnected")
        return snapshot

    def _lip(self) -> tuple[float, float, float]:
        x, y, z = self._snapshot().tool
        return (x, y, z)

    def _start(self) -> np.ndarray:
        """Where the next plan starts: the twin's hold point once the arm is at rest (after
        a fault's brake the arm may still be coming to a stop)."""
        try:
            snapshot = self.twin.wait_for(
                lambda snap: snap.lifecycle != Lifecycle.MOVING and
                max(abs(v) for v in snap.qd) < REST_RAD_S, 10.0)
        except LinkTimeout as exc:
            raise _MoveFailed(f"the arm did not come to rest: {exc}") from exc
        if snapshot.lifecycle != Lifecycle.ENABLED:
            raise _MoveFailed(f"the twin is {snapshot.lifecycle.value}")
        return np.array(snapshot.q_command)

    def _joint_to(self, point: tuple[float, float, float],
                  payload: Payload | None = None) -> MotionStatus:
        """The time-optimal joint move to the cup-down pose over `point` (m)."""
        s = self.settings

        def make(start: np.ndarray) -> JointTrajectory:
            goal = ik_closed_form(self.model, point, DOWN, near=start).joints
            return plan_joint(self.model, start, goal, s.profile, s.joint_duration)

        return self._moving(make, payload=payload)

    def _transfer(self, point: tuple[float, float, float], payload: Payload) -> MotionStatus:
        """The time-optimal joint move with the piece; if the shadow finds the piece would
        hit the cell, a spline through a pose pulled in towards the base instead."""
        try:
            return self._joint_to(point, payload)
        except _MoveFailed as exc:
            if not isinstance(exc.__cause__, TrajectoryRefused):
                raise

        def make(start: np.ndarray) -> JointTrajectory:
            goal = ik_closed_form(self.model, point, DOWN, near=start).joints
            middle = start + 0.5 * (goal - start)
            x, y, _ = tool_point(self.model, middle, check_limits=False)
            r = math.hypot(x, y)
            scale = min(1.0, self.settings.retract_radius / r) if r > 0 else 1.0
            pulled = (x * scale, y * scale, point[2])
            via = ik_closed_form(self.model, pulled, DOWN, near=middle).joints
            return plan_waypoints(self.model, np.array([start, via, goal]))

        return self._moving(make, payload=payload)

    def _line(self, point: tuple[float, float, float], speed: float | None = None,
              guard: float | None = None, payload: Payload | None = None) -> MotionStatus:
        """A straight line of the lip to `point`, cup down: minimum time, or at a constant
        `speed` (m/s) for a guarded descent."""
        fixed = self.settings.line_duration

        def make(start: np.ndarray) -> JointTrajectory | None:
            if abs(tool_pitch(self.model, start, check_limits=False) - DOWN) > PITCH_SLACK:
                # stopped off cup-down (a joint-space brake after a fault): square up first
                self._joint_to(tuple(tool_point(self.model, start, check_limits=False)))
                start = self._start()
            here = tuple(tool_point(self.model, start, check_limits=False))
            length = math.dist(here, point)
            if length < 1e-4:
                return None
            if speed is None:
                return plan_line(self.model, here, point, DOWN, self.settings.line_timing,
                                 fixed, near=start)
            return plan_line(self.model, here, point, DOWN, "constant",
                             fixed or length / speed, near=start)

        return self._moving(make, guard, payload)

    def _moving(self, make: Callable[[np.ndarray], JointTrajectory | None],
                guard: float | None = None, payload: Payload | None = None) -> MotionStatus:
        """Plan a move from where the arm holds now and run it. When the twin faults on the
        way (a following error, say), the operator is asked to acknowledge and reset it and
        the move is planned again from where the arm stopped; a refused plan and a lost
        vacuum go to the caller (they need another way, or the piece is gone)."""
        while True:
            try:
                plan = make(self._start())
                if plan is None:
                    return MotionStatus(0, "line", 0.0, 0.0, Outcome.SUCCEEDED, "already there", ())
                return self._run(plan, guard, payload)
            except _MoveFailed as exc:
                snapshot = self._snapshot()
                if isinstance(exc.__cause__, TrajectoryRefused) or any(
                        f.code == "VACUUM_LOST" for f in snapshot.faults):
                    raise
                piece = self._piece["id"] if self._piece else None
                pressing = any(f.code == "OVERFORCE" and f.condition_active
                               for f in snapshot.faults)
                self._ask("MOTION_FAILED", piece, f"a move failed ({exc}): acknowledge"
                          + (", jog the arm off what it presses on (allowed in fault)," if
                             pressing else " and") + " reset the twin, then retry",
                          ("retry", "abort"), {"reason": str(exc)})
                if self._snapshot().lifecycle == Lifecycle.CONNECTED:
                    self.twin.enable().result(5)

    def _run(self, plan: JointTrajectory, guard: float | None = None,
             payload: Payload | None = None) -> MotionStatus:
        try:
            motion_id = self.twin.execute(plan, guard_n=guard, payload=payload).result(5)
            status = self.twin.wait_motion(motion_id, plan.duration + 10.0)
        except ArmtwinError as exc:
            raise _MoveFailed(str(exc)) from exc
        if status.outcome not in (Outcome.SUCCEEDED, Outcome.TOUCHED):
            raise _MoveFailed(f"motion {motion_id} {status.outcome}: {status.reason}")
        return status


class _MoveFailed(ArmtwinError):
    """A move did not complete (the twin faulted, refused it or stopped it)."""
