"""The cell's state as the API and the dashboard show it: its run state (stopped, running,
paused, stopping, or waiting for the operator: not the operating mode, manual or auto, which
server/mode.py holds), its phase (the cycle's), the operator's prompt and the racks."""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from .piece import Metrics, Piece


class RunState(StrEnum):
    """Whether the cell runs: the operator's start, pause and stop, and its prompts."""

    STOPPED = "stopped"
    RUNNING = "running"
    PAUSED = "paused"
    STOPPING = "stopping"  # finishing the cycle, then stopped
    OPERATOR = "operator"  # waiting for the operator's decision


class Phase(StrEnum):
    IDLE = "idle"
    WAIT_PART = "wait_part"
    APPROACH = "approach"
    DESCEND = "descend"
    GRIP = "grip"
    LIFT = "lift"
    TRANSFER = "transfer"
    PLACE = "place"
    RELEASE = "release"
    RETREAT = "retreat"



@dataclass(frozen=True)
class Prompt:
    """A question to the operator: the fault, the piece, and the answers allowed."""

    code: str
    piece_id: int | None
    message: str
    actions: tuple[str, ...]


@dataclass(frozen=True)
class RackSlot:
    rack: str
    slot: int
    pieces: int
    capacity: int
    height_m: float


@dataclass(frozen=True)
class CellStatus:
    """The cell as the API and the dashboard show it."""

    run_state: RunState
    phase: Phase
    piece: Piece | None
    prompt: Prompt | None
    cycles: int
    metrics: Metrics
    racks: tuple[RackSlot, ...]
    message: str
    running_s: float = 0.0  # how long the cell has run since this server started (s)
    picks_per_minute_running: float | None = None  # cycles done / running_s, per minute
    time: float = 0.0  # when it was taken (wall, epoch s, the cell's clock)
