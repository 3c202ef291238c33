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
    last = "no answer"
    while True:
        try:
            health = httpx.get(f"{base}/api/v1/health", timeout=1)
            if health.status_code == 200:
                break
            last = f"/health {health.status_code}: {health.text[:500]}"
            if health.json().get("reasons") == ["the twin is in fault"]:
                recovered(base, admin)  # a stall at the start (said on stdout), or the fault
        except httpx.HTTPError as exc:
            last = f"/health: {exc!r}"
        if process.poll() is not None or time.monotonic() > deadline:
            faults = latched(base, admin)  # (which fault, when it is the twin's)
            process.kill()
            process.wait(timeout=30)  # (reaped: never a "still running" warning later)
            raise RuntimeError(f"armtwin serve did not start ({last}; faults {faults}): "
                               f"{log_path.read_text()[-2000:]}")
        time.sleep(0.2)
    try:
        yield base, port, data
    finally:
        process.terminate()
        process.wait(timeout=30)


#: the faults this shared VM raises between tests by itself, a vCPU taken for 140-300 ms (the
#: emulator's log: "this pass took 218.1 ms ... on the CPU 37.9 ms"; /proc/stat's steal): taken
#: from the emulator while the loop runs on the other, the twin rightly says FEEDBACK_TIMEOUT
#: (LINK_ERRORS from the burst); taken from the loop, the controller's 200 ms watchdog rightly
#: trips (CONTROLLER_FAULT, COMMS_TIMEOUT)
BETWEEN_TESTS = {("FEEDBACK_TIMEOUT", ""), ("LINK_ERRORS", ""),
                 ("CONTROLLER_FAULT", "COMMS_TIMEOUT")}


def latched(base: str, admin: str) -> list[tuple[str, str]]:
    """The twin's faults now as (code, message), or [] if the server does not answer."""
    try:
        faults = httpx.get(f"{base}/api/v1/faults", timeout=2,
                           headers={"Authorization": f"Bearer {admin}"}).json()
        return [(f["code"], f["message"]) for f in faults]
    except (httpx.HTTPError, ValueError, TypeError, KeyError):
        return []


def recovered(base: str, admin: str) -> bool:
    """The twin as the next operator finds it: a stall's fault latched between two tests, or
    while a server started (BETWEEN_TESTS), is acknowledged and reset through the API, and
    said on stdout, so that one stall does not fail every later test; any other fault, or
    one raised within a test, still fails it with its name. Whether it recovered."""
    with httpx.Client(base_url=f"{base}/api/v1", timeout=10,
                      headers={"Authorization": f"Bearer {admin}"}) as api:
        faults = api.get("/faults").json()
        if not faults or not {(f["code"], f["details"].get("fault", "") if f["code"] ==
                               "CONTROLLER_FAULT" else "") for f in faults} <= BETWEEN_TESTS:
            return False
        print("recovering from", [(f["code"], f["message"]) for f in faults])
        lease = api.post("/lease", params={"takeover": True}).json()["id"]
        api.headers["X-Lease"] = lease
        for fault in faults:
            api.post(f"/faults/{fault['id']}/ack")
        deadline = time.monotonic() + 10
        while api.post("/motion/reset").status_code != 200 and time.monotonic() < deadline:
            time.sleep(0.2)  # (a reset waits for the feedback to be fresh and the arm at rest)
        api.delete(f"/lease/{lease}")
        return True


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
