"""A piece's record as the cell's ledger keeps it (twin/cell/ledger.py), and the metrics over
them: what the API, the dashboard, the webhooks and a scenario's report show of a piece.

A piece's status: "in_cell" (seen at the station, not yet done), "placed" (a blank on the
output conveyor), "scrapped" (in a rack slot, or flushed into the reject chute), "failed"
(with the reason: dropped, missing, aborted).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Literal

Status = Literal["in_cell", "placed", "scrapped", "failed"]
STATUSES: tuple[Status, ...] = ("in_cell", "placed", "scrapped", "failed")
Destination = Literal["output", "rack", "reject_chute"]


@dataclass(frozen=True)
class Piece:
    """A piece in the cell's record (a row of the pieces table): status in_cell, placed,
    scrapped or failed."""

    id: Annotated[int, "the line's id for the piece (it may come again: see record)"]
    record: Annotated[int, "the record's own number, never reused"]
    entered: Annotated[float, "s since the epoch"]
    finished: Annotated[float | None, "s since the epoch, once the piece is done"]
    status: Annotated[Status, "in_cell until the piece is placed, scrapped or failed"]
    reported: Annotated[str, "the line's marking: blank, scrap or unknown"]
    expected: Annotated[str | None, "what the MES job says, if one lists the piece"]
    sorted_as: Annotated[str | None, "blank or scrap, as the cell sorted it"]
    flags: Annotated[str, "comma-separated: unknown, mismatch"]
    reason: Annotated[str, "why it was scrapped or failed"]
    destination: Annotated[str, "output, rack:slot or reject chute"]
    rack: Annotated[str | None, "the scrap rack it lies in"]
    slot: Annotated[int | None, "the rack's slot"]
    emptied: Annotated[int, "1 once the operator emptied its rack"]
    size: Annotated[float | None, "m, measured by the vision"]
    thickness: Annotated[float | None, "m, measured by the touch"]
    attempts: Annotated[int, "picks tried"]
    retries: Annotated[int, "picks retried"]
    peak_force: Annotated[float | None, "N, the load cell's peak on the descents"]
    cycle_time: Annotated[float | None, "s"]
    # the two text fields above, structured (derived from them: the record keeps the text)
    flag_list: Annotated[tuple[str, ...], "what the cell noticed: unknown (the marking "
                         "could not be read), mismatch (a job and the marking disagree)"] = \
        dataclasses.field(init=False)
    destination_kind: Annotated[Destination | None, "where it was put down: output (the "
                                "conveyor), rack (see rack and slot) or reject_chute; null "
                                "while in the cell, and for one that failed"] = \
        dataclasses.field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "flag_list", tuple(f for f in self.flags.split(",") if f))
        object.__setattr__(self, "destination_kind",
                           destination_kind(self.destination, self.rack))


def destination_kind(destination: str, rack: str | None) -> Destination | None:
    """The kind of a recorded destination ("output", "scrap-A:0", "reject chute", "")."""
    if destination == "output":
        return "output"
    if destination == "reject chute":
        return "reject_chute"
    return "rack" if rack is not None else None


@dataclass(frozen=True)
class Metrics:
    """Over the finished pieces: counts per status; cycle time median and last (s); picks
    per minute over the last `window` finished cycles; the share of picks that held on the
    first attempt; retries in all."""

    counts: dict[str, int]
    cycle_time_median_s: float | None
    cycle_time_last_s: float | None
    picks_per_minute: float | None
    first_try_rate: float | None
    retries: int
