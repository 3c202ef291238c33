"""The cell's decisions, pure functions of what it knows: how a piece is sorted, where it goes
(the output conveyor or a free scrap rack slot), where a pick is tried, how high the arm
travels between stations, whether a path keeps clear of the scrap stacks."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..layout import CellLayout, Cup
from ..sync.station import Marking, PieceReport

#: (rack, slot) -> (pieces stacked there, the stack's height, m): the ledger's rack_stacks()
Stacks = dict[tuple[str, int], tuple[int, float]]


@dataclass(frozen=True)
class Destination:
    """Where a piece is put down: a scrap rack's slot (rack, slot), or the output conveyor
    (both None); the spot (x, y) and the surface's height there, m (base frame)."""

    rack: str | None
    slot: int | None
    spot: tuple[float, float]
    surface: float

    @property
    def name(self) -> str:
        """As the ledger records it: "output", or "rack:slot"."""
        return "output" if self.rack is None else f"{self.rack}:{self.slot}"


def sort_piece(part: PieceReport, expected: str | None) -> tuple[str, list[str]]:
    """"blank" or "scrap", and flags: the MES job's word (`expected`) decides, else the
    line's marking; an unreadable marking is scrap, flagged "unknown"; a job that contradicts
    the marking is flagged "mismatch"."""
    flags: list[str] = []
    marked = {Marking.BLANK: "blank", Marking.SCRAP: "scrap"}.get(part.kind)
    if marked is None:
        flags.append("unknown")
    if expected is not None:
        if marked is not None and marked != expected:
            flags.append("mismatch")
        return expected, flags
    return marked or "scrap", flags


def search_points(part: PieceReport, cup: Cup, offset: float,
                  retries: int) -> list[tuple[float, float]]:
    """The pick points (x, y) m: the vision's centre, then up to `retries` points `offset`
    beside it along the piece's own axes and diagonals, never so far that the lip would
    leave the piece."""
    reach = max(0.0, min(offset, part.size / 2 - cup.radius + cup.seal_overhang - 0.002))
    c, s = math.cos(part.yaw), math.sin(part.yaw)
    points = [(part.x, part.y)]
    for ox, oy in ((1, 0), (-1, 0), (0, 1), (0, -1), (1, 1), (-1, -1), (1, -1), (-1, 1)):
        if len(points) > retries:
            break
        norm = reach / math.hypot(ox, oy)
        points.append((part.x + norm * (c * ox - s * oy), part.y + norm * (s * ox + c * oy)))
    return points


def destination(sorted_as: str, layout: CellLayout, stacks: Stacks) -> Destination | None:
    """A blank goes to the output conveyor, scrap to the first rack slot with room; None
    when every slot is full."""
    if sorted_as == "blank":
        return Destination(None, None, layout.output.spot, layout.output.box.top)
    for rack in layout.racks:
        for i, spot in enumerate(rack.slots):
            count, height = stacks.get((rack.name, i), (0, 0.0))
            if count < rack.capacity:
                return Destination(rack.name, i, spot, rack.box.top + height)
    return None


def travel_z(layout: CellLayout, stacks: Stacks, transfer_z: float, thickness: float) -> float:
    """The lip's height (m) for moves between stations: transfer_z, or higher so that a
    held piece `thickness` m thick clears the tallest scrap stack in the racks by 30 mm."""
    tops = [rack.box.top + stacks.get((rack.name, i), (0, 0.0))[1]
            for rack in layout.racks for i in range(len(rack.slots))]
    return max([transfer_z] + [top + thickness + 0.03 for top in tops])


def clear_of_stacks(layout: CellLayout, stacks: Stacks, path: np.ndarray, below: float,
                    reach: float, margin: float = 0.01) -> bool:
    """Whether a path of the lip (N, 3; m, base frame) keeps what hangs below it (`below`
    m: a held piece's bottom, 0 for the empty cup) `margin` m above the top of every scrap
    stack it passes within `reach` m of sideways (the held piece's and a stacked piece's
    half diagonals). The shadow knows the racks, not what lies on them."""
    for rack in layout.racks:
        for i, (sx, sy) in enumerate(rack.slots):
            count, height = stacks.get((rack.name, i), (0, 0.0))
            if count == 0:
                continue
            near = np.hypot(path[:, 0] - sx, path[:, 1] - sy) < reach
            if np.any(path[near, 2] - below < rack.box.top + height + margin):
                return False
    return True
