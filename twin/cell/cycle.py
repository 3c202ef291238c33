"""One cycle of the cell per piece, as a state machine of phases:

    wait for a piece -> approach above it (time-optimal joint move) -> descend on a straight
    line until the load cell reads the touch force -> suction on -> verify held (after a
    settle time) -> lift on a line -> transfer (joint move) -> place: down on a line to the
    stack's height -> release and verify released -> retreat -> next

A pick that does not hold is retried beside the first point (a search pattern), then the
cell asks the operator (retry, scrap: flush the piece into the reject chute, abort). A full
rack, a piece gone from the station and a piece dropped on the way each raise their own
fault and wait for the operator. The phases' boundaries and the prompts are the Cell's
(sequencer.py); the moves the Mover's (mover.py); the decisions pure (decisions.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np

from ..errors import InvalidInput, LinkTimeout
from ..sim.shadow import Payload
from ..sync.monitor import Outcome
from ..sync.snapshot import Snapshot
from ..sync.station import Belt, PieceReport
from .decisions import (
    Destination,
    clear_of_stacks,
    destination,
    search_points,
    sort_piece,
    travel_z,
)
from .ledger import Ledger
from .mover import MoveFailed, Mover, Operator, Twin
from .piece import Piece
from .settings import CellSettings
from .status import Phase

#: a piece at the station that the record says is done already is asked about after it has
#: lain there this long (s): the vision repeats its report every 0.1 s
REPEATED_AFTER_S = 1.0
#: a touch's height is read once the arm is measured at rest (below this, rad/s) on fresh
#: feedback, waiting at most AT_REST_WAIT_S: a measurement that came late is moved on at its
#: velocity, and read just after the touch stopped the arm that put the tool up to 1.5 mm
#: low (a CI run's thickness, 13.5 mm for 15.0)
AT_REST_QD = 0.01
AT_REST_WAIT_S = 0.3


class Aborted(Exception):
    """The operator aborted: the cycle ends, the cell stops."""


class Stopped(Exception):
    """The cell was stopped while waiting for a piece."""


class Sequencer(Operator, Protocol):
    """What a cycle needs of the cell's operator side (the Cell is one)."""

    def enter(self, phase: Phase) -> None: ...
    def running(self) -> bool: ...
    def keep_waiting(self) -> None: ...
    def working_on(self, record: Piece) -> None: ...
    def placed(self, record: Piece) -> None: ...


class PieceCycle:
    """The cycle's steps, on the twin, the ledger and the cell's operator side."""

    def __init__(self, twin: Twin, ledger: Ledger, settings: CellSettings, mover: Mover,
                 cell: Sequencer, on_racks_emptied: Callable[[], None] | None = None) -> None:
        self.twin = twin
        self.clock = twin.settings.clock
        self.ledger = ledger
        self.settings = settings
        self.layout = twin.layout
        self.mover = mover
        self.cell = cell
        self.on_racks_emptied = on_racks_emptied
        #: the retreat a blended cycle left to the next approach: (the point just above the
        #: placed piece, the point over it at the travel height), or None
        self._exit: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None

    def run(self) -> None:
        """One piece: wait, sort, pick, carry, place, release, retreat."""
        part = self._wait_part()
        s = self.settings
        record = self.ledger.enter(part.part_id, part.kind.value, part.size)
        if record.status == "failed":  # a dropped piece back at the station: again
            record = self.ledger.update(part.part_id, status="in_cell", finished=None)
        sorted_as, flags = sort_piece(part, record.expected)
        record = self.ledger.update(part.part_id, sorted_as=sorted_as, flags=",".join(flags))
        self.cell.working_on(record)
        started = self.clock.now()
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
        self.cell.enter(Phase.LIFT)
        here = self.mover.lip()
        # the lift and the place are vertical lines that start (end) with the piece on its
        # surface: the shadow checks the held piece on the transfer between them (blended:
        # lifted lift_clearance, then one sweep to just above the release height)
        lifted = (here[0], here[1], min(travel, here[2] + s.lift_clearance)
                  if self._blends() else travel)
        if not self._carry(part, "the lift", lambda: self.mover.line(lifted)):
            return
        self.cell.enter(Phase.TRANSFER)
        over = (x, y, place_z + max(s.place_clearance, s.place_guarded))
        if not self._carry(part, "the transfer", lambda: self._transfer(
                above, over, (x, y, place_z + s.place_guarded), travel, payload)):
            return
        self.cell.enter(Phase.PLACE)
        # down fast to just above the release height, the rest guarded: a piece that meets
        # the surface early (a stack higher than recorded) stops at the touch force
        if not self._carry(part, "the place",
                           lambda: self.mover.line((x, y, place_z + s.place_guarded))):
            return
        if not self._carry(part, "the place", lambda: self.mover.line(
                (x, y, place_z), s.touch_speed, guard=s.touch_force)):
            return
        self.cell.enter(Phase.RELEASE)
        self._release()
        if self._blends():  # the retreat is the next approach's first leg (or leave())
            self._exit = ((x, y, place_z + s.place_clearance), above)
        else:
            self.cell.enter(Phase.RETREAT)
            self.mover.line(above)
        record = self.ledger.update(
            part.part_id, status="placed" if destination.rack is None else "scrapped",
            destination=destination.name, rack=destination.rack, slot=destination.slot,
            cycle_time=self.clock.now() - started)
        self.cell.placed(record)

    def _blends(self) -> bool:
        s = self.settings
        return s.blend and s.joint_duration is None and s.line_duration is None

    def _clear(self, payload: Payload | None) -> Callable[[np.ndarray], bool]:
        """The check of a sweep's path against the scrap stacks as they are now."""
        stacks = self.ledger.rack_stacks()
        below = payload.thickness + payload.top if payload is not None else 0.0
        held = payload.radius if payload is not None else self.layout.cup.radius
        reach = held + self.settings.widest / math.sqrt(2.0)
        return lambda path: clear_of_stacks(self.layout, stacks, path, below, reach)

    def _transfer(self, above: tuple[float, float, float], over: tuple[float, float, float],
                  end: tuple[float, float, float], travel: float, payload: Payload) -> None:
        """Carry the held piece to `end`, just above its release height: one sweep when
        blending, else (or when the sweep is refused or stopped) up to the travel height,
        the transfer to `above`, and down."""
        if self._blends():
            try:
                self.mover.sweep(None, over, end, travel, payload, self._clear(payload),
                                 skip_last=True)
                return
            except MoveFailed:
                if not self.mover.snapshot().holding:
                    raise  # dropped: the caller's to account for
        lip = self.mover.lip()
        if lip[2] < travel - 1e-3:
            self.mover.line((lip[0], lip[1], travel))
        self.mover.transfer(above, payload)
        self.mover.line(end)

    def leave(self, phase: bool = True) -> None:
        """The retreat a blended cycle left for the next approach, done now (as its own
        phase unless `phase` is False: the cell's thread ending): no next piece is there
        yet, the sweep was refused, or the cell pauses or stops."""
        if self._exit is not None:
            above = self._exit[1]
            self._exit = None
            if phase:
                self.cell.enter(Phase.RETREAT)
            self.mover.line(above)

    def _travel_z(self, thickness: float) -> float:
        return travel_z(self.layout, self.ledger.rack_stacks(), self.settings.transfer_z,
                        thickness)

    def reconcile(self) -> None:
        """Before the first cycle: every piece still recorded as in the cell (the last run
        ended in a crash, a kill or an abort) is the operator's to account for: still on the
        line (continue) or taken out (scrap: recorded as failed)."""
        self._exit = None  # a retreat left by an aborted run: the arm may have moved since
        for record in self.ledger.history(limit=1000, status="in_cell"):
            piece = record.id
            answer = self.cell.ask("PIECE_UNACCOUNTED", piece, f"piece {piece} was in the cell "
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
        if self._exit is not None and not (self.cell.running() and self._next_is_new()):
            self.leave()
        self.cell.enter(Phase.WAIT_PART)
        known_since: tuple[int, float] | None = None
        while True:
            self.cell.keep_waiting()
            snapshot = self.twin.snapshot()
            part = snapshot.part if snapshot is not None else None
            if part is not None:
                try:
                    status: str = self.ledger.piece(part.part_id).status
                except InvalidInput:
                    status = "new"
                if status in ("new", "in_cell", "failed"):
                    return part
                now = self.clock.now()
                if known_since is None or known_since[0] != part.part_id:
                    known_since = (part.part_id, now)
                elif now - known_since[1] > REPEATED_AFTER_S:
                    answer = self.cell.ask(
                        "PIECE_REPEATED", part.part_id, f"piece {part.part_id} at the station "
                        f"is recorded as {status} already: a new piece with that id (retry), "
                        f"into the reject chute (scrap), or abort?", ("retry", "scrap", "abort"),
                        {"part_id": part.part_id, "status": status})
                    note = f"id reused: an earlier piece {part.part_id} was {status}"
                    self.ledger.enter_again(part.part_id, part.kind.value, part.size, note)
                    if answer == "scrap":
                        self._flush(part, note, 0, 0.0)
                        known_since = None
                        continue
                    return part
            self.clock.sleep(0.02)

    def _next_is_new(self) -> bool:
        """A piece the record does not know lies at the station already."""
        snapshot = self.twin.snapshot()
        if snapshot is None or snapshot.part is None:
            return False
        try:
            self.ledger.piece(snapshot.part.part_id)
        except InvalidInput:
            return True
        return False

    def _destination(self, sorted_as: str, part: PieceReport) -> Destination:
        """Where the piece goes; a full set of racks asks the operator to empty them."""
        while True:
            chosen = destination(sorted_as, self.layout, self.ledger.rack_stacks())
            if chosen is not None:
                return chosen
            capacity = sum(r.capacity * len(r.slots) for r in self.layout.racks)
            self.leave()  # up and away from the racks before anyone reaches into them
            self.cell.ask("RACK_FULL", part.part_id, f"every scrap rack slot is full ({capacity} "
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
            for x, y in search_points(part, self.layout.cup, s.search_offset, s.retries):
                attempts += 1
                self.cell.enter(Phase.APPROACH)
                approach = (x, y, belt.top + s.approach_clearance)
                guarded_from = belt.top + s.thickest + s.touch_margin
                swept = self._approach(approach, (x, y, guarded_from))
                if not self.mover.snapshot().part_present:
                    if swept:
                        self.mover.line(approach)
                    self._missing(part, attempts)
                    return None
                self.cell.enter(Phase.DESCEND)
                if s.line_duration is None and guarded_from < approach[2]:
                    self.mover.line((x, y, guarded_from))  # nothing thicker lies there
                # (the suction comes on at rest only: sealing pulls the bellows down, and
                # with the arm still moving that pressed 30 N on the piece in a test)
                touch = self.mover.line((x, y, belt.top - s.overtravel), s.touch_speed,
                                        guard=s.touch_force)
                touched = touch is not None and touch.outcome == Outcome.TOUCHED
                peak = max(peak, touch.peak_force_n if touch is not None else 0.0)
                snapshot = self._at_rest()
                compression = snapshot.force_n / self.layout.cup.rate
                thickness = snapshot.tool[2] + compression - belt.top
                if not touched or thickness < 0.001:
                    self.mover.line(approach)
                    self._missing(part, attempts)
                    return None
                self.cell.enter(Phase.GRIP)
                failed = self._grip()
                if failed is None:
                    return (thickness, compression, peak, attempts,
                            math.hypot(x - part.x, y - part.y))
                vacuum = failed
                self.mover.line(approach)
            answer = self.cell.ask(
                "PICK_FAILED", part.part_id, f"piece {part.part_id}: no seal after {attempts} "
                "attempts", ("retry", "scrap", "abort"),
                {"part_id": part.part_id, "attempts": attempts, "vacuum_kpa": vacuum})
            if answer == "scrap":
                self._flush(part, f"no seal after {attempts} attempts; flushed into the "
                                  "reject chute by the operator", attempts, peak)
                return None

    def _approach(self, approach: tuple[float, float, float],
                  low: tuple[float, float, float]) -> bool:
        """Over the piece: swept from the last place through the travel height down to
        `low` (where the guarded descent starts) when the last cycle left its retreat for
        this (True), else the joint move to `approach` (after the retreat, if one is left:
        also when the sweep is refused or stopped)."""
        if self._exit is not None and low[2] < approach[2]:
            via = self._exit[0]
            try:
                self.mover.sweep(via, approach, low, self._travel_z(0.0), None,
                                 self._clear(None), skip_first=True)
                self._exit = None
                return True
            except MoveFailed:
                pass
        self.leave(phase=False)  # (part of the approach now)
        self.mover.joint_to(approach)
        return False

    def _at_rest(self) -> Snapshot:
        """The twin's state once the arm is measured at rest on fresh feedback (or after
        AT_REST_WAIT_S, as it is then)."""
        try:
            return self.twin.wait_for(lambda snap: not snap.stale and max(
                abs(v) for v in snap.qd) < AT_REST_QD, AT_REST_WAIT_S)
        except LinkTimeout:
            return self.mover.snapshot()

    def _grip(self) -> float | None:
        """Suction on; None once held, else the vacuum reached (kPa), suction off again."""
        s = self.settings
        self.clock.result(self.twin.suction(True), 5)
        self.clock.sleep(s.settle)
        try:
            self.twin.wait_for(lambda snap: snap.holding, s.grip_timeout)
            return None
        except LinkTimeout:
            vacuum = self.mover.snapshot().vacuum_kpa
            self.clock.result(self.twin.suction(False), 5)
            self.twin.wait_for(lambda snap: snap.vacuum_kpa > -5.0, s.release_timeout + 1.0)
            return vacuum

    def _release(self) -> None:
        """Suction off; verified once the vacuum is above the released threshold."""
        s = self.settings
        self.clock.result(self.twin.suction(False), 5)
        self.twin.wait_for(lambda snap: snap.vacuum_kpa > s.released_kpa, s.release_timeout)
        self.clock.sleep(s.settle)

    def _missing(self, part: PieceReport, attempts: int) -> None:
        self.ledger.update(part.part_id, status="failed", attempts=attempts,
                           reason="missing: no piece under the cup at the station")
        self.cell.ask("PART_MISSING", part.part_id, f"piece {part.part_id} is not at the pick "
                  "station", ("continue", "abort"), {"part_id": part.part_id})

    def _flush(self, part: PieceReport, reason: str, attempts: int, peak: float) -> None:
        """Run the piece into the reject chute and account it as scrap there."""
        self.clock.result(self.twin.conveyor(Belt.FLUSH), 5)
        try:
            self.twin.wait_for(lambda snap: not snap.part_present, 10.0)
        finally:
            self.clock.result(self.twin.conveyor(Belt.INDEX), 5)
        self.ledger.update(part.part_id, status="scrapped", destination="reject chute",
                           reason=reason, attempts=attempts, retries=attempts - 1,
                           peak_force=peak)

    def _carry(self, part: PieceReport, phase: str, move: Callable[[], Any]) -> bool:
        """A move with the piece held; False when the piece was dropped (accounted for and
        resolved with the operator)."""
        failure: MoveFailed | None = None
        try:
            move()
        except MoveFailed as exc:
            failure = exc
        snapshot = self.mover.snapshot()
        if snapshot.holding and failure is None:
            return True
        if snapshot.holding and failure is not None:
            raise failure
        self.ledger.update(part.part_id, status="failed",
                           reason=f"dropped during {phase} (vacuum {snapshot.vacuum_kpa:.1f} kPa)")
        self.cell.ask("PART_DROPPED", part.part_id, f"piece {part.part_id} dropped during {phase}: "
                  "acknowledge and reset the twin, fix the vacuum, take the piece out of the "
                  "cell, then continue",
                  ("continue", "abort"),
                  {"part_id": part.part_id, "phase": phase, "vacuum_kpa": snapshot.vacuum_kpa})
        self.clock.result(self.twin.suction(False), 5)
        self.mover.joint_to((*self.mover.lip()[:2], self._travel_z(0.0)))
        return False

    # -- moves -----------------------------------------------------------------------------------
