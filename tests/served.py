"""Test helper: a real `armtwin serve` on a free loopback port, its data in a folder."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve_for_tests(data: Path, admin: str, *args: str
                    ) -> Iterator[tuple[str, int, Path]]:
    """Yields (base URL, port, data folder) once /health answers 200; stops it after."""
    port = free_port()
    env = {**os.environ, "ARMTWIN_ADMIN_TOKEN": admin, "ARMTWIN_DATA_DIR": str(data)}
    log_path = data / "server.log"
    with log_path.open("w") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "serve", "--port", str(port),
             "--viser-port", str(free_port()), "--lease-seconds", "3", *args], env=env,
            stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{base}/api/v1/health", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            raise RuntimeError(f"armtwin serve did not start: {log_path.read_text()[-2000:]}")
        time.sleep(0.2)
    try:
        yield base, port, data
    finally:
        process.terminate()
        process.wait(timeout=30)
