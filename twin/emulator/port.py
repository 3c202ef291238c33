"""The controller's end of the serial line: a pseudo terminal the host opens as it opens
/dev/ttyACM0 (live), or the device end of an in-process wire (twin/link/wire.py, a scenario
on a virtual clock). The emulator reads and writes only through this."""

from __future__ import annotations

import contextlib
import os
import tty
from pathlib import Path
from typing import Protocol


class DevicePort(Protocol):
    """What the emulator needs of the line; it never blocks."""

    def read(self) -> bytes:
        """What the host has sent since the last read (b"" for nothing)."""
        ...

    def write(self, data: bytes) -> bool:
        """Send `data` to the host; False if the line would not take it (the host's buffer
        is full, or nobody holds the line open)."""
        ...

    def close(self) -> None:
        """Unplug: the host's end fails until the line is opened again."""
        ...


class DeviceWire(DevicePort, Protocol):
    """A line that is plugged in again after `close()` (the device end of a wire)."""

    def open(self) -> None:
        """Plug in again: the host's end can open it."""
        ...


class PtyPort:
    """A raw pty; its slave path is published as the stable symlink `link` (as udev's
    /dev/serial/by-id/... is) and written to `pty_file`, when given."""

    def __init__(self, link: Path | None = None, pty_file: Path | None = None) -> None:
        self.link = link
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        self.path = os.ttyname(self.slave)
        if link:
            temporary = link.with_name(link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                temporary.unlink()
            temporary.symlink_to(self.path)
            temporary.replace(link)
        if pty_file:
            pty_file.write_text(self.path + "\n")

    def read(self) -> bytes:
        try:
            return os.read(self.master, 65536)
        except OSError:  # nothing there (BlockingIOError), or nobody holds the slave open
            return b""

    def write(self, data: bytes) -> bool:
        try:
            os.write(self.master, data)
        except OSError:  # the host is not reading: the buffer is full (BlockingIOError)
            return False
        return True

    def close(self) -> None:
        os.close(self.master)
        os.close(self.slave)
        if self.link:
            with contextlib.suppress(FileNotFoundError):
                self.link.unlink()
