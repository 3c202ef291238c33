"""The plant's MQTT broker as armtwin's Sparkplug clients reach it (the edge node and the
fleet's host application): its address, its user, its CA, paho-mqtt's client for it."""

from __future__ import annotations

import ssl
from pathlib import Path
from urllib.parse import urlsplit

import paho.mqtt.client as mqtt
from paho.mqtt.enums import CallbackAPIVersion

NAMESPACE = "spBv1.0"
#: the broker's reconnect backoff, s (paho's, doubling)
RECONNECT_S = (1, 30)


def credentials(path: Path | None) -> tuple[str, str] | None:
    """The broker's user name and password: a file's first two lines (None: no file)."""
    if path is None:
        return None
    lines = path.read_text().splitlines()
    if len(lines) < 2 or not lines[0].strip():
        raise ValueError(f"{path}: the user name on its first line, the password on its "
                         f"second")
    return lines[0].strip(), lines[1].strip()


def broker_client(url: str, client_id: str, user: tuple[str, str] | None = None,
                  ca: str | None = None) -> tuple[mqtt.Client, str, int]:
    """A paho-mqtt client (MQTT 3.1.1, clean session, reconnecting with RECONNECT_S) for
    the broker at `url` (mqtt://HOST[:PORT], default 1883; mqtts://, default 8883, checked
    with `ca` or the system's CAs), and the broker's host and port."""
    parts = urlsplit(url)
    if parts.scheme not in ("mqtt", "mqtts") or not parts.hostname:
        raise ValueError(f"{url!r}: mqtt://HOST[:PORT] or mqtts://HOST[:PORT]")
    port = parts.port or (8883 if parts.scheme == "mqtts" else 1883)
    client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=client_id, clean_session=True)
    if user is not None:
        client.username_pw_set(*user)
    if parts.scheme == "mqtts":
        client.tls_set(ca_certs=ca, cert_reqs=ssl.CERT_REQUIRED)
    client.reconnect_delay_set(*RECONNECT_S)
    return client, parts.hostname, port
