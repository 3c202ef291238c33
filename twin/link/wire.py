"""A serial line inside one process, on a clock: what a scenario puts between the twin's
link and the emulated controller where live they have a pty between them.

It is no kinder than the real line: each direction carries `baudrate` / 10 bytes a second
(8N1: a start and a stop bit per byte); the controller has a byte once its last bit is in,
the host a packet of up to 64 bytes (a USB bridge's: the board's ATmega16U2, an FTDI) once
its last byte is; and the host's receive buffer holds `buffer` bytes (a controller that
writes into a full one loses the frame, as it would through a USB bridge nobody reads). The
host's end reads as pyserial's does: `read(n)` waits for n bytes or its timeout. Unplugged
(`close()` on the device end), the host's reads and writes fail as pyserial's do on a
vanished port, until it is plugged in again and reopened.

    wire = Wire(clock)
    link = SerialLink("wire://", opener=wire.host)   # the twin's end
    Emulator(settings, clock, wire.device)            # the controller's end
"""

from __future__ import annotations

import threading
from collections import deque

import serial

from ..clock import Clock

#: what a pty or a USB bridge's driver buffers for a reader that does not read, bytes
HOST_BUFFER = 4096
#: a full-speed USB bulk packet, bytes: the host receives the line's bytes in these
USB_PACKET = 64


class _Line:
    """One direction: bytes on their way, there at the end of the last bit of their
    `packet` (one byte, or a USB packet cut from one write)."""

    def __init__(self, clock: Clock, byte_s: float, packet: int = 1) -> None:
        self.clock = clock
        self.byte_s = byte_s
        self.packet = packet
        self.free_at = 0.0  # when the line has sent everything written so far, s
        self.chunks: deque[tuple[float, bytes]] = deque()  # (when its first byte is in, data)
        self.pending = 0  # bytes written and not yet read
        self.head_taken = 0  # of the first chunk, bytes read already
        self.written = threading.Event()

    def put(self, data: bytes) -> None:
        start = max(self.clock.now(), self.free_at)
        self.free_at = start + len(data) * self.byte_s
        self.chunks.append((start + self.byte_s, bytes(data)))
        self.pending += len(data)
        self.written.set()

    def _in(self, first: float, data: bytes, now: float) -> int:
        """How many of a chunk's bytes are there at `now` (whole packets, or all)."""
        if first > now:
            return 0
        whole = int((now - first) / self.byte_s + 1e-9) + 1
        return len(data) if whole >= len(data) else whole // self.packet * self.packet

    def arrived(self) -> int:
        """How many bytes are there for the reader now."""
        now, count = self.clock.now(), -self.head_taken
        for first, data in self.chunks:
            there = self._in(first, data, now)
            count += there
            if there < len(data):
                break
        return max(count, 0)

    def take(self, limit: int) -> bytes:
        """Up to `limit` bytes of those there now."""
        count, out = min(limit, self.arrived()), bytearray()
        while count > 0:
            _, data = self.chunks[0]
            part = data[self.head_taken:self.head_taken + count]
            out += part
            count -= len(part)
            self.head_taken += len(part)
            if self.head_taken == len(data):
                self.chunks.popleft()
                self.head_taken = 0
        self.pending -= len(out)
        return bytes(out)

    def next_at(self) -> float | None:
        """When more bytes will be there, s; None if none are on their way."""
        now = self.clock.now()
        for first, data in self.chunks:
            there = self._in(first, data, now)
            if there < len(data):  # the end of its next packet
                return first + (min(there + self.packet, len(data)) - 1) * self.byte_s
        return None

    def clear(self) -> None:
        self.chunks.clear()
        self.pending = self.head_taken = 0


class HostEnd:
    """The host's end, with the part of pyserial's Serial that the link uses."""

    def __init__(self, wire: Wire) -> None:
        self._wire = wire
        self.timeout = 0.02  # s, as the link opens a port
        self.is_open = True

    @property
    def in_waiting(self) -> int:
        self._check()
        return self._wire.to_host.arrived()

    def read(self, size: int = 1) -> bytes:
        """`size` bytes, or fewer once `timeout` (s, on the wire's clock) has passed, as
        pyserial's read."""
        line, clock = self._wire.to_host, self._wire.clock
        deadline, out = clock.now() + self.timeout, bytearray()
        while True:
            self._check()
            out += line.take(size - len(out))
            if len(out) >= size or clock.now() >= deadline - 1e-9:  # (a float's rounding)
                return bytes(out)
            line.written.clear()
            due = line.next_at()
            until = deadline if due is None else min(due, deadline)
            # (at least a microsecond: a byte due a rounding error from now is there then)
            clock.wait(line.written, max(until - clock.now(), 1e-6))

    def write(self, data: bytes) -> int:
        self._check()
        self._wire.to_device.put(data)
        return len(data)

    def close(self) -> None:
        self.is_open = False

    def _check(self) -> None:
        if not self.is_open or not self._wire.plugged:
            raise serial.SerialException("device reports readiness to read but returned no "
                                         "data (device disconnected or multiple access on "
                                         "port?)")


class DeviceEnd:
    """The controller's end (twin/emulator/port.py's DeviceWire): never blocks."""

    def __init__(self, wire: Wire) -> None:
        self._wire = wire

    def read(self) -> bytes:
        line = self._wire.to_device
        return line.take(line.pending)

    def write(self, data: bytes) -> bool:
        line = self._wire.to_host
        if not self._wire.plugged or line.pending + len(data) > self._wire.buffer:
            return False
        line.put(data)
        return True

    def close(self) -> None:
        self._wire.plugged = False
        self._wire.to_host.clear()
        self._wire.to_device.clear()

    def open(self) -> None:
        self._wire.plugged = True


class Wire:
    """Both ends of one line; `host()` opens the host's end (as the link's opener)."""

    def __init__(self, clock: Clock, baudrate: int = 1_000_000, buffer: int = HOST_BUFFER
                 ) -> None:
        self.clock = clock
        self.buffer = buffer
        byte_s = 10.0 / baudrate
        self.to_host = _Line(clock, byte_s, USB_PACKET)
        self.to_device = _Line(clock, byte_s)
        self.plugged = True
        self.device = DeviceEnd(self)

    def host(self) -> HostEnd:
        """Open the host's end (pyserial's SerialException while unplugged)."""
        if not self.plugged:
            raise serial.SerialException("could not open port: no such device")
        return HostEnd(self)
