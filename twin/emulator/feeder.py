"""The production line upstream of the cell and the pick station's vision sensor.

The line cuts pieces of several sizes and thicknesses, marks each as a good blank or scrap
(some marks cannot be read) and puts them on the input conveyor one at a time, turned and
offset a little. Some pieces have a punched hole at their centre, where the cup first lands:
the cup leaks there and the sequencer has to search beside it (the injected pick failures).
The vision sensor reports the piece lying at the station: id, marking, side, centre and yaw,
with a little noise; never its thickness.

A real line's numbering does not start again when the twin does: given a counter file, the
feeder numbers on from the id it holds and writes the next one after each piece it lays down.
"""

from __future__ import annotations

import math
import os
import random
import sys
from dataclasses import dataclass
from pathlib import Path

from ..link.protocol import BeltMode, Part, PieceKind
from .bodies import Piece
from .plant import Plant

#: how far (m) from the belt's upstream end a new piece is laid down
LAY_DOWN = 0.03
#: the vision sensor's position noise (standard deviation, m) and its yaw noise (rad)
VISION_NOISE_M = 0.0005
VISION_NOISE_RAD = 0.005


@dataclass(frozen=True)
class StreamSettings:
    """The line's piece stream: how many pieces, the fractions of scrap, unreadable marks
    and holed pieces, the side and thickness ranges (m), the hole's radius (m)."""

    count: int = 0
    seed: int = 0
    scrap: float = 0.3
    unknown: float = 0.05
    holed: float = 0.0
    sizes: tuple[float, float] = (0.04, 0.15)
    thickness: tuple[float, float] = (0.003, 0.02)
    hole_radius: float = 0.003
    first_id: int = 1001

    def __post_init__(self) -> None:
        fractions = (self.scrap, self.unknown, self.holed)
        if self.count < 0 or not all(0.0 <= f <= 1.0 for f in fractions):
            raise ValueError("count >= 0 and fractions in [0, 1]")


#: how far below the belt's top a piece's centre may lie and still be on the belt, m (a
#: piece flushed off its end lies on the floor under it, 0.7 m below: the line feeds on)
BELT_BAND = 0.02


class Feeder:
    """Lays the stream's pieces on the input belt while it indexes and an empty belt asks for
    one; reports the piece at the station."""

    def __init__(self, plant: Plant, settings: StreamSettings, counter: Path | None = None
                 ) -> None:
        """counter: a file holding the line's next id, kept across restarts (None: the
        stream's own first_id every time)."""
        self.plant = plant
        self.settings = settings
        self.counter = counter
        self.first_id = _next_id(counter, settings.first_id)
        self.random = random.Random(settings.seed)  # the piece stream: the same for a seed
        self.noise = random.Random(settings.seed + 1)  # vision noise, drawn per report
        self.fed = 0
        self.log: list[Piece] = []  # every piece laid down, for the test-only truth channel
        self.unreadable: set[int] = set()  # ids whose marking the vision cannot read

    @property
    def remaining(self) -> int:
        return self.settings.count - self.fed

    def step(self) -> None:
        plant = self.plant
        if plant.belt_mode != BeltMode.INDEX or self.remaining <= 0:
            return
        belt = plant.layout.belt
        held = plant.held[0] if plant.held else None
        for body, position in plant.positions():
            if body != held and belt.contains_xy(position[0], position[1]) and \
                    belt.top - BELT_BAND < position[2] < belt.top + 0.05:
                return  # one piece on the belt at a time (not one on the floor under it)
        self._lay_down()

    def _lay_down(self) -> None:
        s, r, plant = self.settings, self.random, self.plant
        size = r.uniform(*s.sizes)
        thickness = r.uniform(*s.thickness)
        kind = PieceKind.SCRAP if r.random() < s.scrap else PieceKind.BLANK
        piece_id = self.first_id + self.fed
        if r.random() < s.unknown:
            self.unreadable.add(piece_id)
        hole = s.hole_radius if r.random() < s.holed else 0.0
        belt = plant.layout.belt
        x = belt.center[0] - belt.half_extents[0] + size / 2 * math.sqrt(2) + LAY_DOWN
        y = plant.layout.pick_station[1] + r.uniform(-0.01, 0.01)
        body = plant.spawn_part(x, y, size, thickness, r.uniform(-math.pi / 4, math.pi / 4),
                                kind, piece_id, hole)
        self.log.append(plant.pieces[body])
        self.fed += 1
        if self.counter is not None:
            _keep_next_id(self.counter, piece_id + 1)

    def report(self) -> Part | None:
        """The vision sensor's view of the piece lying still at the station, if any."""
        plant = self.plant
        body = plant.station_piece()
        if body is None or plant.belt_mode == BeltMode.FLUSH:
            return None
        velocity = plant.piece_velocity(body)
        if velocity > 0.005:
            return None
        piece = plant.pieces[body]
        position, yaw = plant.piece_pose(body)
        r = self.noise
        kind = PieceKind.UNKNOWN if piece.id in self.unreadable else piece.kind
        yaw = (yaw + r.gauss(0.0, VISION_NOISE_RAD) + math.pi / 4) % (math.pi / 2) - math.pi / 4
        return Part(piece.id, kind, piece.size + r.gauss(0.0, VISION_NOISE_M),
                    position[0] + r.gauss(0.0, VISION_NOISE_M),
                    position[1] + r.gauss(0.0, VISION_NOISE_M), yaw)


def _next_id(counter: Path | None, first: int) -> int:
    """The id a counter file holds; `first` without one, or for a file that is not an id
    (said on stderr: the emulator's log)."""
    if counter is None or not counter.exists():
        return first
    text = counter.read_text(errors="replace").strip()
    if text.isdigit() and int(text) < 2**32:
        return int(text)
    print(f"armtwin emulator: the line's counter {counter} holds {text[:40]!r}, not an id: "
          f"numbering from {first}", file=sys.stderr)
    return first


def _keep_next_id(counter: Path, next_id: int) -> None:
    """Write the line's next id whole or not at all (a new file renamed over the old one);
    a disk that refuses is said once per piece on stderr, and the line runs on."""
    fresh = counter.with_name(counter.name + ".new")
    try:
        fresh.write_text(f"{next_id}\n")
        os.replace(fresh, counter)
    except OSError as exc:
        print(f"armtwin emulator: the line's counter {counter} cannot be written: {exc}",
              file=sys.stderr)
