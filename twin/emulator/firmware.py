"""The emulator with the firmware in place of the Python controller model: the very ELF one
would flash runs on a simulated ATmega2560 (twin/emulator/chip.py), between the same pty and
the same pybullet plant.

Each control period the chip runs one period of its own time, cycle-accurate: the bytes the
host wrote reach its UART (at 1,000,000 baud, as the board's), its step pulses move the
plant's joints (a stalled joint misses them: the firmware, without encoders, cannot tell),
and the plant's vacuum, load cell, limit switches, light barrier and e-stop button drive its
pins. What it sends goes to the host frame by frame, through the injected faults. The cell's
vision reports (PART) are not the board's: the emulator still makes them, between frames.

Time: the chip is paced to the host. The chip never waits; this process sometimes does. When
it falls behind, the chip's overdue periods run back to back and each host frame enters the
UART at the chip time it was sent (as the emulator's model gets it, server.py `_arrival`),
not all at once when the pty is read: the firmware sees the host's heartbeats as the host
sent them, so its watchdog trips on a host that went quiet, never on an emulator that was
held up. Held up past a second, the chip does not run the time given up: its clock loses
it, as a slower chip's would, and the frames that waited reach it at once. How far behind
the emulator fell is the truth's `max_behind_us`, the time given up `lost_us`. On a virtual
clock (twin/lockstep.py) none of this arises: the chip's time is the clock's, and the host
waits for it.

The steppers know where the joints are only from where they started: the firmware assumes
the arm powers up parked in the "home" pose (firmware/core/controller.h kParkPose) until its
homing cycle finds the switches. Its steps move the plant's joints from wherever they stood
at power-up (the settings' `start`, parked by default; after the power goes (vanish), the
arm's brakes hold wherever it stood): the firmware's counts are off by the difference until
it homes, as on a real arm without encoders.
"""

from __future__ import annotations

import contextlib
import json
import struct
from collections import deque
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from ..clock import REAL, Clock
from ..link.framing import Decoder
from ..link.protocol import (
    COUNTS_PER_RAD,
    FORMATS,
    ControllerState,
    Kind,
    Message,
    ProtocolError,
    decode,
)
from .chip import CLOCK_HZ, Chip
from .port import DeviceWire
from .server import Emulator, EmulatorSettings

#: a STATE payload's length, and where its controller state byte lies (after the inputs)
STATE_BYTES, STATE_AT = FORMATS[Kind.STATE].size, struct.calcsize("<I4i4fffB")


class FirmwareEmulator(Emulator):
    """Runs `elf` on the simulated chip behind the pty, with the plant, until `stop()`."""

    def __init__(self, settings: EmulatorSettings, elf: Path, clock: Clock = REAL,
                 wire: DeviceWire | None = None) -> None:
        """clock, wire: as the emulator's (the chip runs on the clock's time)."""
        self.elf = Path(elf)
        self.chip: Chip | None = None
        self._rx = b""  # host bytes of an unfinished frame (already on the wire)
        self._tx = b""  # chip bytes of an unfinished frame
        self._seen = Decoder()  # reads the chip's frames, for the state in `truth`
        self._state = "BOOT"
        self._entered: dict[str, int] = {}  # per controller state: the device_time_us of
        # the first STATE the chip sent in it, since it last entered it
        self._powered_us: int | None = None  # the device clock at power-up, us
        self._written: dict[int, float] = {}  # per message type: the chip's time (us) its
        # last frame's closing piece entered the UART's receiver
        self._heard = Decoder()  # reads the host's frames, for their types and stamps
        self._wire: deque[tuple[int, bytes, int | None]] = deque()  # pieces read, not yet
        # at the chip: (when they reach it on the device clock, us; the bytes; the type of
        # the frame a piece closes)
        self._woke = np.zeros(4)  # where the joints stood at the chip's power-up, counts
        self._restarts = 0  # power-ups so far (each board's noise seeded apart)
        super().__init__(settings, clock, wire)

    def _power_up(self) -> None:
        if self.chip is not None:
            self.chip.close()
        self.chip = Chip(self.elf)
        self.chip.set_noise(self.settings.noise, self.settings.seed + self._restarts)
        self._restarts += 1
        self._woke = self.plant.joint_state()[0] * COUNTS_PER_RAD
        self._powered_us = None  # set by the first period
        self._rx = self._tx = b""
        self._wire.clear()
        self._state = "BOOT"
        self._entered.clear()

    def _power_down(self) -> None:
        if self.chip is not None:
            self.chip.close()
            self.chip = None

    def controller_state(self) -> str:
        return self._state

    def _command(self, line: str) -> dict[str, Any]:
        """As the emulator's, and {"cmd": "chip"}: the chip's probes (chip time, us and
        cycles), whether simavr stopped it (a crash), when each message type last
        entered its UART, and the firmware's own time (a STATE's device_time_us) at which it
        first reported each state it is or was in (a test-only channel: what the chip sent,
        also when the host did not read it); {"cmd": "hang"}: the firmware's main loop hangs
        as a bug would hang it (fault injection: its watchdog resets the chip)."""
        try:
            name = json.loads(line).get("cmd")
        except (json.JSONDecodeError, AttributeError):
            name = None
        if name == "hang" and self.chip is not None:
            self.chip.hang()
            return {"ok": True, "now_us": self.chip.now_us}
        if name != "chip" or self.chip is None:
            return super()._command(line)
        return {"ok": True, "now_us": self.chip.now_us, "clock_hz": CLOCK_HZ,
                "crashed": self.chip.crashed, "overruns": self.chip.overruns,
                "probes": asdict(self.chip.probes()),
                "written_us": {str(k): v for k, v in self._written.items()},
                "entered_us": dict(self._entered)}

    def _receive(self) -> None:
        """The host's bytes as read, to the wire: as a USB serial bridge forwards them, not
        held back until a frame is whole (a 555-byte run of garbage without a delimiter,
        written over 20 ms, had reached the chip in 5.5 ms). Each piece ends at a delimiter
        or at the end of what was read; a piece that closes a frame carries its type (and a
        dropped frame loses what was not yet sent of it: the chip sees it cut short)."""
        assert self.port is not None and self.chip is not None
        since, self._read_us = self._read_us, self.wall_us()
        data = self.port.read()
        if not data:
            return
        read: list[tuple[bytes, int | None, Message | None]] = []
        *closed, rest = data.split(b"\x00")
        for part in closed:
            body, self._rx = self._rx + part, b""
            piece = part + b"\x00"
            kind, message = None, None
            if body:
                if self.random.random() < self.faults.drop:  # what is left of it, lost
                    self.counters["rx_dropped"] += 1
                    read.append((b"\x00", None, None))
                    continue
                self.counters["rx_frames"] += 1
                for heard in self._heard.feed(b"\x00" + body + b"\x00"):  # the firmware
                    kind = heard.kind  # judges a frame, not this
                    with contextlib.suppress(ProtocolError):
                        message = decode(heard)
            read.append((piece, kind, message))
        if rest:
            self._rx += rest
            read.append((rest, None, None))
        floor = self._wire[-1][0] if self._wire else self.clock_us
        arrivals = self.arrivals.times([message for _, _, message in read], floor, since,
                                       self.wall_us(), [len(piece) for piece, _, _ in read])
        self._wire.extend((at, piece, kind) for at, (piece, kind, _) in zip(arrivals, read,
                                                                            strict=True))

    def _deliver(self, until_us: int) -> None:
        """Hand the pieces that reached the chip by `until_us` to its UART, in order, before
        it runs this period."""
        if self.chip is None:
            return
        while self._wire and self._wire[0][0] <= until_us:
            _, piece, kind = self._wire.popleft()
            if self.chip.write(piece) < len(piece):
                self.counters["protocol_errors"] += 1  # the chip's queue is full: lost
            if kind is not None:
                self._written[kind] = self.chip.now_us

    def _give_up(self, us: int) -> None:
        """The chip cannot skip time: it does not run what is given up (its clock loses it)."""
        super()._give_up(us)
        if self._powered_us is not None:
            self._powered_us += us

    def host_to_device_us(self) -> int | None:
        """As the emulator's, on the chip's clock (its time since power-up)."""
        offset = super().host_to_device_us()
        if offset is None or self._powered_us is None:
            return None
        return offset - self._powered_us

    def _send_state(self) -> None:
        """The firmware sends its own STATE at its configured rate."""

    def _send_status(self) -> None:
        """And its own STATUS."""

    def _tick(self) -> None:
        chip = self.chip
        assert chip is not None
        if not self._powered():
            return
        chip.set_inputs(int(self._inputs(switches=False)))
        # the switches at the joints' limits, placed in the chip's step counts from where the
        # plant's joints are against their steps now: the board trips one at the pulse that
        # passes (for a plant that follows its steps exactly: each period shifts them by its
        # lag)
        q, _ = self.plant.joint_state()
        ahead = q * COUNTS_PER_RAD - chip.counts()  # where step count 0 is now, counts
        limits = self.model.limits
        chip.set_switches(limits.lower * COUNTS_PER_RAD - ahead,
                          limits.upper * COUNTS_PER_RAD - ahead)
        chip.set_sensors(self.plant.gauge.sensed(self.plant.pressure_kpa),
                         self.plant.contact_force())
        if self._powered_us is None:
            self._powered_us = self.clock_us
        chip.run_to(self.clock_us - self._powered_us)
        self._drive(*chip.outputs(), (self._woke + chip.counts()) / COUNTS_PER_RAD)
        self._take_output(chip.read())

    def _take_output(self, data: bytes) -> None:
        """The chip's bytes, frame by frame, to the outgoing queue."""
        *frames, self._tx = (self._tx + data).split(b"\x00")
        for body in frames:
            if not body:
                continue
            frame = b"\x00" + body + b"\x00"
            for decoded in self._seen.feed(frame):  # only the state byte of a STATE is read
                if decoded.kind == Kind.STATE and len(decoded.payload) == STATE_BYTES:
                    with contextlib.suppress(ValueError):
                        state = ControllerState(decoded.payload[STATE_AT]).name
                        if state != self._state:
                            self._entered[state] = int.from_bytes(decoded.payload[:4],
                                                                  "little")
                        self._state = state
            if self.port is not None:
                self.outbox.frame(bytearray(frame))
