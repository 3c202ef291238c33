"""Every branch of the cell's cycle and every operator prompt, on a fake twin (tests/
fake_twin.py: the real command API and shadow checks, a kinematic arm and line) and a real
SQLite ledger: seconds, where the emulator runs (tests/test_cell.py) take minutes.

Heights are checked against the layout's own numbers, the search points against
`search_points`, the measured thickness against the piece's true one."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from twin.arm.ik import ik_closed_form
from twin.arm.kinematics import tool_point
from twin.arm.trajectory import JerkChain
from twin.cell.decisions import search_points
from twin.cell.ledger import Ledger
from twin.cell.mover import DOWN
from twin.cell.sequencer import Cell
from twin.cell.settings import CellSettings
from twin.cell.status import Phase, RunState
from twin.clock import VIRTUAL_EPOCH, VirtualClock
from twin.errors import Conflict, InvalidInput
from twin.layout import load_layout
from twin.sync.commands import EnableDrives, RaiseFault, RunPlan, SetBelt, SetSuction
from twin.sync.lifecycle import Lifecycle
from twin.sync.station import Belt, Marking, PieceReport

from . import fake_twin
from .fake_twin import FakeTwin, Piece

pytestmark = pytest.mark.lockstep  # virtual time only: make test runs two at a time

#: quick vacuum timings: a failed grip costs 60 ms here, not 0.7 s
QUICK = CellSettings(settle=0.01, grip_timeout=0.05, release_timeout=0.2)


class Bench:
    """A cell on a fake twin; `phases` records every phase the cell entered."""

    def __init__(self, tmp_path, model, settings: CellSettings = QUICK, layout=None) -> None:
        self.layout = layout or load_layout()
        x, y = self.layout.input.spot
        q0 = ik_closed_form(model, (x, y, self.layout.belt.top + 0.1), DOWN).joints
        self.clock = VirtualClock()  # the cell and the fake twin in lockstep on it
        self.twin = FakeTwin(model, self.layout, q0, self.clock)
        self.ledger = Ledger(tmp_path / "cell.db", self.clock)
        self.cell = Cell(self.twin, self.ledger, settings, on_racks_emptied=self.emptied)
        self.racks_emptied = 0
        self.phases: list[Phase] = []
        self.cell.on_change(self._seen)

    def _seen(self, status) -> None:
        if not self.phases or self.phases[-1] != status.phase:
            self.phases.append(status.phase)

    def emptied(self) -> None:
        self.racks_emptied += 1

    def until(self, predicate, timeout: float = 10.0, what: str = "") -> None:
        deadline = self.clock.now() + timeout
        while not predicate():
            if self.clock.now() > deadline:
                status = self.cell.status()
                raise AssertionError(f"timed out waiting for {what}: cell {status.run_state} "
                                     f"{status.phase} {status.message!r}")
            self.clock.sleep(0.005)

    def prompt(self, code: str):
        self.until(lambda: (p := self.cell.status().prompt) is not None and p.code == code,
                   what=f"the {code} prompt")
        return self.cell.status().prompt

    def done(self, count: int) -> None:
        def finished() -> bool:
            counts = self.ledger.counts()
            return counts.get("placed", 0) + counts.get("scrapped", 0) + \
                counts.get("failed", 0) >= count
        self.until(finished, what=f"{count} pieces done")

    def plans(self) -> list[RunPlan]:
        return [c for c in self.twin.commands if isinstance(c, RunPlan)]

    def end_point(self, plan: RunPlan) -> np.ndarray:
        return tool_point(self.twin.model, plan.trajectory.evaluate(
            np.array([plan.trajectory.duration]))[0][0], check_limits=False)

    def close(self) -> None:
        self.cell.close()
        self.ledger.close()


@pytest.fixture
def bench(tmp_path, model):
    made = Bench(tmp_path, model)
    yield made
    made.close()


def test_the_cell_on_a_virtual_clock_runs_the_same_every_time(tmp_path, model):
    """The cell and the fake twin in lockstep: the same pieces give the same commands, the
    same record to the microsecond and the same time taken, run after run."""
    def run(folder: str) -> tuple[list[str], list[tuple], float]:
        bench = Bench(tmp_path / folder, model)
        try:
            bench.twin.feed(Piece(1, Marking.BLANK), Piece(2, Marking.SCRAP, seals=[False, True]),
                            Piece(3, Marking.BLANK, thickness=0.015), Piece(4, Marking.SCRAP))
            bench.cell.start()
            bench.done(4)
            rows = [(p.id, p.status, p.destination, p.attempts, p.entered, p.finished,
                     p.cycle_time) for p in bench.ledger.history()]
            return [repr(c) for c in bench.twin.commands], rows, bench.clock.now()
        finally:
            bench.close()

    first = run("a")
    assert len(first[1]) == 4 and first[1][0][4] >= VIRTUAL_EPOCH  # dated on its own clock
    assert sum(row[3] for row in first[1]) == 5  # piece 2 sealed at the second try
    assert run("b") == first


def test_a_blank_goes_to_the_output_and_scrap_to_a_rack_slot(bench):
    bench.twin.feed(Piece(1, Marking.BLANK, thickness=0.012), Piece(2, Marking.SCRAP))
    bench.cell.start()
    bench.done(2)
    blank, scrap = bench.ledger.piece(1), bench.ledger.piece(2)
    assert (blank.status, blank.destination) == ("placed", "output")
    assert (scrap.status, scrap.destination) == ("scrapped", "scrap-A:0")
    # the touch measured the piece: its thickness to the fake's 2 ms sampling of a 40 mm/s
    # descent (0.08 mm)
    assert blank.thickness == pytest.approx(0.012, abs=1e-4)
    assert bench.phases[1:9] == [Phase.WAIT_PART, Phase.APPROACH, Phase.DESCEND, Phase.GRIP,
                                 Phase.LIFT, Phase.TRANSFER, Phase.PLACE, Phase.RELEASE]
    bench.until(lambda: bench.phases[-2:] == [Phase.RETREAT, Phase.WAIT_PART],
                what="the last piece's retreat, with no next piece there")
    # the transfers were sweeps; so was the second approach if the second piece lay at the
    # station by the time the first was released (the retreat its first leg), else the
    # retreat came first
    sweeps = [p for p in bench.plans() if isinstance(p.trajectory, JerkChain)
              and len(p.trajectory.segments) >= 3]
    blended = bench.phases[9] == Phase.WAIT_PART
    assert bench.phases[9] in (Phase.WAIT_PART, Phase.RETREAT)
    assert len(sweeps) == (3 if blended else 2)
    # the blank's place ends where the layout says: the output's top + the gap + the piece,
    # less the bellows' compression at the touch force
    s, layout = QUICK, bench.layout
    guarded = [p for p in bench.plans() if p.guard_n is not None]
    assert [p.guard_n for p in guarded] == [s.touch_force] * 4  # descent, place; twice
    place = bench.end_point(guarded[1])
    compression = s.touch_force / layout.cup.rate
    assert place[2] == pytest.approx(layout.output.box.top + s.place_gap + blank.thickness
                                     - compression, abs=1e-6)
    assert place[:2] == pytest.approx(layout.output.spot, abs=1e-6)
    suction = [c.on for c in bench.twin.commands if isinstance(c, SetSuction)]
    assert suction == [True, False] * 2  # on at rest on the piece, off to release it
    # the descent: fast to just above the thickest piece, then guarded
    commands = bench.twin.commands
    for k in (commands.index(guarded[0]), commands.index(guarded[2])):
        fast = commands[k - 1]
        assert isinstance(fast, RunPlan) and fast.guard_n is None
        assert bench.end_point(fast)[2] == pytest.approx(
            layout.belt.top + s.thickest + s.touch_margin, abs=1e-9)
    status = bench.cell.status()
    assert status.cycles == 2 and status.run_state == RunState.RUNNING
    assert [(r.rack, r.slot, r.pieces) for r in status.racks][:2] == [("scrap-A", 0, 1),
                                                                      ("scrap-A", 1, 0)]


def test_a_pick_that_does_not_seal_searches_beside_it_then_asks(bench):
    settings = QUICK
    bench.twin.feed(Piece(1, seals=[False] * (settings.retries + 1) + [True]))
    bench.cell.start()
    prompt = bench.prompt("PICK_FAILED")
    assert prompt.actions == ("retry", "scrap", "abort") and prompt.piece_id == 1
    assert bench.twin.faults.present("PICK_FAILED")
    x, y = bench.layout.input.spot
    report = PieceReport(1, Marking.BLANK, 0.08, x, y, 0.0)
    expected = search_points(report, bench.layout.cup, settings.search_offset,
                             settings.retries)
    descents = [bench.end_point(p) for p in bench.plans() if p.guard_n is not None]
    assert len(descents) == settings.retries + 1
    for (ex, ey), point in zip(expected, descents, strict=True):
        assert point[:2] == pytest.approx((ex, ey), abs=1e-6)
    assert len({(round(px, 6), round(py, 6)) for px, py in expected}) == len(expected)
    answered = bench.cell.resolve("retry")  # the state after the answer, not before it
    assert answered.prompt is None and answered.run_state.value == "running", answered
    bench.done(1)
    piece = bench.ledger.piece(1)
    assert (piece.status, piece.attempts) == ("placed", settings.retries + 2)
    assert not bench.twin.faults.present("PICK_FAILED")  # the answer resolved it


def test_an_unsealable_piece_is_flushed_into_the_reject_chute(bench):
    bench.twin.feed(Piece(1, seals=[False]), Piece(2))
    bench.cell.start()
    bench.prompt("PICK_FAILED")
    bench.cell.resolve("scrap")
    bench.done(2)
    piece = bench.ledger.piece(1)
    assert (piece.status, piece.destination) == ("scrapped", "reject chute")
    belts = [c.belt for c in bench.twin.commands if isinstance(c, SetBelt)]
    assert belts[:3] == [Belt.INDEX, Belt.FLUSH, Belt.INDEX]
    assert bench.ledger.piece(2).status == "placed"


def test_a_piece_gone_from_the_station_is_the_operators_to_confirm(bench):
    bench.twin.feed(Piece(1, vanishes=True), Piece(2))
    bench.cell.start()
    assert bench.prompt("PART_MISSING").actions == ("continue", "abort")
    bench.cell.resolve("continue")
    bench.done(2)
    piece = bench.ledger.piece(1)
    assert piece.status == "failed" and piece.reason.startswith("missing")
    assert not any(p.guard_n for p in bench.plans()[:1])  # no descent onto nothing


def test_a_piece_dropped_on_the_way_waits_for_a_reset_and_the_operator(bench):
    bench.twin.feed(Piece(1, drops_on_move=2), Piece(2))
    bench.cell.start()
    prompt = bench.prompt("PART_DROPPED")
    assert "the transfer" in prompt.message
    with pytest.raises(Conflict, match="reset"):  # the twin's VACUUM_LOST is latched
        bench.cell.resolve("continue")
    bench.twin.reset()
    bench.cell.resolve("continue")
    bench.done(2)
    piece = bench.ledger.piece(1)
    assert piece.status == "failed" and "dropped during the transfer" in piece.reason
    assert bench.ledger.piece(2).status == "placed"


def test_a_failed_motion_is_reset_by_the_operator_and_planned_again(bench):
    bench.twin.fail_next_motion = "FOLLOWING_ERROR"
    bench.twin.feed(Piece(1))
    bench.cell.start()
    prompt = bench.prompt("MOTION_FAILED")
    assert "aborted" in prompt.message and prompt.actions == ("retry", "abort")
    with pytest.raises(Conflict):
        bench.cell.resolve("retry")
    bench.twin.reset()
    bench.cell.resolve("retry")
    bench.done(1)
    assert bench.ledger.piece(1).status == "placed"
    # the retried approach starts where the failed one stopped, half way
    first, second = bench.plans()[:2]
    start = second.trajectory.evaluate(np.array([0.0]))[0][0]
    assert start == pytest.approx(first.trajectory.evaluate(
        np.array([first.trajectory.duration / 2]))[0][0], abs=0.02)


@pytest.mark.parametrize("arrival_s, blended", [(0.0, True), (0.5, False)])
def test_the_retreat_is_the_next_approach_when_the_next_piece_is_there(
        bench, monkeypatch, arrival_s, blended):
    """With the next piece at the station by the time a piece is released, the arm leaves
    through the next approach's sweep (no retreat of its own); with the station still empty
    then, it retreats to the travel height first and the approach is a joint move."""
    monkeypatch.setattr(fake_twin, "ARRIVAL_S", arrival_s)
    bench.twin.feed(Piece(1, Marking.BLANK), Piece(2, Marking.BLANK))
    bench.cell.start()
    bench.done(2)
    bench.until(lambda: bench.phases[-2:] == [Phase.RETREAT, Phase.WAIT_PART],
                what="the last piece's retreat")
    first = bench.phases.index(Phase.RELEASE)
    assert bench.phases[first + 1] == (Phase.WAIT_PART if blended else Phase.RETREAT)
    approaches = [p for p in bench.plans() if isinstance(p.trajectory, JerkChain)
                  and len(p.trajectory.segments) == 4]  # up, over, across, down
    assert len(approaches) == (1 if blended else 0)
    if blended:  # it starts where the first piece was let go and ends where the guard starts
        start = tool_point(bench.twin.model, approaches[0].trajectory.evaluate(
            np.array([0.0]))[0][0], check_limits=False)
        assert start[:2] == pytest.approx(bench.layout.output.spot, abs=1e-6)
        assert bench.end_point(approaches[0])[2] == pytest.approx(
            bench.layout.belt.top + QUICK.thickest + QUICK.touch_margin, abs=1e-9)


def test_the_arm_retreats_before_the_operator_is_asked_to_empty_the_racks(bench, monkeypatch):
    """The last free slot takes a piece; the next scrap finds every slot full: the arm has
    left the racks (up at the travel height) before RACK_FULL is asked, though the next
    piece lay at the station already."""
    monkeypatch.setattr(fake_twin, "ARRIVAL_S", 0.0)
    layout = bench.layout
    piece = 100
    for rack in layout.racks:
        for slot in range(len(rack.slots)):
            for _ in range(rack.capacity - (1 if (rack, slot) == (layout.racks[-1], 1) else 0)):
                piece += 1
                bench.ledger.enter(piece, "scrap", 0.08)
                bench.ledger.update(piece, status="scrapped", rack=rack.name, slot=slot,
                                    destination=f"{rack.name}:{slot}", thickness=0.005)
    bench.twin.feed(Piece(1, Marking.SCRAP), Piece(2, Marking.SCRAP))
    bench.cell.start()
    bench.prompt("RACK_FULL")
    assert bench.ledger.piece(1).destination == f"{layout.racks[-1].name}:1"
    lip = tool_point(bench.twin.model, bench.twin.q, check_limits=False)
    travel = max(QUICK.transfer_z, layout.racks[-1].box.top + 6 * 0.005 + 0.03)
    assert lip[2] >= travel - 1e-3, lip
    assert Phase.RETREAT in bench.phases
    bench.cell.resolve("abort")


def test_a_sweep_that_would_pass_low_beside_a_stack_goes_the_way_with_stops(bench):
    """The shadow does not know the stacks: the cell checks each sweep's path against them.
    With 100 mm of scrap on slot A:1, a sweep to A:0 beside it would come down within reach
    of that stack, so the piece goes up to the travel height, across and down instead."""
    rack = bench.layout.racks[0]
    for k in range(5):
        bench.ledger.enter(900 + k, "scrap", 0.08)
        bench.ledger.update(900 + k, status="scrapped", rack=rack.name, slot=1,
                            destination=f"{rack.name}:1", thickness=0.02)
    bench.twin.feed(Piece(1, Marking.SCRAP, thickness=0.012))
    bench.cell.start()
    bench.done(6)  # (the five stacked already count)
    assert bench.ledger.piece(1).destination == f"{rack.name}:0"
    sweeps = [p for p in bench.plans() if isinstance(p.trajectory, JerkChain)
              and len(p.trajectory.segments) >= 3]
    assert sweeps == []
    travel = rack.box.top + 0.1 + 0.012 + 0.03  # 30 mm over the tallest stack, piece held
    ends = [bench.end_point(p) for p in bench.plans()]
    assert any(e[:2] == pytest.approx(rack.slots[0], abs=1e-6)
               and e[2] == pytest.approx(travel, abs=1e-3) for e in ends), ends


def test_full_racks_wait_until_the_operator_empties_them(bench):
    layout = bench.layout
    slots = [(r.name, i, r.capacity) for r in layout.racks for i in range(len(r.slots))]
    piece = 100
    for rack, slot, capacity in slots:
        for _ in range(capacity):
            piece += 1
            bench.ledger.enter(piece, "scrap", 0.08)
            bench.ledger.update(piece, status="scrapped", rack=rack, slot=slot,
                                destination=f"{rack}:{slot}", thickness=0.01)
    bench.twin.feed(Piece(1, Marking.SCRAP))
    bench.cell.start()
    prompt = bench.prompt("RACK_FULL")
    assert prompt.actions == ("emptied", "abort") and "24 pieces" in prompt.message
    assert not bench.plans()  # nothing moves before there is somewhere to put the piece
    bench.cell.resolve("emptied")
    bench.done(piece - 100 + 1)
    assert bench.racks_emptied == 1
    assert bench.ledger.piece(1).destination == "scrap-A:0"


def test_a_known_id_at_the_station_is_asked_about(bench):
    bench.ledger.enter(7, "blank", 0.08)
    bench.ledger.update(7, status="placed", destination="output")
    bench.twin.feed(Piece(7))
    bench.cell.start()
    prompt = bench.prompt("PIECE_REPEATED")
    assert "recorded as placed" in prompt.message
    assert not bench.plans()
    bench.cell.resolve("retry")  # a new piece that reuses the id
    bench.until(lambda: bench.cell.status().cycles == 1, what="the piece placed")
    record = bench.ledger.piece(7)
    assert record.status == "placed" and "id reused" in record.reason
    assert not bench.twin.faults.active()  # the answer resolved PIECE_REPEATED
    earlier, = [p for p in bench.ledger.history() if p.id == 7 and p.record != record.record]
    assert earlier.status == "placed" and earlier.reason == ""  # its record kept
    assert bench.ledger.counts()["placed"] == 2  # as many as the line delivered


def test_pieces_left_in_the_cell_are_accounted_for_before_the_first_cycle(bench):
    bench.ledger.enter(5, "blank", 0.08)  # in_cell: the last run crashed with it
    bench.twin.feed(Piece(6))
    bench.cell.start()
    assert bench.prompt("PIECE_UNACCOUNTED").piece_id == 5
    assert not any(isinstance(c, SetBelt) for c in bench.twin.commands)  # belt still
    assert bench.twin.faults.present("PIECE_UNACCOUNTED")
    bench.cell.resolve("scrap")  # the operator took it out
    bench.done(2)
    assert bench.ledger.piece(5).status == "failed"
    assert "taken out" in bench.ledger.piece(5).reason


def test_abort_stops_the_cell_and_the_belt(bench):
    bench.twin.feed(Piece(1, seals=[False]))
    bench.cell.start()
    bench.prompt("PICK_FAILED")
    bench.cell.resolve("abort")
    bench.until(lambda: bench.cell.status().run_state == RunState.STOPPED, what="stopped")
    bench.until(lambda: isinstance(bench.twin.commands[-1], SetBelt))
    assert bench.twin.commands[-1] == SetBelt(Belt.STOP)
    assert bench.cell.status().message == "aborted by the operator"
    assert bench.ledger.piece(1).status == "in_cell"  # the next start asks about it


def test_pause_holds_at_a_phase_boundary_and_steps_one_phase_at_a_time(bench):
    bench.cell.start()
    bench.until(lambda: bench.cell.status().phase == Phase.WAIT_PART, what="waiting")
    bench.cell.pause()
    bench.twin.feed(Piece(1))
    bench.clock.sleep(0.2)
    assert not bench.plans()  # the piece waits: the cell is paused before the approach
    bench.until(lambda: bench.cell.status().phase == Phase.APPROACH, what="approach")
    bench.cell.step()  # the approach
    bench.until(lambda: bench.cell.status().phase == Phase.DESCEND, what="the descent")
    bench.clock.sleep(0.1)
    assert len(bench.plans()) == 1
    with pytest.raises(Conflict):
        bench.cell.start()
    bench.cell.resume()
    bench.done(1)
    assert bench.cell.status().run_state == RunState.RUNNING


def test_a_job_that_stops_at_its_end_stops_the_cell(bench):
    bench.ledger.submit_job("J1", [(1, "scrap")], at_end="stop")
    bench.twin.feed(Piece(1, Marking.BLANK), Piece(2))
    bench.cell.start()
    bench.until(lambda: bench.cell.status().run_state == RunState.STOPPED, what="stopped")
    piece = bench.ledger.piece(1)
    # the job's word beats the marking, flagged as a mismatch
    assert (piece.sorted_as, piece.flags, piece.status) == ("scrap", "mismatch", "scrapped")
    with pytest.raises(InvalidInput):  # the cell stopped before piece 2 entered it
        bench.ledger.piece(2)
    assert "job J1 complete" in bench.cell.status().message
    assert bench.cell.status().cycles == 1


def test_commands_in_the_wrong_state_are_refused_and_change_nothing(bench):
    cell, twin = bench.cell, bench.twin
    for refused in (cell.pause, cell.step, cell.resume, lambda: cell.resolve("retry")):
        with pytest.raises(Conflict):
            refused()
    assert cell.status().run_state == RunState.STOPPED and not twin.commands
    twin.lifecycle = Lifecycle.ESTOP
    twin.publish()
    with pytest.raises(Conflict, match="estop"):
        cell.start()  # a latched twin does not start the cell
    assert cell.status().run_state == RunState.STOPPED and not twin.commands
    twin.lifecycle, twin.suction_on = Lifecycle.CONNECTED, True
    twin.publish()
    with pytest.raises(Conflict, match="holds a piece"):
        cell.start()  # the cup is on: the operator sets the piece down first
    twin.suction_on, twin.homed = False, False
    twin.publish()
    with pytest.raises(Conflict, match="not homed"):
        cell.start()  # after power-up or a restart: the operator homes the arm first
    assert cell.status().run_state == RunState.STOPPED and not twin.commands
    twin.homed = True
    twin.publish()
    cell.start()  # enables the drives; no pieces: it waits at the station
    assert isinstance(twin.commands[0], EnableDrives)
    with pytest.raises(Conflict):
        cell.start()
    bench.until(lambda: cell.status().phase == Phase.WAIT_PART, what="waiting")
    cell.pause()
    assert cell.status().run_state == RunState.PAUSED
    cell.resume()
    cell.stop()  # waiting for a piece: stops at once
    bench.until(lambda: cell.status().run_state == RunState.STOPPED and cell.status().phase ==
                Phase.IDLE, what="stopped")
    assert twin.commands[-1] == SetBelt(Belt.STOP)


def test_a_job_sorts_against_the_marking_and_full_racks_are_emptied_once(tmp_path, model):
    """Racks of one piece per slot (4 slots), six pieces marked blank that the MES job calls
    scrap: every one goes to a rack, flagged as a mismatch, and the fifth waits for the
    operator to empty the racks (once)."""
    base = load_layout()
    small = dataclasses.replace(base, racks=tuple(dataclasses.replace(r, capacity=1)
                                                  for r in base.racks))
    bench = Bench(tmp_path, model, layout=small)
    try:
        bench.ledger.submit_job("MES-1", [(1001 + i, "scrap") for i in range(6)], at_end="stop")
        bench.twin.feed(*(Piece(1001 + i, Marking.BLANK) for i in range(6)))
        bench.cell.start()
        bench.prompt("RACK_FULL")
        assert bench.ledger.counts().get("scrapped") == 4
        bench.cell.resolve("emptied")
        bench.until(lambda: bench.cell.status().run_state == RunState.STOPPED, what="the job's end")
        job = bench.ledger.job("MES-1")
        assert job.complete and bench.racks_emptied == 1
        for piece in job.pieces:
            record = bench.ledger.piece(piece.id)
            assert (record.sorted_as, record.status) == ("scrap", "scrapped")
            assert "mismatch" in record.flags
        codes = [c.spec.code for c in bench.twin.commands if isinstance(c, RaiseFault)]
        assert codes == ["RACK_FULL"]
        # after emptying, the racks fill again from the first slot
        assert [bench.ledger.piece(1005 + i).destination for i in range(2)] == \
            ["scrap-A:0", "scrap-A:1"]
    finally:
        bench.close()
