"""Test helper: Debian's mosquitto as a plant's MQTT broker, its users in a password file
(`cell`/`cell-secret`, `host`/`host-secret`), on a free loopback port; restartable."""

from __future__ import annotations

import shutil
import signal
import socket
import subprocess
import time
from pathlib import Path

from .served import free_port

MOSQUITTO = shutil.which("mosquitto") or "/usr/sbin/mosquitto"


class Broker:
    """mosquitto on a free loopback port, its users in a password file; restartable."""

    def __init__(self, folder: Path, port: int | None = None) -> None:
        self.port, self.folder = port or free_port(), folder
        passwords = folder / "passwords"
        for user, password in (("cell", "cell-secret"), ("host", "host-secret")):
            subprocess.run(["mosquitto_passwd", "-b", *(["-c"] if user == "cell" else []),
                            str(passwords), user, password], check=True)
        passwords.chmod(0o600)
        self.config = folder / "mosquitto.conf"
        # (user root: run as root, mosquitto would change to its own user, who cannot read a
        # test's private folder; as anyone else it keeps who it is)
        self.config.write_text(f"listener {self.port} 127.0.0.1\nallow_anonymous false\nuser root\n"
                               f"password_file {passwords}\npersistence false\n")
        self.process: subprocess.Popen[bytes] | None = None
        self.start()

    def start(self) -> None:
        with (self.folder / "mosquitto.log").open("ab") as log:
            self.process = subprocess.Popen([MOSQUITTO, "-c", str(self.config)], stdout=log,
                                            stderr=subprocess.STDOUT)
        deadline = time.monotonic() + 10
        while not self._answers():
            assert time.monotonic() < deadline, (self.folder / "mosquitto.log").read_text()
            time.sleep(0.05)

    def _answers(self) -> bool:
        with socket.socket() as probe:
            return probe.connect_ex(("127.0.0.1", self.port)) == 0

    def stop(self) -> None:
        assert self.process is not None
        self.process.send_signal(signal.SIGTERM)
        self.process.wait(timeout=10)
