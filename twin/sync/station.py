"""The pick station in the twin's own terms, translated from the wire once, by the loop: the
vision's report of the piece lying there and the input conveyor's modes. The cell works in
these, never in the protocol's types (tests/test_layers.py)."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum


class Marking(StrEnum):
    """What the line's marking on a piece says (UNKNOWN: it could not be read)."""

    UNKNOWN = "unknown"
    BLANK = "blank"
    SCRAP = "scrap"


class Belt(StrEnum):
    """The input conveyor: stopped, indexing the next piece to the station, or running the
    piece at the station on into the reject chute."""

    STOP = "stop"
    INDEX = "index"
    FLUSH = "flush"


@dataclass(frozen=True)
class PieceReport:
    """The station's report of the piece lying there: the line's id and marking, its
    measured side (m), centre (x, y, m, base frame) and yaw (rad)."""

    part_id: int
    kind: Marking
    size: float
    x: float
    y: float
    yaw: float
