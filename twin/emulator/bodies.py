"""The plant's bodies: a cut piece as the line makes it, and the cell's fixed boxes in a
pybullet world (twin/emulator/plant.py builds the world of them). Frames: the arm's base
frame, z up, m."""

from __future__ import annotations

from dataclasses import dataclass

import pybullet

from ..layout import Box
from ..link.protocol import PieceKind


@dataclass(frozen=True)
class Piece:
    """A cut piece: id from the line, its true kind, square side and thickness (m)."""

    id: int
    kind: PieceKind
    size: float
    thickness: float
    hole: float = 0.0  # radius (m) of a punched hole at the centre: the cup leaks over it


def bounds(box: Box) -> tuple[list[float], list[float]]:
    """A box's low and high corners, m."""
    return ([c - h for c, h in zip(box.center, box.half_extents, strict=True)],
            [c + h for c, h in zip(box.center, box.half_extents, strict=True)])


def static_box(client: int, box: Box) -> int:
    """A fixed (mass 0) box body in a pybullet world."""
    shape = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=box.half_extents,
                                          physicsClientId=client)
    return pybullet.createMultiBody(0, shape, basePosition=box.center, physicsClientId=client)
