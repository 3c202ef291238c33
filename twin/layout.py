"""The cell's fixed geometry, known to the twin by configuration (never read from the plant):
the input conveyor with its pick station, the output conveyor, the scrap racks and their
slots, fixed obstacles, the floor and the workspace boundary. Metres, the arm's base frame.

One file holds it (`urdf/cell.toml`); the emulator's plant, the twin's shadow, the cell's
sequencer and the 3D view all load the same file.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .description import URDF_DIR
from .errors import DescriptionError

DEFAULT_CELL = URDF_DIR / "cell.toml"


@dataclass(frozen=True)
class Box:
    """An axis-aligned box: centre and half extents, m."""

    center: tuple[float, float, float]
    half_extents: tuple[float, float, float]

    @property
    def top(self) -> float:
        return self.center[2] + self.half_extents[2]

    def contains_xy(self, x: float, y: float, margin: float = 0.0) -> bool:
        """Whether (x, y) lies over the box, at least `margin` (m) inside its edges."""
        return (abs(x - self.center[0]) <= self.half_extents[0] - margin
                and abs(y - self.center[1]) <= self.half_extents[1] - margin)


@dataclass(frozen=True)
class Conveyor:
    """A belt (its box's top is the surface) running along `direction` (unit (x, y)) at
    `speed` m/s; `spot` is the pick station (input) or the place spot (output), (x, y); the
    input belt, which the controller drives, is due for its service after `service_h` hours
    running (the condition monitor's)."""

    box: Box
    speed: float
    spot: tuple[float, float]
    direction: tuple[float, float]
    service_h: float = 2000.0


@dataclass(frozen=True)
class Rack:
    """A scrap rack: a shelf (box) with slots at (x, y), each taking a stack of up to
    `capacity` pieces."""

    name: str
    box: Box
    slots: tuple[tuple[float, float], ...]
    capacity: int


@dataclass(frozen=True)
class Cup:
    """The bellows suction cup: lip radius, stroke and spring rate (N/m), and the seal's
    gap and edge overhang tolerances, m; its wear limits (the condition monitor's,
    twin/health/): worn when the vacuum it holds a piece with is weaker than `worn_kpa`
    (gauge) or when it takes longer than `worn_evacuation_s` to seal; its vacuum gauge is
    due for zeroing once it reads more than `gauge_zero_kpa` off at atmosphere; its vacuum
    pump is due for its service after `pump_service_h` hours running."""

    radius: float
    stroke: float
    rate: float
    seal_gap: float
    seal_overhang: float
    worn_kpa: float = -50.0
    worn_evacuation_s: float = 0.25
    gauge_zero_kpa: float = 2.0
    pump_service_h: float = 5000.0

    @property
    def area(self) -> float:
        """The lip's face area, m^2."""
        return math.pi * self.radius**2


@dataclass(frozen=True)
class CellLayout:
    """The cell: input and output conveyors, racks, obstacles, workspace box, floor height,
    the suction cup; sensor_radius: how close (m) to the station a piece's centre trips the
    light barrier; link_errors_per_h: the rate of the serial link's errors (CRC errors and the
    controller's receive overruns, per hour) past which its cable is due for a look (the
    condition monitor's, twin/health/)."""

    input: Conveyor
    output: Conveyor
    racks: tuple[Rack, ...]
    obstacles: tuple[Box, ...]
    workspace: Box
    floor_z: float
    sensor_radius: float
    cup: Cup
    link_errors_per_h: float = 60.0

    @property
    def belt(self) -> Box:
        """The input conveyor's box."""
        return self.input.box

    @property
    def pick_station(self) -> tuple[float, float]:
        return self.input.spot

    def fixed_boxes(self) -> tuple[Box, ...]:
        """Every fixed body of the cell: conveyors, racks and obstacles."""
        return (self.input.box, self.output.box, *(r.box for r in self.racks), *self.obstacles)


def load_layout(path: Path = DEFAULT_CELL) -> CellLayout:
    """The layout in a cell file; DescriptionError naming the entry that is wrong."""
    try:
        data = tomllib.loads(Path(path).read_text())
        layout = CellLayout(
            input=_conveyor(data["input"], "station", (1.0, 0.0)),
            output=_conveyor(data["output"], "place", (0.0, 1.0)),
            racks=tuple(_rack(r) for r in data.get("racks", [])),
            obstacles=tuple(_box(b) for b in data.get("obstacles", [])),
            workspace=_box(data["workspace"]),
            floor_z=float(data["floor_z"]),
            sensor_radius=float(data["input"]["sensor_radius"]),
            cup=_cup(data["cup"]),
            link_errors_per_h=_link_limit(data.get("link", {})))
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise DescriptionError(f"cannot read the cell file {path}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise DescriptionError(f"cell file {path}: missing or malformed entry {exc}") from None
    _validate(layout, path)
    return layout


def _floats(values: Any, n: int, what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != n or not all(math.isfinite(v) for v in out):
        raise ValueError(f"{what} must be {n} finite numbers, got {values!r}")
    return out


def _box(data: dict[str, Any]) -> Box:
    center = _floats(data["center"], 3, "center")
    half = _floats(data["half_extents"], 3, "half_extents")
    if min(half) <= 0:
        raise ValueError(f"half_extents must be positive, got {half}")
    return Box(center, half)  # type: ignore[arg-type]


def _conveyor(data: dict[str, Any], spot: str, direction: tuple[float, float]) -> Conveyor:
    speed, service_h = float(data["speed"]), float(data.get("service_h", 2000.0))
    if not 0 < speed <= 2.0:
        raise ValueError(f"speed must be in (0, 2] m/s, got {speed}")
    if not 0.0 < service_h < 1e6:
        raise ValueError(f"service_h must be in (0, 1e6) h, got {service_h}")
    return Conveyor(_box(data), speed, _floats(data[spot], 2, spot), direction,  # type: ignore[arg-type]
                    service_h)


def _rack(data: dict[str, Any]) -> Rack:
    capacity = int(data["capacity"])
    slots = tuple(_floats(s, 2, "slot") for s in data["slots"])
    if capacity < 1 or not slots:
        raise ValueError(f"rack {data.get('name')!r} needs slots and a capacity >= 1")
    return Rack(str(data["name"]), _box(data), slots, capacity)  # type: ignore[arg-type]


def _cup(data: dict[str, Any]) -> Cup:
    wear = {k: float(data[k]) for k in ("worn_kpa", "worn_evacuation_s", "gauge_zero_kpa",
                                         "pump_service_h") if k in data}
    cup = Cup(*(float(data[k]) for k in ("radius", "stroke", "rate", "seal_gap",
                                         "seal_overhang")), **wear)
    if min(cup.radius, cup.stroke, cup.rate, cup.seal_gap) <= 0 or cup.seal_overhang < 0:
        raise ValueError(f"cup values must be positive, got {cup}")
    if not (-100.0 < cup.worn_kpa < 0.0 and 0.0 < cup.worn_evacuation_s < 10.0
            and 0.0 < cup.gauge_zero_kpa < 20.0 and 0.0 < cup.pump_service_h < 1e6):
        raise ValueError(f"the cup's wear limits are out of range (worn_kpa in (-100, 0) "
                         f"kPa, worn_evacuation_s in (0, 10) s, gauge_zero_kpa in (0, 20) "
                         f"kPa, pump_service_h in (0, 1e6) h), got {cup}")
    return cup


def _link_limit(data: dict[str, Any]) -> float:
    limit = float(data.get("errors_per_h", 60.0))
    if not 0.0 < limit < 1e6:
        raise ValueError(f"the link's errors_per_h must be in (0, 1e6) per hour, got {limit}")
    return limit


def _validate(layout: CellLayout, path: Path) -> None:
    spots = [("the pick station", layout.input.spot, layout.input.box),
             ("the output place spot", layout.output.spot, layout.output.box)]
    spots += [(f"{r.name} slot {i}", s, r.box) for r in layout.racks
              for i, s in enumerate(r.slots)]
    for what, (x, y), box in spots:
        if not box.contains_xy(x, y):
            raise DescriptionError(f"cell file {path}: {what} ({x}, {y}) is not on its box")
