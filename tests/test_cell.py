"""The pick-and-place cell end to end: the emulator's line feeds pieces, the control loop
runs the twin, the sequencer sorts them, and an operator answers the cell's prompts, all in
lockstep on one virtual clock (twin/lockstep.py: the same loop, link and emulator as live,
over an in-process wire at the line's rate), so a run takes the cell's own time and no more
and is the same every time. Every piece is checked against the emulator's truth. The cell
over a real `armtwin serve` in real time is tests/test_server_cell.py's; each branch of the
cycle and each prompt on its own, refusals and restarts included, tests/test_cell_cycle.py's,
on a fake twin."""

from __future__ import annotations

import dataclasses
from collections import Counter

import pytest

from twin.cell.ledger import Ledger
from twin.cell.sequencer import Cell
from twin.cell.settings import CellSettings
from twin.cell.status import Phase, RunState
from twin.clock import VirtualClock
from twin.emulator.feeder import StreamSettings
from twin.emulator.server import EmulatorSettings
from twin.errors import Conflict
from twin.layout import load_layout
from twin.lockstep import Lockstep
from twin.record.store import Recorder
from twin.sync.lifecycle import Lifecycle

pytestmark = pytest.mark.lockstep  # virtual time only: make test runs two at a time


class Rig:
    """Emulator + twin + record + ledger + cell in lockstep, closed in reverse order; its
    times (timeouts, waits) are virtual seconds."""

    def __init__(self, folder, model, stream: StreamSettings, layout=None, data=None,
                 firmware=None) -> None:
        """The line's `stream` (its seed the emulator's too); the databases in `data`
        (default: `folder`); `layout` the twin's (the emulated cell keeps the usual one);
        `firmware`: the controller's ELF on the simulated chip instead of the Python model."""
        data = data or folder
        self.clock = VirtualClock()
        self.layout = layout or load_layout()
        self.recorder = Recorder(data / "twin.db", clock=self.clock)
        self.lockstep = Lockstep(model, EmulatorSettings(stream=stream, seed=stream.seed),
                                 layout=self.layout, recorder=self.recorder, clock=self.clock,
                                 firmware=firmware)
        self.emulator = self.lockstep.emulator
        self.twin = self.lockstep.loop
        self.ledger = Ledger(data / "cell.db", self.clock)
        self.cell = Cell(self.twin, self.ledger, CellSettings(),
                         on_racks_emptied=self.empty_racks)
        self.answers: Counter[str] = Counter()
        # as the operator does after power-up: the cell runs in auto only on a homed arm
        self.clock.result(self.twin.enable(), 5)
        self.clock.result(self.twin.home(), 40)

    def empty_racks(self) -> None:
        for rack in self.layout.racks:  # the operator's hands, in the emulated cell
            self.emulator.command(cmd="empty_rack", rack=rack.name)

    def operate(self, count: int, timeout: float, during=None) -> None:
        """Answer prompts like an operator until `count` pieces are done."""
        deadline = self.clock.now() + timeout
        while self.clock.now() < deadline:
            status = self.cell.status()
            counts = status.metrics.counts
            if counts["placed"] + counts["scrapped"] + counts["failed"] >= count:
                return
            if status.run_state == RunState.STOPPED:  # by itself: nobody here stops it
                raise AssertionError(f"the cell stopped: {status.message}: {status}")
            if during is not None:
                during(status)
            if status.prompt is not None:
                code = status.prompt.code
                self.answers[code] += 1
                latched = self.twin.snapshot().lifecycle in (Lifecycle.FAULT, Lifecycle.ESTOP)
                if code == "PART_DROPPED" or (code == "MOTION_FAILED" and latched):
                    self.emulator.command(cmd="faults", leak=False)  # maintenance fixes it
                    if code == "PART_DROPPED":  # and takes the fallen piece away
                        self.emulator.command(cmd="remove_piece", id=status.prompt.piece_id)
                    with pytest.raises(Conflict):
                        self.cell.resolve(status.prompt.actions[0])  # reset the twin first
                    self.recover()
                    self.twin.wait_for(lambda s: s.lifecycle not in (Lifecycle.FAULT,
                                                                     Lifecycle.ESTOP), 5)
                    self.cell.resolve(status.prompt.actions[0])
                elif code == "MOTION_FAILED":
                    self.cell.resolve("retry")
                elif code == "PICK_FAILED":
                    self.cell.resolve("scrap")
                elif code == "RACK_FULL":
                    self.cell.resolve("emptied")
                else:
                    self.cell.resolve("continue")
            self.clock.sleep(0.05)
        raise AssertionError(f"not done in {timeout} s: {self.cell.status()}")

    def recover(self) -> None:
        """The operator acknowledges and resets the twin; a reset that cannot complete yet
        (a controller's fault a moment from clearing, an arm still coming to rest, on a
        slow machine) is tried again, twice at most, and counted in the answers."""
        for attempt in range(3):
            self.clock.result(self.twin.acknowledge(None), 5)
            try:
                self.clock.result(self.twin.reset(), 10)
                return
            except Conflict:
                if attempt == 2:
                    raise
                self.answers["reset again"] += 1
                self.clock.sleep(1.0)

    def close(self) -> None:
        self.cell.close()
        self.lockstep.close()
        self.recorder.close()
        self.ledger.close()


@pytest.mark.timeout(1500)
def test_fifty_pieces_with_pick_failures_and_a_vacuum_leak(tmp_path, model):
    fifty_pieces(tmp_path, model)


def fifty_pieces(tmp_path, model, firmware=None) -> Counter[str]:
    """Fifty pieces, a tenth holed, a vacuum leak from the 8th cycle's transfer: every piece
    accounted for against the emulator's truth, one drop seen, no false one (the sensors'
    noise on); on the Python model, or on `firmware` (tests/bench/bench_firmware_cell.py).
    The faults raised, by code."""
    rig = Rig(tmp_path, model, StreamSettings(count=50, holed=0.1, seed=11), firmware=firmware)
    leak = {"injected": False}

    def leak_once(status) -> None:
        if not leak["injected"] and status.cycles >= 8 and status.phase == Phase.TRANSFER:
            rig.emulator.command(cmd="faults", leak=True)
            leak["injected"] = True

    try:
        rig.cell.start()
        rig.operate(50, 1400, leak_once)
        truth = rig.emulator.command(cmd="pieces")
        metrics = rig.cell.status().metrics
    finally:
        rig.close()
    fed = {p["id"]: p for p in truth["fed"]}
    where = {p["id"]: p["where"] for p in truth["pieces"]}
    assert len(fed) == 50
    book = Ledger(tmp_path / "cell.db")  # the record, reopened as after a restart
    records = {r.id: r for r in book.history(limit=1000)}
    book.close()
    assert set(records) == set(fed)  # every piece that entered is accounted for
    assert metrics.counts["in_cell"] == 0
    dropped = [r for r in records.values() if r.reason.startswith("dropped")]
    assert len(dropped) == 1 and rig.answers["PART_DROPPED"] == 1
    for piece_id, record in records.items():
        truth_piece = fed[piece_id]
        if record.status == "placed":
            assert truth_piece["kind"] == "blank"  # no scrap ever reaches the output
            assert piece_id in truth["delivered"] or where.get(piece_id) == "output"
        elif record.status == "scrapped" and record.rack:
            assert where[piece_id] == record.rack and not record.emptied
        elif record.status == "scrapped":
            assert record.destination == "reject chute" and where[piece_id] == "floor"
            assert truth_piece["hole"] > 0  # only holed pieces defeat the search
        else:
            assert record.status == "failed" and record in dropped
        if truth_piece["kind"] == "blank" and record.status == "scrapped" and \
                record.rack:
            assert "unknown" in record.flags  # a blank in a rack only if unreadable
        if record.thickness is not None:  # touched: thickness from the touch height
            assert record.thickness == pytest.approx(truth_piece["thickness"], abs=1.5e-3)
            assert 4.0 <= record.peak_force < 10.0
    holed = [i for i, p in fed.items() if p["hole"] > 0]
    assert holed and all(records[i].attempts > 1 for i in holed
                         if records[i].status != "failed")
    assert metrics.retries > 0 and rig.answers["PICK_FAILED"] == sum(
        r.destination == "reject chute" for r in records.values())
    recorder = Recorder(tmp_path / "twin.db")
    try:
        codes = Counter(f["code"] for f in recorder.latest("faults", 10_000)
                        if f["action"] == "raised")
    finally:
        recorder.close()
    assert codes["COLLISION_PREDICTED"] == 0 and codes["OVERFORCE"] == 0
    assert codes["VACUUM_LOST"] == 1 and codes["PART_DROPPED"] == 1
    assert codes["PICK_FAILED"] == rig.answers["PICK_FAILED"]
    # a following error when the shared machine stalls the emulator's physics is recovered
    # by the operator's retry; none is left unanswered
    assert codes["MOTION_FAILED"] == rig.answers["MOTION_FAILED"]
    print(f"\n50 pieces: {metrics}; operator answers {dict(rig.answers)}")
    return codes


@pytest.mark.timeout(600)
def test_a_full_rack_waits_for_the_operator_and_jobs_decide_the_sort(tmp_path, model):
    base = load_layout()
    small = dataclasses.replace(base, racks=tuple(
        dataclasses.replace(r, capacity=1) for r in base.racks))
    rig = Rig(tmp_path, model, StreamSettings(count=6, scrap=0.0, unknown=0.0, seed=5),
              layout=small)
    try:
        # the MES says every piece is scrap although the line marks them all blank
        rig.ledger.submit_job("MES-1", [(1001 + i, "scrap") for i in range(6)])
        with pytest.raises(Conflict):
            rig.cell.resume()  # nothing to resume
        with pytest.raises(Conflict):
            rig.cell.resolve("retry")  # nothing to resolve
        rig.cell.start()
        with pytest.raises(Conflict):
            rig.cell.start()
        rig.operate(6, 500)
        status = rig.cell.status()
        rig.cell.stop()
        wait_cell(rig, lambda c: c.run_state == RunState.STOPPED)
        job = rig.ledger.job("MES-1")
        truth = rig.emulator.command(cmd="pieces")
    finally:
        rig.close()
    assert rig.answers["RACK_FULL"] == 1  # 4 slots of 1: the fifth piece waits for emptying
    assert job.complete and all(p.sorted_as == "scrap" and "mismatch" in
                                   _flags(tmp_path, p.id) for p in job.pieces)
    assert status.metrics.counts["scrapped"] == 6
    in_racks = [p for p in truth["pieces"] if p["where"].startswith("scrap-")]
    assert len(in_racks) == 2  # four were emptied out, two placed since
    assert truth["delivered"] == []


def wait_cell(rig: Rig, predicate, timeout: float = 10.0) -> None:
    deadline = rig.clock.now() + timeout
    while not predicate(rig.cell.status()):
        assert rig.clock.now() < deadline, f"the cell did not get there: {rig.cell.status()}"
        rig.clock.sleep(0.02)


def _flags(folder, piece_id: int) -> str:
    book = Ledger(folder / "cell.db")
    try:
        return book.piece(piece_id).flags
    finally:
        book.close()


def test_a_full_disk_stops_the_cell_safely_and_keeps_the_record(tmp_path, small_disk, model):
    rig = Rig(tmp_path, model, StreamSettings(count=3, seed=5), data=small_disk.path)
    try:
        rig.cell.start()
        deadline = rig.clock.now() + 120
        while rig.cell.status().phase != Phase.TRANSFER:  # the first piece on its way
            assert rig.clock.now() < deadline, rig.cell.status()
            rig.clock.sleep(0.02)
        piece = rig.cell.status().piece.id
        small_disk.fill()
        while rig.cell.status().run_state != RunState.STOPPED:
            assert rig.clock.now() < deadline, rig.cell.status()
            rig.clock.sleep(0.05)
        status = rig.cell.status()
        assert "cannot be written" in status.message and f"piece {piece}" in status.message
        faulted = rig.twin.wait_for(lambda s: {"CELL_RECORD_FAILED", "RECORD_FAILED"}
                                    <= {f.code for f in s.faults}, 5)
        assert not faulted.suction and faulted.lifecycle == Lifecycle.ENABLED  # put down
        assert rig.ledger.pending >= 1 and rig.ledger.piece(piece).status == "in_cell"
        with pytest.raises(Conflict, match="free space"):
            rig.cell.start()
        small_disk.free()
        rig.clock.result(rig.twin.suction(True), 5)  # an operator tries with the cup on: refused
        rig.twin.wait_for(lambda s: s.suction, 2)
        with pytest.raises(Conflict, match="holds a piece"):
            rig.cell.start()
        rig.clock.result(rig.twin.suction(False), 5)
        rig.twin.wait_for(lambda s: not s.suction, 2)
        rig.cell.start()  # writes what waited first
        assert rig.ledger.pending == 0
        assert rig.ledger.piece(piece).status in ("placed", "scrapped")
        rig.twin.wait_for(lambda s: not any(f.code == "CELL_RECORD_FAILED" for f in s.faults)
                          and not any(f.code == "RECORD_FAILED" and f.condition_active
                                      for f in s.faults), 10)
        rig.operate(2, 120)  # and the cell works on
    finally:
        rig.cell.stop()
        rig.close()
