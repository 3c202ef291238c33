"""The cell's accounting and its pure decisions: the ledger in a real SQLite file (restart,
jobs, racks, metrics, bad input changing nothing), sorting, the pick search pattern and the
check of a path against the scrap stacks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from server.models import JobRequest
from twin.cell.decisions import clear_of_stacks, search_points, sort_piece
from twin.cell.ledger import Ledger
from twin.errors import Conflict, InvalidInput, StorageError
from twin.layout import load_layout
from twin.sync.station import Marking, PieceReport

from .clocks import SetClock


@pytest.fixture
def clock():
    return SetClock(wall=1000.0)


@pytest.fixture
def ledger(tmp_path, clock):
    book = Ledger(tmp_path / "cell.db", clock)
    yield book
    book.close()


def test_pieces_and_counts_survive_a_restart(tmp_path, clock):
    book = Ledger(tmp_path / "cell.db", clock)
    book.enter(1, "blank", 0.1)
    book.enter(2, "scrap", 0.05)
    book.enter(3, "unknown", 0.08)
    clock.t += 5.5
    book.update(1, status="placed", destination="output", cycle_time=5.5)
    book.update(2, status="scrapped", destination="scrap-A:0", rack="scrap-A", slot=0,
                thickness=0.004, cycle_time=6.0)
    book.close()
    again = Ledger(tmp_path / "cell.db", clock)
    try:
        assert again.counts() == {"in_cell": 1, "placed": 1, "scrapped": 1, "failed": 0}
        assert again.piece(1).finished == pytest.approx(1005.5)
        assert again.rack_stacks() == {("scrap-A", 0): (1, pytest.approx(0.004))}
        assert [p.id for p in again.history()] == [3, 2, 1]
        assert [p.id for p in again.history(status="in_cell")] == [3]
        again.enter(1, "blank", 0.1)  # seen again: the record stays
        assert again.piece(1).status == "placed"
    finally:
        again.close()


def test_a_pieces_flags_and_destination_are_structured_beside_their_text(ledger):
    """An integrator reads lists and kinds, not text to split: "unknown,mismatch" is
    ("unknown", "mismatch"), "scrap-A:0" a rack (with rack and slot), "reject chute" the
    chute; the text stays (deprecated in the API)."""
    for piece_id in (1, 2, 3, 4):
        ledger.enter(piece_id, "unknown", 0.1)
    ledger.update(1, status="placed", destination="output")
    ledger.update(2, status="scrapped", destination="scrap-A:0", rack="scrap-A", slot=0,
                  flags="unknown,mismatch")
    ledger.update(3, status="scrapped", destination="reject chute", flags="unknown")
    pieces = {p.id: p for p in ledger.history()}
    assert [(pieces[i].destination_kind, pieces[i].flag_list) for i in (1, 2, 3, 4)] == [
        ("output", ()), ("rack", ("unknown", "mismatch")), ("reject_chute", ("unknown",)),
        (None, ())]
    assert (pieces[2].rack, pieces[2].slot) == ("scrap-A", 0)
    ledger.submit_job("J", [(2, "scrap")])
    (listed,) = ledger.job("J").pieces
    assert (listed.destination_kind, listed.rack, listed.slot, listed.record) == (
        "rack", "scrap-A", 0, pieces[2].record)
    with pytest.raises(InvalidInput):  # derived: not a column to write
        ledger.update(1, flag_list=("x",))


def test_jobs_say_what_pieces_are_and_report_their_status(ledger):
    ledger.enter(7, "blank", 0.1)  # seen before the job arrived
    job = ledger.submit_job("J-1", [(7, "scrap"), (8, "blank")])
    assert [p.status for p in job.pieces] == ["in_cell", "pending"]
    assert ledger.piece(7).expected == "scrap"
    assert ledger.enter(8, "unknown", 0.1).expected == "blank"
    assert ledger.flushed() == 0
    ledger.update(7, status="scrapped", destination="reject chute")
    ledger.enter(9, "scrap", 0.1)
    ledger.update(9, status="scrapped", destination="scrap-A:0", rack="scrap-A", slot=0)
    assert ledger.flushed() == 1  # the chute's, not the rack's
    job = ledger.job("J-1")
    assert job.done == 1 and not job.complete
    assert ledger.jobs() == ["J-1"]


@pytest.mark.parametrize("job_id, pieces, error", [
    ("", [(1, "blank")], InvalidInput),
    ("J", [], InvalidInput),
    ("J", [(1, "blank"), (1, "scrap")], InvalidInput),
    ("J", [(1, "gold")], InvalidInput),
    ("J", [(-1, "blank")], InvalidInput),
])
def test_a_bad_job_is_refused_and_stores_nothing(ledger, job_id, pieces, error):
    with pytest.raises(error):
        ledger.submit_job(job_id, pieces)
    assert ledger.jobs() == []
    assert ledger.expected(1) is None


def test_a_duplicate_job_is_a_conflict_and_changes_nothing(ledger):
    ledger.submit_job("J", [(1, "blank")])
    with pytest.raises(Conflict):
        ledger.submit_job("J", [(1, "scrap"), (2, "scrap")])
    assert ledger.expected(1) == "blank" and ledger.expected(2) is None


def test_bad_updates_change_nothing(ledger):
    ledger.enter(1, "blank", 0.1)
    with pytest.raises(InvalidInput):
        ledger.update(1, status="lost")
    with pytest.raises(InvalidInput):
        ledger.update(1, colour="red")
    with pytest.raises(InvalidInput):
        ledger.piece(99)
    with pytest.raises(InvalidInput):
        ledger.history(offset=2**70)  # beyond SQLite's integers: refused, not a crash
    with pytest.raises(InvalidInput):
        ledger.history(limit=0)
    assert ledger.piece(1).status == "in_cell"


def test_racks_empty_and_metrics(ledger, clock):
    for i in range(1, 5):
        ledger.enter(i, "scrap", 0.1)
        clock.t += 6.0
        ledger.update(i, status="scrapped", rack="scrap-B", slot=i % 2, thickness=0.01,
                      attempts=1 + (i == 4), retries=int(i == 4),
                      cycle_time=(6.5, 5.0, 9.0, 6.0)[i - 1])
    assert ledger.rack_stacks()[("scrap-B", 0)] == (2, pytest.approx(0.02))
    metrics = ledger.metrics()
    assert metrics.picks_per_minute == pytest.approx(10.0)  # one every 6 s
    assert metrics.first_try_rate == pytest.approx(0.75) and metrics.retries == 1
    # (the upper of the two middle ones of four; never the first, the last or the least)
    assert metrics.cycle_time_median_s == pytest.approx(6.5)
    assert metrics.cycle_time_last_s == pytest.approx(6.0)
    assert ledger.empty_racks(["scrap-B"]) == 4
    assert ledger.rack_stacks() == {}
    assert ledger.counts()["scrapped"] == 4  # emptied racks keep their pieces' record


def part(kind: Marking, size: float = 0.1, yaw: float = 0.0) -> PieceReport:
    return PieceReport(1, kind, size, 0.01, 0.9, yaw)


@pytest.mark.parametrize("kind, expected, result, flags", [
    (Marking.BLANK, None, "blank", []),
    (Marking.SCRAP, None, "scrap", []),
    (Marking.UNKNOWN, None, "scrap", ["unknown"]),
    (Marking.UNKNOWN, "blank", "blank", ["unknown"]),
    (Marking.BLANK, "scrap", "scrap", ["mismatch"]),
])
def test_sorting_follows_the_job_then_the_marking(kind, expected, result, flags):
    assert sort_piece(part(kind), expected) == (result, flags)


def test_search_points_stay_on_the_piece():
    cup = load_layout().cup
    big = search_points(part(Marking.BLANK, 0.12, 0.3), cup, 0.02, 4)
    assert big[0] == (0.01, 0.9) and len(big) == 5
    for x, y in big[1:]:
        assert math.dist((x, y), big[0]) == pytest.approx(0.02)
    # turned with the piece: the first offset lies along its own x axis
    assert math.atan2(big[1][1] - 0.9, big[1][0] - 0.01) == pytest.approx(0.3)
    small = search_points(part(Marking.BLANK, 0.04), cup, 0.02, 4)
    reach = 0.02 - cup.radius + cup.seal_overhang - 0.002  # the lip must stay on the piece
    assert all(math.dist(p, small[0]) <= reach + 1e-12 for p in small)
    assert len(search_points(part(Marking.BLANK), cup, 0.02, 0)) == 1


def test_a_path_must_clear_the_scrap_stacks_it_passes():
    """clear_of_stacks: what hangs below the lip must pass 10 mm above a stack within reach
    sideways; an empty slot, a stack out of reach and a path high enough pass."""
    layout = load_layout()
    rack = layout.racks[0]
    (sx, sy), top = rack.slots[0], rack.box.top
    stacks = {(rack.name, 0): (3, 0.045)}  # 45 mm of pieces on the first slot

    def over(z: float, dx: float = 0.0) -> np.ndarray:
        return np.array([[sx + dx - 0.3, sy, 0.3], [sx + dx, sy, z], [sx + dx + 0.3, sy, 0.3]])

    below = 0.012  # a held piece's bottom under the lip
    assert clear_of_stacks(layout, stacks, over(top + 0.045 + below + 0.011), below, 0.2)
    assert not clear_of_stacks(layout, stacks, over(top + 0.045 + below + 0.009), below, 0.2)
    assert clear_of_stacks(layout, stacks, over(top + 0.02, dx=0.21), below, 0.2)  # beside it
    assert not clear_of_stacks(layout, stacks, over(top + 0.02, dx=0.19), below, 0.2)
    assert clear_of_stacks(layout, {}, over(top + 0.02), below, 0.2)  # nothing stacked
    empty = {(rack.name, 0): (0, 0.0)}
    assert clear_of_stacks(layout, empty, over(top + 0.02), below, 0.2)


def test_a_full_disk_keeps_the_failed_changes_until_space_returns(small_disk):
    ledger = Ledger(small_disk.path / "cell.db")
    try:
        ledger.enter(1001, "blank", 0.1)
        small_disk.fill()
        with pytest.raises(StorageError, match=r"cannot be written .*full") as info:
            ledger.update(1001, status="placed", destination="output", cycle_time=5.0)
        assert "full" in info.value.reason and ledger.pending == 1
        with pytest.raises(StorageError):
            ledger.update(1001, peak_force=3.0, cycle_time=5.5)  # behind the first, in order
        assert ledger.pending == 2
        assert ledger.piece(1001).status == "in_cell"  # what was committed stays
        with pytest.raises(StorageError):
            ledger.retry()
        small_disk.free()
        ledger.retry()
        assert ledger.pending == 0
        record = ledger.piece(1001)
        assert record.status == "placed" and record.peak_force == 3.0
        assert record.cycle_time == 5.5  # (the later write last: the order kept)
    finally:
        ledger.close()
    reopened = Ledger(small_disk.path / "cell.db")  # and it is on disk
    assert reopened.piece(1001).status == "placed"
    reopened.close()


def test_a_piece_that_enters_with_writes_pending_is_still_claimed_by_its_job(small_disk):
    """A job takes the next 3 pieces; the disk fills: piece 8 enters while an update waits
    (the space back by then), piece 9's own entry waits for the space and is retried. Each is
    claimed once, in order, as on a free disk (before, a write that went by the pending path
    answered 0 rows, and the claim was skipped)."""
    ledger = Ledger(small_disk.path / "cell.db")
    try:
        ledger.submit_job("NEXT-3", [], at_end="stop", count=3)
        ledger.enter(7, "blank", 0.1)
        small_disk.fill()
        with pytest.raises(StorageError):
            ledger.update(7, peak_force=2.0)
        small_disk.free()
        ledger.enter(8, "scrap", 0.1)  # goes after the pending update
        assert ledger.pending == 0
        small_disk.fill()
        with pytest.raises(StorageError):
            ledger.enter(9, "blank", 0.1)
        small_disk.free()
        ledger.retry()
        ledger.enter(8, "scrap", 0.1)  # seen again: not claimed twice
        job = ledger.job("NEXT-3")
        assert [p.id for p in job.pieces] == [7, 8, 9]
        assert ledger.piece(9).status == "in_cell" and ledger.piece(7).peak_force == 2.0
    finally:
        ledger.close()


def test_a_job_says_whether_the_cell_stops_at_its_end(ledger, tmp_path):
    ledger.submit_job("STOPS", [(1, "blank"), (2, "scrap")], at_end="stop")
    ledger.submit_job("RUNS-ON", [(2, "scrap")], at_end="run_on")
    assert ledger.job("STOPS").at_end == "stop"
    for piece in (1, 2):
        ledger.enter(piece, "blank", 0.1)
    ledger.update(1, status="placed")
    assert ledger.stopping_jobs(1) == []  # piece 2 is still to come
    ledger.update(2, status="scrapped")
    assert ledger.stopping_jobs(2) == ["STOPS"]  # RUNS-ON is complete too, but runs on
    with pytest.raises(InvalidInput):
        ledger.submit_job("BAD", [(3, "blank")], at_end="maybe")
    assert "BAD" not in ledger.jobs()


def test_a_cancelled_job_claims_expects_and_stops_nothing_and_is_kept(ledger, clock, tmp_path):
    """MES cancels a job: a piece it listed, still in the cell, falls back on an older job's
    word (or none); the line's next pieces are no longer claimed by a cancelled "next N"
    job; it no longer stops the cell at its end; it is kept, saying when and by whom.
    Cancelling one unknown, complete or cancelled already is refused and changes nothing."""
    ledger.submit_job("OLDER", [(5, "blank")], at_end="run_on")
    ledger.submit_job("LISTS", [(5, "scrap"), (6, "scrap")], at_end="stop")
    ledger.submit_job("NEXT", [], count=3)
    ledger.enter(5, "blank", 0.1)
    assert ledger.piece(5).expected == "scrap"  # the newest job's word
    clock.sleep(5.0)
    cancelled = ledger.cancel_job("LISTS", "mes-gateway")
    assert (cancelled.cancelled, cancelled.cancelled_by) == (1005.0, "mes-gateway")
    assert ledger.piece(5).expected == "blank"  # the older job's, again
    assert ledger.enter(6, "blank", 0.1).expected is None  # nobody else lists it
    assert [p.id for p in ledger.job("NEXT").pieces] == [5, 6]  # new pieces, claimed
    ledger.cancel_job("NEXT", "mes-gateway")
    ledger.enter(7, "blank", 0.1)
    assert [p.id for p in ledger.job("NEXT").pieces] == [5, 6]  # 7 is nobody's
    ledger.update(5, status="scrapped")
    ledger.update(6, status="scrapped")
    assert ledger.stopping_jobs(6) == []  # LISTS is done but cancelled: it stops nothing
    assert ledger.jobs() == ["OLDER", "LISTS", "NEXT"]  # kept
    with pytest.raises(Conflict, match="cancelled already"):
        ledger.cancel_job("LISTS", "someone")
    ledger.update(5, status="placed")
    assert ledger.job("OLDER").complete
    with pytest.raises(Conflict, match="complete"):
        ledger.cancel_job("OLDER", "someone")
    with pytest.raises(LookupError):
        ledger.cancel_job("NONE", "someone")
    assert ledger.job("OLDER").cancelled is None
    assert ledger.job("LISTS").cancelled_by == "mes-gateway"
    ledger.close()
    again = Ledger(tmp_path / "cell.db", clock)  # and after a restart
    try:
        assert again.job("LISTS").cancelled == 1005.0
    finally:
        again.close()


def test_a_record_from_before_at_end_opens_and_its_jobs_run_on(tmp_path):
    import sqlite3

    old = sqlite3.connect(tmp_path / "cell.db")  # the jobs table as it was
    old.execute("CREATE TABLE jobs (id TEXT PRIMARY KEY, created REAL NOT NULL, pieces TEXT "
                "NOT NULL)")
    old.execute("INSERT INTO jobs VALUES ('OLD', 1.0, '[]')")
    old.commit()
    old.close()
    book = Ledger(tmp_path / "cell.db")
    try:
        assert book.job("OLD").at_end == "run_on"
    finally:
        book.close()


def test_a_job_can_take_the_next_n_pieces(ledger):
    ledger.enter(7, "blank", 0.1)  # seen before the job: not the job's
    ledger.submit_job("NEXT-2", [], at_end="stop", count=2)
    assert ledger.job("NEXT-2").pieces == () and not ledger.job("NEXT-2").complete
    for piece, marking in ((8, "scrap"), (9, "blank"), (10, "blank")):
        ledger.enter(piece, marking, 0.1)
    job = ledger.job("NEXT-2")
    assert [p.id for p in job.pieces] == [8, 9] and job.count == 2
    assert {p.kind for p in job.pieces} == {"marked"}
    assert ledger.piece(8).expected is None  # sorted by its own marking
    ledger.enter(8, "scrap", 0.1)  # seen again: claimed once
    assert len(ledger.job("NEXT-2").pieces) == 2
    ledger.update(8, status="scrapped")
    ledger.update(9, status="placed")
    assert ledger.job("NEXT-2").complete and ledger.stopping_jobs(9) == ["NEXT-2"]
    for bad in ({"pieces": [(1, "blank")], "count": 2}, {"pieces": [], "count": 0}):
        with pytest.raises(InvalidInput):
            ledger.submit_job("BAD", bad["pieces"], count=bad["count"])


def test_a_piece_with_a_reused_id_gets_a_record_of_its_own(ledger, clock):
    """A restarted line numbers its pieces from 1 again: the operator says the piece at the
    station is a new one, and the earlier piece's finished record stays as it was (it was
    overwritten: 3 placed counted where 5 blanks were delivered)."""
    ledger.submit_job("J", [(1, "blank")])
    first = ledger.enter(1, "blank", 0.1)
    ledger.update(1, status="placed", destination="output", cycle_time=5.0)
    clock.t += 10
    assert ledger.enter(1, "blank", 0.1).record == first.record  # seen again: the same
    second = ledger.enter_again(1, "blank", 0.1, "id reused: an earlier piece 1 was placed")
    assert second.record > first.record and second.status == "in_cell"
    assert second.expected == "blank"
    assert ledger.piece(1) == second  # the newest record is the piece's
    assert ledger.job("J").pieces[0].status == "in_cell"
    ledger.update(1, status="scrapped", destination="reject chute")
    records = ledger.history()
    assert [(p.record, p.status) for p in records] == [(second.record, "scrapped"),
                                                      (first.record, "placed")]
    assert records[1].destination == "output" and records[1].finished == 1000.0
    assert ledger.counts() == {"in_cell": 0, "placed": 1, "scrapped": 1, "failed": 0}


def test_a_job_is_not_complete_with_pieces_done_before_it_came(ledger, clock):
    """A line that numbers again from 1001 (a restarted one) brings ids the record holds
    finished already: a job that lists them waits for the pieces to come, and a piece still
    in the cell when the job comes is the job's (it was complete at once with the old
    records, and stopped the cell at its end before any of its pieces came)."""
    for piece_id in (1001, 1002):
        ledger.enter(piece_id, "blank", 0.1)
    ledger.update(1001, status="placed", destination="output", cycle_time=5.0)
    clock.t += 60
    job = ledger.submit_job("AFTER", [(1001, "scrap"), (1002, "scrap")], at_end="stop")
    assert [p.status for p in job.pieces] == ["pending", "in_cell"]
    ledger.update(1002, status="scrapped", destination="reject chute")
    assert not ledger.job("AFTER").complete and ledger.stopping_jobs(1002) == []
    clock.t += 5
    ledger.enter_again(1001, "scrap", 0.1, "id reused: an earlier piece 1001 was placed")
    assert ledger.piece(1001).expected == "scrap"
    ledger.update(1001, status="scrapped", destination="reject chute")
    done = ledger.job("AFTER")
    assert done.complete and [p.status for p in done.pieces] == ["scrapped"] * 2
    assert ledger.stopping_jobs(1001) == ["AFTER"]


def test_a_record_from_before_records_opens_with_its_pieces(tmp_path):
    """A ledger written when the line's id was the key (schema step 3) is brought up to
    date: each piece keeps its fields and gets a record, in the order they entered."""
    import sqlite3

    from twin.cell.ledger import _SCHEMA
    from twin.record.database import migrate

    old = sqlite3.connect(tmp_path / "cell.db", isolation_level=None)
    migrate(old, _SCHEMA[:3])
    old.execute("INSERT INTO pieces (id, entered, status, reported, destination) VALUES "
                "(9, 2.0, 'placed', 'blank', 'output'), (4, 1.0, 'in_cell', 'scrap', '')")
    old.close()
    book = Ledger(tmp_path / "cell.db")
    try:
        assert [(p.id, p.record, p.status) for p in book.history()] == [
            (9, 2, "placed"), (4, 1, "in_cell")]
        assert book.piece(9).destination == "output"
        assert book.enter_again(9, "blank", 0.1, "again").record == 3
    finally:
        book.close()


def test_a_job_that_does_not_say_stops_the_cell_at_its_end_in_the_library_as_in_the_api(ledger):
    """One default, declared once (twin/cell/job.py): the library's was run_on, the API's
    stop."""
    job = ledger.submit_job("QUIET", [(1, "blank")])
    assert job.at_end == "stop" == JobRequest(id="Q", next=1).at_end
    ledger.enter(1, "blank", 0.1)
    ledger.update(1, status="placed", destination="output")
    assert ledger.stopping_jobs(1) == ["QUIET"]
