"""A gateway process beside the server (OPC UA, Sparkplug B): a client of the server's REST
and telemetry like any integrator's, in a process of its own so that nothing it does can
slow the loop or the e-stop.

It gets a viewer token of its own on its stdin (a new one each start, named for it), and
ends when that pipe closes (the server's stop, or its death). What it prints goes to
<data>/<name>.log (0600); the line it prints once it serves, and an end the server did not
ask for, are `said` (the record's events).
"""

from __future__ import annotations

import contextlib
import os
import secrets
import subprocess
import sys
import threading
from collections.abc import Callable, Sequence
from pathlib import Path

from .auth import Role, TokenStore


class Sidecar:
    """`python -m MODULE ARGS` with its token on stdin; `name` names its token
    ("NAME-gateway"), its log and what it says ("armtwin NAME: ...")."""

    def __init__(self, name: str, module: str, args: Sequence[str], tokens: TokenStore,
                 data: Path, said: Callable[[str], object]) -> None:
        token = secrets.token_urlsafe(32)
        tokens.replace_named(f"{name}-gateway", Role.VIEWER, token)
        env = {k: v for k, v in os.environ.items() if not k.startswith("ARMTWIN_")}
        self.name, self.said, self.stopping = name, said, False
        self.ready = f"armtwin {name}:".encode()
        self.log = os.fdopen(os.open(data / f"{name}.log",
                                     os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600), "ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", module, *args], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        assert self.process.stdin is not None
        self.process.stdin.write(f"{token}\n".encode())
        self.process.stdin.flush()
        self.watcher = threading.Thread(target=self._watch, name=f"{name}-watch", daemon=True)
        self.watcher.start()

    def _watch(self) -> None:
        """Copy its output to the log; say when it serves, and when it ended unasked."""
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.log.write(line)
            self.log.flush()
            if line.startswith(self.ready):
                self.said(line.decode(errors="replace").strip())
        code = self.process.wait()
        if not self.stopping:
            self.said(f"armtwin {self.name}: the gateway ended ({code}): see {self.name}.log")

    def stop(self) -> None:
        self.stopping = True
        with contextlib.suppress(OSError):
            assert self.process.stdin is not None
            self.process.stdin.close()
        try:
            self.process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=10)
        self.watcher.join(timeout=5)
        self.log.close()


def local_host(host: str) -> str:
    """Where a gateway on this machine reaches a server listening on `host`."""
    return "127.0.0.1" if host in ("0.0.0.0", "::") else host
