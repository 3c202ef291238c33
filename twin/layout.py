"""The cell's fixed geometry, known to the twin by configuration (never read from the plant):
the belt, the pick station, fixed obstacles and the workspace boundary. Metres, base frame.
The cell issue extends this into the full layout settings file."""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class Box:
    """An axis-aligned box: centre and half extents, m."""

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]

    @property
    def top(self) -> float:
        return self.center[2] + self.half_extents[2]


@dataclass(frozen=True)
class CellLayout:
    """belt: the input conveyor; pick_station (x, y) and pick_radius: where the part sensor
    looks; obstacles: fixed boxes; workspace: the box every link frame must stay inside."""

    belt: Box = Box((0.0, 0.9, -0.035), (0.6, 0.15, 0.025))
    pick_station: tuple[float, float] = (0.0, 0.9)
    pick_radius: float = 0.06
    obstacles: tuple[Box, ...] = field(default_factory=tuple)
    workspace: Box = Box((0.0, 0.0, 0.35), (1.25, 1.25, 1.1))
