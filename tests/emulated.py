"""Test helper: the emulator as its own process on a real pty, and its control socket."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Any


class EmulatorProcess:
    """`armtwin emulate` in a subprocess, with its pty link and control socket in `folder`."""

    def __init__(self, folder: Path, *args: str) -> None:
        self.link = folder / "ttyARM"
        self.control_path = folder / "control.sock"
        self.process = subprocess.Popen(
            [sys.executable, "-m", "twin.cli", "emulate", "--link", str(self.link),
             "--control", str(self.control_path), *args],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 20.0
        while not (self.link.exists() and self.control_path.exists()):
            if self.process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"emulator did not start: {self.process.stdout.read()}")
            time.sleep(0.02)
        self._socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self._socket.connect(str(self.control_path))
        self._socket.settimeout(5.0)
        self._buffer = b""

    def command(self, **command: Any) -> dict[str, Any]:
        self._socket.sendall((json.dumps(command) + "\n").encode())
        while b"\n" not in self._buffer:
            self._buffer += self._socket.recv(65536)
        line, self._buffer = self._buffer.split(b"\n", 1)
        reply = json.loads(line)
        assert reply["ok"], reply
        return reply

    def close(self) -> None:
        self._socket.close()
        self.process.terminate()
        try:
            self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
        if self.process.stdout:
            self.process.stdout.close()
        assert not os.path.lexists(self.link) or self.process.returncode is not None
