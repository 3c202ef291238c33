"""A MES job as the cell's ledger keeps it (twin/cell/ledger.py): the pieces it expects and
what each became, what the cell does at its end. Declared once: the API's models are made
from these (server/models.py), so the library and the API share the fields and the default.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Annotated, Literal

from .piece import Destination, destination_kind

AtEnd = Literal["stop", "run_on"]
#: what the cell does when a job's last piece is done: stop, or run on with the line
AT_END: tuple[AtEnd, ...] = ("stop", "run_on")
#: a job that does not say: the cell stops once its pieces are done
AT_END_DEFAULT: AtEnd = "stop"
#: what a job may say a piece is
KINDS = ("blank", "scrap")


@dataclass(frozen=True)
class JobPiece:
    """A piece a job lists, with what became of it: the newest record with its id that had
    not finished when the job came."""

    id: Annotated[int, "the line's id for the piece"]
    kind: Annotated[str, "blank or scrap as the job says; marked: a piece a next-N job "
                    "claimed, sorted by its marking"]
    status: Annotated[str, "pending until the piece is seen, then as in the record"]
    record: Annotated[int | None, "its record in the cell (`/cell/parts`: the twin's own id, "
                      "unique across restarts); null while pending"]
    sorted_as: Annotated[str | None, "blank or scrap, as the cell sorted it"]
    destination: Annotated[str, "as recorded: output, rack:slot or reject chute"]
    reason: Annotated[str, "why it was scrapped or failed"]
    rack: Annotated[str | None, "the scrap rack it lies in"]
    slot: Annotated[int | None, "the rack's slot"]
    destination_kind: Annotated[Destination | None, "where it was put down (rack: see rack "
                                "and slot); null until then, and for one that failed"] = \
        dataclasses.field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "destination_kind",
                           destination_kind(self.destination, self.rack))


@dataclass(frozen=True)
class Job:
    """A MES job and each of its pieces' status."""

    id: Annotated[str, "the MES's id for it"]
    created: Annotated[float, "when it came (epoch s)"]
    at_end: Annotated[AtEnd, "what the cell does once the job is complete: stop or run_on"]
    count: Annotated[int | None, "a job of the next N pieces: N (its pieces are listed as "
                     "they come, kind `marked`)"]
    pieces: tuple[JobPiece, ...]
    cancelled: Annotated[float | None, "when it was cancelled (epoch s); null: it was not"]
    cancelled_by: Annotated[str, "who cancelled it ('' if nobody)"]
    completed: Annotated[float | None, "when its last piece was done (epoch s); null: not yet "
                         "(or cancelled before)"]
    # derived from the pieces
    done: Annotated[int, "its pieces placed, scrapped or failed"] = dataclasses.field(
        init=False)
    complete: Annotated[bool, "every piece it asked for is done"] = dataclasses.field(
        init=False)

    def __post_init__(self) -> None:
        done = sum(p.status in ("placed", "scrapped", "failed") for p in self.pieces)
        object.__setattr__(self, "done", done)
        object.__setattr__(self, "complete", done == self.wanted)

    @property
    def wanted(self) -> int:
        """The pieces it asks for: its count, or the pieces it lists."""
        return self.count if self.count is not None else len(self.pieces)
