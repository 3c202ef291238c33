"""The fault manager: latching, counting, acknowledge and reset rules."""

from __future__ import annotations

import pytest

from twin.cell.faults import CELL_FAULTS
from twin.errors import InvalidInput
from twin.record.faults import CATALOGUE, FaultManager, Severity


def test_catalogue_entries_are_complete():
    for code, spec in CATALOGUE.items():
        assert spec.code == code and spec.source and spec.clears_when
        assert spec.stop_category in (None, 0, 1, 2)
    assert CATALOGUE["ESTOP"].stop_category == 0 and CATALOGUE["ESTOP"].severity == \
        Severity.CRITICAL


def test_repeats_are_counted_not_added():
    faults = FaultManager()
    first, new = faults.raise_fault("FOLLOWING_ERROR", 1.0, joint="j2", error=0.1, limit=0.05)
    assert new and first.count == 1 and "j2 following error 0.1000" in first.message
    again, new = faults.raise_fault("FOLLOWING_ERROR", 2.5, joint="j3", error=0.2, limit=0.05)
    assert not new and again.id == first.id and again.count == 2
    assert again.first_time == 1.0 and again.last_time == 2.5 and "j3" in again.message
    assert len(faults.active()) == 1


def test_reset_needs_acknowledge_and_a_cleared_condition():
    faults = FaultManager()
    fault, _ = faults.raise_fault("FEEDBACK_TIMEOUT", 0.0, age_ms=120)
    assert faults.reset() == ([], [faults.active()[0]])
    faults.acknowledge(fault.id)
    removed, remaining = faults.reset()
    assert not removed and remaining[0].acknowledged  # the condition is still there
    faults.condition_cleared("FEEDBACK_TIMEOUT")
    removed, remaining = faults.reset()
    assert [f.code for f in removed] == ["FEEDBACK_TIMEOUT"] and remaining == []
    assert faults.stop_category() is None


def test_the_first_acknowledgement_is_kept_with_who_and_when():
    faults = FaultManager()
    estop, _ = faults.raise_fault("ESTOP", 1.0, origin="operator")
    faults.raise_fault("VACUUM_LOST", 2.0, vacuum_kpa=-10.0)
    assert faults.acknowledge(estop.id, "operator-1", 3.0).acknowledged_by == "operator-1"
    again = faults.acknowledge(estop.id, "plc-gateway", 4.0)  # seen again: the first stays
    assert (again.acknowledged_by, again.acknowledged_time) == ("operator-1", 3.0)
    fresh = faults.acknowledge_all("plc-gateway", 5.0)  # only what nobody acknowledged yet
    assert [(f.code, f.acknowledged_by, f.acknowledged_time) for f in fresh] == [
        ("VACUUM_LOST", "plc-gateway", 5.0)]
    assert faults.acknowledge_all("plc-gateway", 6.0) == []
    assert all(f.acknowledged for f in faults.active())


def test_stop_category_is_the_most_severe():
    faults = FaultManager()
    faults.raise_fault("VACUUM_LOST", 0.0, vacuum_kpa=-10.0)
    assert faults.stop_category() == 2
    faults.raise_fault("ESTOP", 0.0, origin="operator")
    assert faults.stop_category() == 0


def test_unknown_codes_and_ids_are_errors():
    faults = FaultManager()
    with pytest.raises(InvalidInput):
        faults.raise_fault("NOPE", 0.0)
    with pytest.raises(InvalidInput, match="no active fault"):
        faults.acknowledge(42)


def test_the_cell_declares_its_own_faults_and_the_manager_takes_them():
    assert not set(CELL_FAULTS) & set(CATALOGUE)  # one declaration per code
    for code, spec in CELL_FAULTS.items():
        assert spec.code == code and spec.source == "cell" and spec.stop_category is None
    faults = FaultManager()
    fault, new = faults.raise_fault(CELL_FAULTS["RACK_FULL"], 3.0, capacity=24)
    assert new and fault.message == "every scrap rack slot is full (24 pieces)"
    assert fault.stop_category is None and faults.stop_category() is None
    with pytest.raises(InvalidInput, match="unknown fault code 'RACK_FULL'"):
        faults.raise_fault("RACK_FULL", 0.0, capacity=24)  # not the twin's catalogue's
