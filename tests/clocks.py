"""A clock the test sets (twin/clock.py's Clock): time stands still until the test moves
it, and a sleep or a wait moves it by its length at once."""

from __future__ import annotations

import threading


class SetClock:
    """now() starts at 0 s, wall() at `wall` (epoch s) and they move together."""

    def __init__(self, wall: float = 1000.0) -> None:
        self.t = 0.0
        self.origin = wall

    def now(self) -> float:
        return self.t

    def wall(self) -> float:
        return self.origin + self.t

    def set_wall(self, wall: float) -> None:
        self.t = wall - self.origin

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)

    def wait(self, event: threading.Event, timeout: float) -> bool:
        if not event.is_set():
            self.t += max(0.0, timeout)
        return event.is_set()
