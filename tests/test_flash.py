"""`make flash` without a board: the Mega 2560's own stk500v2 bootloader (Debian's
arduino-core-avr ships it) runs on the simulated ATmega2560, its flash otherwise erased, behind
a real pty; the very `make flash PORT=<the pty>` command writes armtwin.hex through it with
Debian's avrdude and verifies it; then the chip starts the firmware it received, which answers
on the link. Nothing of the firmware is on the chip but what avrdude sent."""

from __future__ import annotations

import contextlib
import fcntl
import os
import pty
import subprocess
import threading
import time
import tty
from pathlib import Path

from twin.emulator.chip import Chip
from twin.link.framing import Decoder, encode_frame
from twin.link.protocol import (
    Ack,
    AckResult,
    ControllerState,
    Enable,
    ProtocolError,
    State,
    decode,
    encode,
)

from .firmware_host import firmware_elf

ROOT = Path(__file__).resolve().parent.parent
BOOTLOADER = Path("/usr/share/arduino/hardware/arduino/avr/bootloaders/stk500v2/"
                  "stk500boot_v2_mega2560.hex")


class Bridge:
    """The simulated chip on a pty, paced to the wall clock (avrdude times its answers):
    what is written to the pty reaches UART0, and what UART0 sends comes out of it. The chip
    comes out of reset with the first byte written: on the board, the DTR pulse avrdude gives
    as it opens the port resets it into the bootloader, whose wait (about 7 s here) starts
    then; a pty has no DTR line."""

    def __init__(self, chip: Chip) -> None:
        self.chip = chip
        self.master, self.slave = pty.openpty()
        tty.setraw(self.slave)
        fcntl.fcntl(self.master, fcntl.F_SETFL, os.O_NONBLOCK)
        self.name = os.ttyname(self.slave)
        self.sent = bytearray()  # what the chip sent, after `mark()`
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        start = None
        while not self._stop.is_set():
            try:
                data = os.read(self.master, 4096)
            except (BlockingIOError, OSError):
                data = b""
            if data and start is None:
                start = time.monotonic()
            if start is None:
                time.sleep(0.0005)
                continue
            with self._lock:
                if data:
                    self.chip.write(data)
                self.chip.run_to((time.monotonic() - start) * 1e6)
                out = self.chip.read()
                self.sent += out
            if out:
                os.write(self.master, out)
            time.sleep(0.0005)

    def mark(self) -> None:
        with self._lock:
            self.sent.clear()

    def messages(self) -> list:
        """The messages in what the chip sent since `mark()`."""
        with self._lock:
            return frames(bytes(self.sent))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        os.close(self.master)
        os.close(self.slave)
        self.chip.close()


def frames(data: bytes) -> list:
    """The messages in what the chip sent (the bootloader's bytes are no frames of ours)."""
    out = []
    for frame in Decoder().feed(data):
        with contextlib.suppress(ProtocolError):
            out.append(decode(frame))
    return out


def test_make_flash_writes_and_verifies_the_firmware_through_the_megas_bootloader():
    elf = firmware_elf()
    assert BOOTLOADER.is_file(), f"no {BOOTLOADER}: arduino-core-avr (make firmware-deps)"
    bridge = Bridge(Chip(elf, bootloader=BOOTLOADER))
    try:
        done = subprocess.run(["make", "-s", "flash", f"PORT={bridge.name}"], cwd=ROOT,
                              capture_output=True, text=True, timeout=180)
        out = done.stdout + done.stderr
        assert done.returncode == 0, out[-3000:]
        assert "device signature = 0x1e9801" in out
        size = int(out.split(" bytes in 1 section")[0].rsplit(maxsplit=1)[-1])  # the hex's
        assert size > 10_000 and f"{size} bytes of flash written" in out
        assert f"{size} bytes of flash verified" in out  # read back through the bootloader
        # the bootloader left programming mode and started the application it wrote
        bridge.mark()
        deadline = time.monotonic() + 10.0
        states: list[State] = []
        while time.monotonic() < deadline and not any(
                s.state == ControllerState.IDLE for s in states):
            time.sleep(0.05)
            states = [m for m in bridge.messages() if isinstance(m, State)]
        assert any(s.state == ControllerState.IDLE for s in states), states
        kind, payload = encode(Enable(True))
        bridge.mark()
        os.write(bridge.slave, encode_frame(kind, 7, payload))
        deadline = time.monotonic() + 5.0
        acks: list[Ack] = []
        while time.monotonic() < deadline and not acks:
            time.sleep(0.05)
            acks = [m for m in bridge.messages() if isinstance(m, Ack)]
        assert acks and (acks[0].seq, acks[0].result) == (7, AckResult.OK)
    finally:
        bridge.close()
