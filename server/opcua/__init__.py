"""OPC UA for the line's PLC (`armtwin serve --opcua-port`): the gateway process
(gateway.py) and its address space (space.py); `OpcUa` starts and stops it beside the
server."""

from __future__ import annotations

import contextlib
import os
import secrets
import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

from ..auth import Role, TokenStore
from ..settings import Settings

#: the token the gateway reads the telemetry with (a viewer's; a new one each start)
GATEWAY_TOKEN_NAME = "opcua-gateway"
#: the line the gateway prints once it serves
READY = "armtwin opcua:"


class OpcUa:
    """The gateway's process: it gets its token on its stdin, and ends when that closes (the
    server's stop, or its death). What it prints goes to <data>/opcua.log; its start and an
    end the server did not ask for are `said` (the record's events)."""

    def __init__(self, settings: Settings, tokens: TokenStore, data: Path, emulated: bool,
                 said: Callable[[str], object]) -> None:
        assert settings.opcua_port is not None
        token = secrets.token_urlsafe(32)
        tokens.replace_named(GATEWAY_TOKEN_NAME, Role.VIEWER, token)
        host = "127.0.0.1" if settings.host in ("0.0.0.0", "::") else settings.host
        identity = {
            "manufacturer": settings.robot_manufacturer, "model": settings.robot_model,
            "serial": settings.robot_serial,
            "controller": "armtwin emulator" if emulated else "Arduino Mega 2560",
            "firmware": settings.firmware.name if settings.firmware else
            "the Python controller model" if emulated else "armtwin firmware"}
        env = {k: v for k, v in os.environ.items() if not k.startswith("ARMTWIN_")}
        self.said = said
        self.stopping = False
        self.log = os.fdopen(os.open(data / "opcua.log", os.O_WRONLY | os.O_CREAT | os.O_APPEND,
                                     0o600), "ab")
        self.process = subprocess.Popen(
            [sys.executable, "-m", "server.opcua", "--api", f"http://{host}:{settings.port}/api/v1",
             "--host", settings.opcua_host, "--port", str(settings.opcua_port), "--tokens",
             str(data / "tokens.db"), *(f"--{k}={v}" for k, v in identity.items())],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, env=env)
        assert self.process.stdin is not None
        self.process.stdin.write(f"{token}\n".encode())
        self.process.stdin.flush()
        self.watcher = threading.Thread(target=self._watch, name="opcua-watch", daemon=True)
        self.watcher.start()

    def _watch(self) -> None:
        """Copy its output to the log; say when it serves, and when it ended unasked."""
        assert self.process.stdout is not None
        for line in self.process.stdout:
            self.log.write(line)
            self.log.flush()
            if line.startswith(READY.encode()):
                self.said(line.decode(errors="replace").strip())
        code = self.process.wait()
        if not self.stopping:
            self.said(f"armtwin opcua: the gateway ended ({code}): see opcua.log")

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
