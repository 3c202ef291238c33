"""OPC UA for the line's PLC (`armtwin serve --opcua-port`): the gateway process
(gateway.py) and its address space (space.py); `opcua` starts it beside the server."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ..auth import TokenStore
from ..settings import Settings
from ..sidecar import Sidecar, local_host


def opcua(settings: Settings, tokens: TokenStore, data: Path, emulated: bool,
          said: Callable[[str], object]) -> Sidecar:
    """The OPC UA gateway's process, started (server/sidecar.py)."""
    assert settings.opcua_port is not None
    identity = {
        "manufacturer": settings.robot_manufacturer, "model": settings.robot_model,
        "serial": settings.robot_serial,
        "controller": "armtwin emulator" if emulated else "Arduino Mega 2560",
        "firmware": settings.firmware.name if settings.firmware else
        "the Python controller model" if emulated else "armtwin firmware"}
    return Sidecar("opcua", "server.opcua", [
        "--api", f"http://{local_host(settings.host)}:{settings.port}/api/v1",
        "--host", settings.opcua_host, "--port", str(settings.opcua_port),
        "--tokens", str(data / "tokens.db"), *(f"--{k}={v}" for k, v in identity.items())],
        tokens, data, said)
