"""The cell's own faults: warnings and errors that stop nothing by themselves (the cell waits
for the operator's answer), raised through the twin so that they stand in its one fault list
beside the twin's (twin/record/faults.py), resolved by the operator's answer."""

from __future__ import annotations

from ..record.faults import FaultSpec, Severity

CELL_FAULTS: dict[str, FaultSpec] = {spec.code: spec for spec in (
    FaultSpec("PICK_FAILED", Severity.WARNING, None, "cell",
              "piece {part_id}: no seal after {attempts} attempts (vacuum {vacuum_kpa:.1f} kPa)",
              "the operator resolves it in the cell panel (retry, scrap, abort)"),
    FaultSpec("PART_MISSING", Severity.WARNING, None, "cell",
              "piece {part_id} is no longer at the pick station",
              "the operator resolves it in the cell panel"),
    FaultSpec("PIECE_UNACCOUNTED", Severity.WARNING, None, "cell",
              "piece {part_id} was in the cell when it last stopped and is not accounted for",
              "the operator says where it is in the cell panel (continue: still on the line; "
              "scrap: taken out)"),
    FaultSpec("PIECE_REPEATED", Severity.WARNING, None, "cell",
              "piece {part_id} at the station is recorded as {status} already",
              "the operator decides in the cell panel (retry: a new piece with that id; scrap: "
              "into the reject chute; abort)"),
    FaultSpec("RACK_FULL", Severity.WARNING, None, "cell",
              "every scrap rack slot is full ({capacity} pieces)",
              "the operator empties the racks and resolves it in the cell panel"),
    FaultSpec("PART_DROPPED", Severity.ERROR, None, "cell",
              "piece {part_id} dropped during {phase} (vacuum {vacuum_kpa:.1f} kPa)",
              "the operator resolves it in the cell panel"),
    FaultSpec("MOTION_FAILED", Severity.WARNING, None, "cell",
              "a cell move failed: {reason}", "the operator resets the twin and retries"),
    FaultSpec("CELL_RECORD_FAILED", Severity.ERROR, None, "cell",
              "the cell's record cannot be written: {reason}; the cell stopped",
              "space is freed and the cell started again (it writes what waits first)"),
)}
