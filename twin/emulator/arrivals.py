"""When the host's frames reached the controller, on the controller's clock.

On time a frame arrives when it is read. After a hold-up (the machine did not run the
emulator) the frames read at once were sent over the time it was held: a stamped frame
(setpoint, heartbeat) arrived at its host stamp plus the smallest (arrival - stamp) seen, so
the controller sees them at the times they were sent and only the feedback is late."""

from __future__ import annotations

from ..link.protocol import Heartbeat, Message, Setpoint

#: a host stamp further than this (us) from the learnt offset is another host clock (a
#: restarted twin): the offset is learnt again
HOST_CLOCK_JUMP_US = 500_000


class Arrivals:
    """The host's clock as the controller learns it from the frames' stamps."""

    def __init__(self) -> None:
        self.offset: int | None = None  # arrival - host stamp, the smallest seen, us
        self.raw: int | None = None  # the last host stamp (u32) ...
        self.host_us = 0  # ... and unwrapped

    def times(self, messages: list[Message | None], floor: int, since: int, now: int,
              sizes: list[int] | None = None) -> list[int]:
        """When each of the frames read `now` reached the device, on its clock (us): on
        time, now; after a hold-up, when it was sent. A stamped frame at its host stamp plus
        the smallest (arrival - stamp) seen; other frames (and those of a host clock that
        has since changed) spread, in order and by their `sizes` (bytes; default one each),
        over the time since the last read, `since` (us), in which they were written: after a
        hold-up, a host that wrote every 10 ms is not heard as one burst. Never before
        `floor` (the last frame's arrival), never after now. The offset is learnt from the
        whole batch first: of the frames read at once after a hold-up the newest waited
        least."""
        weights = sizes if sizes is not None else [1] * len(messages)
        total = sum(weights) or 1
        stamps: list[int | None] = []
        relearnt = False
        for message in messages:
            if not isinstance(message, Setpoint | Heartbeat):
                stamps.append(None)
                continue
            delta = (message.host_time_us - (self.raw or 0)) & 0xFFFFFFFF
            self.host_us += delta - (1 << 32) if delta >= 1 << 31 else delta
            self.raw = message.host_time_us
            offset = now - self.host_us
            if self.offset is None or abs(offset - self.offset) > HOST_CLOCK_JUMP_US:
                self.offset = offset  # the first stamp, or a host with another clock
                relearnt = True
            else:
                self.offset = min(self.offset, offset)
            stamps.append(self.host_us)
        if relearnt:  # learnt from, but not trusted: read now, this batch may have waited
            stamps = [None] * len(stamps)
        arrivals, read = [], 0
        for host_us, weight in zip(stamps, weights, strict=True):
            read += weight
            if host_us is not None and self.offset is not None:
                floor = min(max(host_us + self.offset, floor), now)
            else:
                floor = min(max(since + (now - since) * read // total, floor), now)
            arrivals.append(floor)
        return arrivals

    def host_to_device_us(self) -> int | None:
        """Where the host's stamps fall on the controller's clock: a frame the host stamped
        s (us, its last clock) reached the controller at s plus this, learnt from the
        least-delayed frame; None before a stamped frame."""
        if self.offset is None or self.raw is None:
            return None
        return self.offset + self.host_us - self.raw
