"""The emulator as a child process on a real pty, with its control socket: what the server
starts when no serial port is given, and what the tests and benchmarks run against. It waits
for the child on the real clock (REAL): the child is a process of the machine, whatever clock
the twin runs on."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
from pathlib import Path
from typing import Any

from ..clock import REAL
from ..errors import ArmtwinError, LinkDown


class EmulatorProcess:
    """`armtwin emulate` in a subprocess; its pty link, control socket, log and the line's
    piece counter (its numbering goes on where the last run's stopped) in `folder`."""

    def __init__(self, folder: Path, *args: str, timeout: float = 20.0) -> None:
        folder.mkdir(parents=True, exist_ok=True)
        self.link = folder / "ttyARM"
        self.control_path = folder / "emulator.sock"
        self.log = folder / "emulator.log"
        for stale in (self.link, self.control_path):  # a killed emulator's: not this one's
            with contextlib.suppress(FileNotFoundError):
                stale.unlink()
        with self.log.open("w") as log:
            self.process = subprocess.Popen(
                [sys.executable, "-m", "twin.cli", "emulate", "--link", str(self.link),
                 "--control", str(self.control_path), "--line-counter",
                 str(folder / "line-counter"), "--parent-pid", str(os.getpid()), *args],
                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        deadline = REAL.now() + timeout
        while not (self.link.exists() and self.control_path.exists()):
            if self.process.poll() is not None or REAL.now() > deadline:
                self.process.kill()
                raise LinkDown(f"the emulator did not start: {self.log.read_text()[-500:]}",
                               reason="emulator")
            REAL.sleep(0.02)
        self._socket = self._connect(deadline)
        self._buffer = b""

    def _connect(self, deadline: float) -> socket.socket:
        """The control socket; its file exists from bind() on but refuses until listen():
        retried until `deadline`, each failed socket closed."""
        while True:
            client = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            try:
                client.connect(str(self.control_path))
            except ConnectionRefusedError:
                client.close()
                if self.process.poll() is not None or REAL.now() > deadline:
                    self.process.kill()
                    raise LinkDown(f"the emulator's control socket refused: "
                                   f"{self.log.read_text()[-500:]}", reason="emulator") from None
                REAL.sleep(0.02)
                continue
            client.settimeout(5.0)
            return client

    def command(self, **command: Any) -> dict[str, Any]:
        """Send one control command (docs/link.md) and return its JSON answer."""
        self._socket.sendall((json.dumps(command) + "\n").encode())
        while b"\n" not in self._buffer:
            chunk = self._socket.recv(65536)
            if not chunk:
                raise LinkDown("the emulator closed its control socket", reason="emulator")
            self._buffer += chunk
        line, self._buffer = self._buffer.split(b"\n", 1)
        reply: dict[str, Any] = json.loads(line)
        if not reply.get("ok"):
            raise ArmtwinError(f"emulator command {command.get('cmd')!r}: {reply.get('error')}")
        return reply

    def close(self) -> None:
        self._socket.close()
        self.process.terminate()
        try:
            self.process.wait(timeout=5)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
