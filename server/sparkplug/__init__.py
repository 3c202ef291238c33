"""MQTT Sparkplug B for the plant's data layer (`armtwin serve --mqtt-url`): the edge node
(node.py), its payload (payload.py) and its process (gateway.py); `sparkplug` starts it
beside the server."""

from __future__ import annotations

from collections.abc import Callable
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path

from ..auth import TokenStore
from ..settings import Settings
from ..sidecar import Sidecar, local_host


def sparkplug(settings: Settings, tokens: TokenStore, data: Path,
              said: Callable[[str], object]) -> Sidecar:
    """The edge node's process, started (server/sidecar.py)."""
    assert settings.mqtt_url is not None
    try:
        release = version("armtwin")
    except PackageNotFoundError:
        release = "0+unknown"
    args = ["--api", f"http://{local_host(settings.host)}:{settings.port}/api/v1",
            "--url", settings.mqtt_url, "--group", settings.sparkplug_group,
            "--node", settings.sparkplug_node, "--version", release,
            "--dashboard", settings.dashboard_url or
            f"http://{local_host(settings.host)}:{settings.port}/"]
    for flag, value in (("--credentials", settings.mqtt_credentials),
                        ("--ca", settings.mqtt_ca),
                        ("--primary-host", settings.sparkplug_primary_host)):
        if value is not None:
            args += [flag, str(value)]
    return Sidecar("sparkplug", "server.sparkplug", args, tokens, data, said)
