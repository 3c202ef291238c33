"""A gateway process beside the server (OPC UA, Sparkplug B): a client of the server's REST
and telemetry like any integrator's, in a process of its own so that nothing it does can
slow the loop or the e-stop.

It gets a viewer token of its own on its stdin (a new one each start, named for it), and
ends when that pipe closes (the server's stop, or its death). What it prints goes to
<data>/<name>.log (0600); the line it prints once it serves, and an end the server did not
ask for, are `said` (the record's events). One that ended unasked is started again, after
RESTART_S doubling to RESTART_MAX_S (a start that ran STEADY_S begins the count again): a
gateway that crashed is back without a restart of the twin, and one that cannot serve (its
port held) is tried at most once a minute.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from .auth import Role, TokenStore

#: the wait before a gateway that ended unasked starts again, s, doubling to the most; a
#: start that ran STEADY_S s begins the doubling again
RESTART_S, RESTART_MAX_S, STEADY_S = 1.0, 60.0, 60.0


class Sidecar:
    """`python -m MODULE ARGS` with its token on stdin; `name` names its token
    ("NAME-gateway"), its log and what it says ("armtwin NAME: ...")."""

    def __init__(self, name: str, module: str, args: Sequence[str], tokens: TokenStore,
                 data: Path, said: Callable[[str], object]) -> None:
        self.name, self.module, self.args = name, module, list(args)
        self.tokens, self.said = tokens, said
        self.stopped, self.lock = threading.Event(), threading.Lock()
        self.ready = f"armtwin {name}:".encode()
        self.log = os.fdopen(os.open(data / f"{name}.log",
                                     os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600), "ab")
        self.process = self._start()
        self.watcher = threading.Thread(target=self._watch, name=f"{name}-watch", daemon=True)
        self.watcher.start()

    def _start(self) -> subprocess.Popen[bytes]:
        """The gateway's process, with a new token of its own on its stdin."""
        token = secrets.token_urlsafe(32)
        self.tokens.replace_named(f"{self.name}-gateway", Role.VIEWER, token)
        env = {k: v for k, v in os.environ.items() if not k.startswith("ARMTWIN_")}
        process = subprocess.Popen(
            [sys.executable, "-m", self.module, *self.args], stdin=subprocess.PIPE,
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        assert process.stdin is not None
        process.stdin.write(f"{token}\n".encode())
        process.stdin.flush()
        return process

    def _watch(self) -> None:
        """Copy its output to the log; say when it serves, and when it ended unasked; start
        it again then."""
        wait = RESTART_S
        while True:
            started, process = time.monotonic(), self.process
            assert process.stdout is not None
            for line in process.stdout:
                self.log.write(line)
                self.log.flush()
                if line.startswith(self.ready):
                    self.said(line.decode(errors="replace").strip())
            code = process.wait()
            if self.stopped.is_set():
                return
            if time.monotonic() - started >= STEADY_S:
                wait = RESTART_S
            self.said(f"armtwin {self.name}: the gateway ended ({code}): see {self.name}.log;"
                      f" started again in {wait:g} s")
            if self.stopped.wait(wait):
                return
            with self.lock:
                if self.stopped.is_set():
                    return
                self.process = self._start()
            wait = min(2 * wait, RESTART_MAX_S)

    def stop(self) -> None:
        with self.lock:
            self.stopped.set()
            process = self.process
        with contextlib.suppress(OSError):
            assert process.stdin is not None
            process.stdin.close()
        try:
            process.wait(timeout=10)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait(timeout=10)
        self.watcher.join(timeout=5)
        self.log.close()


def local_host(host: str) -> str:
    """Where a gateway on this machine reaches a server listening on `host`."""
    return "127.0.0.1" if host in ("0.0.0.0", "::") else host
