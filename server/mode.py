"""The operating mode: who owns the arm, the operator (manual: jogs and plans) or the cell's
sequencer (auto). One selector, as a cell's key switch: in auto manual motion is refused, in
manual the cell's start, step and resume. It is switched by the holder of the control lease,
with the cell stopped and the arm at rest; it starts as the `mode` setting says (manual)."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from twin.errors import Conflict

Mode = Literal["manual", "auto"]
#: why an action is refused in the other mode, by the mode it needs
NEEDS = {"manual": "auto mode: the cell owns the arm; switch to manual first",
         "auto": "manual mode: switch to auto for the cell to run"}


@dataclass(frozen=True)
class ModeState:
    """The mode, since when (epoch s) and who switched it ("" at the start)."""

    mode: Mode
    since: float
    by: str


class OperatingMode:
    """The selector (thread-safe)."""

    def __init__(self, initial: Mode = "manual",
                 clock: Callable[[], float] = time.time) -> None:
        self.clock = clock
        self._state = ModeState(initial, clock(), "")
        self._lock = threading.Lock()

    def current(self) -> ModeState:
        return self._state

    def switch(self, mode: Mode, by: str, cell: str, lifecycle: str) -> ModeState:
        """To `mode` (unchanged if it is the mode already); Conflict while the cell is not
        stopped (`cell`: its mode) or the arm moves (`lifecycle`: the twin's)."""
        with self._lock:
            if mode == self._state.mode:
                return self._state
            if cell != "stopped":
                raise Conflict(f"the cell is {cell}: stop it first, then switch to {mode}",
                               state=f"cell {cell}")
            if lifecycle in ("moving", "jogging"):
                raise Conflict(f"the arm is {lifecycle}: stop it first, then switch to {mode}",
                               state=lifecycle)
            self._state = ModeState(mode, self.clock(), by)
            return self._state

    def require(self, mode: Mode) -> None:
        """Conflict (state: the mode now) unless the selector is at `mode`."""
        now = self._state.mode
        if now != mode:
            raise Conflict(NEEDS[mode], state=now)
