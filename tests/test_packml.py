"""The cell as a line machine: PackML's state from the twin's and the cell's, the shifts,
and the OEE's arithmetic against sums done here by hand."""

from __future__ import annotations

from datetime import datetime

import pytest

from twin.cell.packml import PackML, ShiftLedger, Shifts, packml_state
from twin.cell.status import Phase, RunState
from twin.errors import InvalidInput
from twin.sync.lifecycle import Lifecycle

ROWS = [  # lifecycle, a fault not acknowledged, run state, phase -> PackML
    (Lifecycle.ESTOP, True, RunState.STOPPED, Phase.IDLE, PackML.ABORTED),
    (Lifecycle.FAULT, True, RunState.RUNNING, Phase.TRANSFER, PackML.ABORTED),
    (Lifecycle.FAULT, False, RunState.STOPPED, Phase.IDLE, PackML.STOPPED),  # cleared, not reset
    (Lifecycle.DISCONNECTED, False, RunState.STOPPED, Phase.IDLE, PackML.STOPPED),
    (Lifecycle.CONNECTED, False, RunState.STOPPED, Phase.IDLE, PackML.STOPPED),
    (Lifecycle.HOMING, False, RunState.STOPPED, Phase.IDLE, PackML.RESETTING),
    (Lifecycle.ENABLED, False, RunState.STOPPED, Phase.IDLE, PackML.IDLE),
    (Lifecycle.JOGGING, False, RunState.STOPPED, Phase.IDLE, PackML.IDLE),
    (Lifecycle.MOVING, False, RunState.RUNNING, Phase.TRANSFER, PackML.EXECUTE),
    (Lifecycle.ENABLED, False, RunState.RUNNING, Phase.GRIP, PackML.EXECUTE),
    (Lifecycle.ENABLED, False, RunState.RUNNING, Phase.WAIT_PART, PackML.SUSPENDED),  # starved
    (Lifecycle.MOVING, False, RunState.RUNNING, Phase.WAIT_PART, PackML.EXECUTE),  # on its way
    (Lifecycle.MOVING, False, RunState.PAUSED, Phase.PLACE, PackML.HOLDING),  # the move ends first
    (Lifecycle.ENABLED, False, RunState.PAUSED, Phase.PLACE, PackML.HELD),
    (Lifecycle.ENABLED, False, RunState.OPERATOR, Phase.GRIP, PackML.HELD),
    (Lifecycle.MOVING, False, RunState.STOPPING, Phase.RETREAT, PackML.STOPPING),
]


@pytest.mark.parametrize(("lifecycle", "unacked", "run_state", "phase", "expected"), ROWS)
def test_the_packml_state_follows_the_twin_and_the_cell(lifecycle, unacked, run_state, phase,
                                                        expected):
    assert packml_state(lifecycle, unacked, run_state, phase) == expected


def test_packml_numbers_and_names_are_packtags():
    assert (PackML.STOPPED, PackML.IDLE, PackML.EXECUTE, PackML.ABORTED, PackML.HELD,
            PackML.COMPLETE) == (2, 4, 6, 9, 11, 17)
    assert PackML.EXECUTE.label == "Execute" and len(PackML) == 17


def local(day: int, hour: int, minute: int = 0) -> float:
    return datetime(2026, 12, day, hour, minute).timestamp()


def test_a_shift_begins_at_the_latest_start_before_now_yesterday_s_too():
    shifts = Shifts(("06:00", "14:00", "22:00"))
    assert shifts.start_of(local(24, 13, 59)) == local(24, 6)
    assert shifts.start_of(local(24, 14)) == local(24, 14)
    assert shifts.start_of(local(24, 2)) == local(23, 22)  # the night shift, from yesterday
    assert Shifts(("07:30",)).start_of(local(24, 7, 29)) == local(23, 7, 30)


@pytest.mark.parametrize("starts", [(), ("25:00",), ("6",), ("06:00", "06:00")])
def test_bad_shifts_are_refused(starts):
    with pytest.raises(InvalidInput, match="shifts"):
        Shifts(starts)


def test_bad_ideal_cycle_is_refused():
    for bad in (0.0, -1.0, 1e9):
        with pytest.raises(InvalidInput, match="ideal cycle"):
            ShiftLedger(Shifts(), bad)


def test_the_oee_is_the_time_per_state_and_the_pieces_against_the_ideal_cycle():
    line = ShiftLedger(Shifts(("06:00", "14:00", "22:00")), ideal_cycle_s=5.0)
    wall0 = local(24, 8)
    timeline = [(PackML.IDLE, 100.0), (PackML.EXECUTE, 250.0), (PackML.SUSPENDED, 100.0),
                (PackML.EXECUTE, 50.0), (PackML.ABORTED, 0.0)]  # each: the state, how long
    now = 1000.0  # the twin's clock: any origin
    for state, seconds in timeline:
        line.observe(state, now, wall0 + now - 1000.0)
        now += seconds
    line.observe(PackML.ABORTED, now, wall0 + now - 1000.0)
    counts = {"placed": 50, "scrapped": 5, "failed": 2, "in_cell": 1}
    shift = line.figures(counts)
    assert shift.state_s == {"Idle": 100.0, "Execute": 300.0, "Suspended": 100.0}
    assert shift.planned_s == 500.0 and shift.start == local(24, 6)
    assert shift.observed_from == wall0  # the twin began in mid shift
    assert shift.handled == 57 and shift.good == 55 and shift.failed == 2
    assert shift.availability == pytest.approx(300 / 500)
    assert shift.performance == pytest.approx(57 * 5.0 / 300)
    assert shift.quality == pytest.approx(55 / 57)
    assert shift.oee == pytest.approx(0.6 * 0.95 * 55 / 57)
    assert line.figures({"placed": 500}).performance == 1.0  # never above 1


def test_undefined_figures_are_none_not_zero():
    line = ShiftLedger(Shifts(), 5.0)
    with pytest.raises(InvalidInput):
        line.figures({})  # nothing observed yet
    line.observe(PackML.IDLE, 0.0, local(24, 9))
    line.observe(PackML.IDLE, 60.0, local(24, 9, 1))
    shift = line.figures({})
    assert shift.availability == 0.0
    assert (shift.performance, shift.quality, shift.oee) == (None, None, None)


def test_a_new_shift_keeps_the_last_one_s_figures():
    line = ShiftLedger(Shifts(("06:00", "14:00")), 5.0)
    line.observe(PackML.EXECUTE, 0.0, local(24, 13, 50))
    line.observe(PackML.EXECUTE, 540.0, local(24, 13, 59))
    line.observe(PackML.IDLE, 660.0, local(24, 14, 1))  # the first sight of the next shift
    line.observe(PackML.IDLE, 720.0, local(24, 14, 2))
    last = line.previous_figures({"placed": 100})
    assert last is not None and last.start == local(24, 6) and last.end == local(24, 14)
    assert last.state_s == {"Execute": 600.0}  # to 14:00, the crossing's first minute too
    assert last.performance == pytest.approx(100 * 5.0 / 600) and last.availability == 1.0
    shift = line.figures({})
    assert shift.start == shift.observed_from == local(24, 14)
    assert shift.state_s == {"Execute": 60.0, "Idle": 60.0}  # from 14:00
