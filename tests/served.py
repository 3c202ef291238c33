"""Test helper: a real `armtwin serve` on a free loopback port, its data in a folder."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import httpx


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def serve_for_tests(data: Path, admin: str, *args: str, port: int | None = None
                    ) -> Iterator[tuple[str, int, Path]]:
    """Yields (base URL, port, data folder) once /health answers 200; stops it after.
    `port`: the API's (default: a free one), e.g. to start a server again where it was."""
    port = port or free_port()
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


def wait_for(api: httpx.Client, path: str, predicate: Callable[[dict], bool],
             timeout: float, period: float = 0.05) -> dict:
    """GET `path` until its JSON satisfies `predicate`; the last answer fails the test after
    `timeout` s."""
    deadline = time.monotonic() + timeout
    while True:
        answer = api.get(path).json()
        if predicate(answer):
            return answer
        assert time.monotonic() < deadline, answer
        time.sleep(period)


def processes() -> dict[int, tuple[int, list[bytes]]]:
    """Every process now: pid -> (parent pid, command line arguments)."""
    found = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                cmdline = (entry / "cmdline").read_bytes().split(b"\0")
                ppid = int((entry / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
            found[int(entry.name)] = (ppid, cmdline)
    return found


def server_pid(port: int) -> int:
    """The pid of the `armtwin serve` listening on `port`."""
    return next(pid for pid, (_, cmd) in processes().items()
                if b"serve" in cmd and str(port).encode() in cmd)


def children(pid: int) -> list[int]:
    """The pids of `pid`'s child processes."""
    return [child for child, (ppid, _) in processes().items() if ppid == pid]


def loop_pid(port: int) -> int:
    """The pid of the control loop's process of the `armtwin serve` listening on `port`."""
    server, everyone = server_pid(port), processes()
    return next(pid for pid, (ppid, cmd) in everyone.items()
                if ppid == server and any(b"spawn_main" in part for part in cmd))
