"""The controller's frames to the host: numbered per message type, through the injected
faults (a dropped frame, a flipped bit, added latency), written to the line when due."""

from __future__ import annotations

import random
from collections import deque

from ..clock import Clock
from ..link.framing import encode_frame
from ..link.protocol import Ack, Part, State, Status, encode
from .control import Faults
from .port import DevicePort


class Outbox:
    """Frames waiting for their time on the line; `counters` (the emulator's) count them."""

    def __init__(self, faults: Faults, chance: random.Random, clock: Clock,
                 counters: dict[str, int]) -> None:
        self.faults, self.chance, self.clock, self.counters = faults, chance, clock, counters
        self.frames: deque[tuple[float, bytes]] = deque()  # (when it may go, s; the frame)
        self.seq: dict[int, int] = {}  # per message type, so gaps in STATE show loss

    def message(self, message: State | Ack | Part | Status, first: bool = False) -> None:
        """A message framed with its type's next number; `first`: ahead of the queue (an
        e-stop's answer)."""
        kind, payload = encode(message)
        seq = self.seq[kind] = (self.seq.get(kind, 0) + 1) & 0xFFFF
        self.frame(bytearray(encode_frame(kind, seq, payload)), first)

    def frame(self, frame: bytearray, first: bool = False) -> None:
        """One outgoing frame's bytes through the injected faults to the queue."""
        if self.chance.random() < self.faults.drop:
            self.counters["tx_dropped"] += 1
            return
        if self.chance.random() < self.faults.corrupt:
            frame[self.chance.randrange(1, len(frame) - 1)] ^= 1 << self.chance.randrange(8)
        entry = (self.clock.now() + self.faults.latency_ms / 1000.0, bytes(frame))
        if first:
            self.frames.appendleft(entry)
        else:
            self.frames.append(entry)

    def clear(self) -> None:
        """Unplugged: what waited is gone with the line."""
        self.frames.clear()

    def flush(self, port: DevicePort | None) -> None:
        """Write the frames that are due to `port` (none while unplugged)."""
        now = self.clock.now()
        while self.frames and self.frames[0][0] <= now and port is not None:
            _, frame = self.frames.popleft()
            if port.write(frame):
                self.counters["tx_frames"] += 1
            else:  # the host is not reading: its buffer is full
                self.counters["tx_overflow"] += 1
