"""Benchmark: e-stop latency while viewers run the heaviest requests the API allows.

The figure is the time from the REST call (POST /motion/estop) to the controller being in
ESTOP (the emulator's own state, read on its control socket every 0.2 ms), and the call's
own answer time; p50 / p99 / max over the trials, idle and with 4 load clients in a process
of their own, each looping over the worst allowed requests: a 199,901-sample plan (19.99 s
at dt 1e-4), its first 10,000-sample JSON page, its whole CSV (45 MB, streamed), the record
at the largest offset. Target: p99 <= 20 ms under load.

Run: `make bench` or `.venv/bin/python tests/bench/bench_estop.py [--quick]`.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import socket
import statistics
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from tests.served import serve_for_tests

TOKEN = "bench-admin-token-0123456789abcdef"
PLAN = {"kind": "joint", "start": {"pose": "home"}, "goal": {"pose": "zero"},
        "duration": 19.99, "dt": 1e-4}


def load(base: str, token: str, clients: int, seconds: float, counts: multiprocessing.Queue
         ) -> None:
    """`clients` threads looping over the worst allowed requests for `seconds`."""
    done = [0] * clients

    def work(i: int) -> None:
        with httpx.Client(base_url=f"{base}/api/v1", timeout=60,
                          headers={"Authorization": f"Bearer {token}"}) as api:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                plan = api.post("/trajectories", json=PLAN).json()
                api.get(f"/trajectories/{plan['id']}").raise_for_status()
                with api.stream("GET", f"/trajectories/{plan['id']}.csv") as response:
                    for _ in response.iter_bytes():
                        pass
                api.get("/events", params={"offset": 10_000, "limit": 1000})
                done[i] += 4

    threads = [threading.Thread(target=work, args=(i,)) for i in range(clients)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    counts.put(sum(done))


class Emulator:
    """The emulator's control socket: the controller's own state."""

    def __init__(self, path: Path) -> None:
        self.socket = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.socket.connect(str(path))
        self.buffer = b""

    def state(self) -> str:
        self.socket.sendall(b'{"cmd": "truth"}\n')
        while b"\n" not in self.buffer:
            self.buffer += self.socket.recv(65536)
        line, self.buffer = self.buffer.split(b"\n", 1)
        return str(json.loads(line)["state"])


def trials(api: httpx.Client, emulator: Emulator, n: int) -> tuple[list[float], list[float]]:
    """n e-stops: (call -> controller ESTOP, call -> API answer), s."""
    lease = api.post("/lease").json()["id"]
    to_controller, answered = [], []
    for _ in range(n):
        for fault in api.get("/faults").json():
            api.post(f"/faults/{fault['id']}/ack")
        if emulator.state() != "IDLE":
            api.post("/motion/reset", headers={"X-Lease": lease}).raise_for_status()
        while emulator.state() != "IDLE":
            time.sleep(0.01)
        time.sleep(0.05)
        answer: list[float] = []

        def call(answer: list[float] = answer) -> None:
            api.post("/motion/estop").raise_for_status()
            answer.append(time.perf_counter())

        start = time.perf_counter()
        caller = threading.Thread(target=call)
        caller.start()
        while emulator.state() != "ESTOP":
            time.sleep(0.0002)
        to_controller.append(time.perf_counter() - start)
        caller.join()
        answered.append(answer[0] - start)
        api.put(f"/lease/{lease}")
    return to_controller, answered


def row(what: str, to_controller: list[float], answered: list[float], target: str
        ) -> tuple[str, str, str]:
    def stats(values: list[float]) -> str:
        ordered = sorted(values)
        p99 = ordered[min(len(ordered) - 1, int(0.99 * len(ordered)))]
        return (f"p50 {statistics.median(ordered) * 1e3:.2f} / p99 {p99 * 1e3:.2f} / max "
                f"{ordered[-1] * 1e3:.2f} ms")
    return (what, f"to ESTOP {stats(to_controller)}; answer {stats(answered)}", target)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="15 trials a row, not 60")
    args = parser.parse_args()
    n = 15 if args.quick else 60
    with tempfile.TemporaryDirectory() as folder:
        for base, _, data in serve_for_tests(Path(folder), TOKEN):  # a real armtwin serve
            emulator = Emulator(Path(data) / "emulator" / "emulator.sock")
            with httpx.Client(base_url=f"{base}/api/v1", timeout=30,
                              headers={"Authorization": f"Bearer {TOKEN}"}) as api:
                viewer = api.post("/tokens", json={"name": "viewer", "role": "viewer"}).json()
                rows = [row("idle", *trials(api, emulator, n), "")]
                spawn = multiprocessing.get_context("spawn")
                counts: multiprocessing.Queue = spawn.Queue()
                seconds = 3.0 + n * 0.25
                loader = spawn.Process(
                    target=load, args=(base, viewer["token"], 4, seconds, counts))
                loader.start()
                time.sleep(2.0)  # the load under way
                loaded = trials(api, emulator, n)
                loader.join(seconds + 120)
                rows.append(row(f"4 clients on the worst requests ({counts.get()} requests "
                                f"in {seconds:.0f} s)", *loaded, "p99 <= 20 ms"))
    print_table(("e-stop", "measured (call -> controller ESTOP; call -> API answer)", "target"),
                rows)


if __name__ == "__main__":
    main()
