"""Benchmark of the server: REST FK requests per second on one worker, and telemetry fan-out
to 1, 10 and 100 WebSocket clients at 50 Hz (delivered rate, latency from the control loop's
publish to the client, p50/p99) with the loop's jitter meanwhile.

Run: `make bench` (all) or `.venv/bin/python tests/bench/bench_server.py [--quick]`. The
clients run in two processes of their own; the server is a real `armtwin serve` on loopback.
Targets: 100 clients at 50 Hz with p99 <= 20 ms and no change in the loop's jitter.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table

TOKEN = "bench-admin-token-0123456789abcdef"


async def _clients(url: str, count: int, seconds: float, decoded: bool
                   ) -> dict[str, object]:
    """`count` clients for `seconds`: their latencies (s) and message counts. `decoded`:
    timed as issue 32's clients were, after decoding, from the envelope's `time` (the
    server's wall clock when it made the message); else before decoding, from the loop's
    publish."""
    import websockets

    latencies: list[float] = []
    counts: list[int] = []

    async def one() -> None:
        received = 0
        async with websockets.connect(url, max_queue=None) as ws:
            await ws.send(json.dumps({"subscribe": ["state"], "rate_hz": 50}))
            await ws.recv()
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                raw = await ws.recv()
                arrived = time.monotonic()  # before decoding: the client's own work apart
                message = json.loads(raw)
                if message["topic"] == "state":
                    latencies.append(time.time() - message["time"] if decoded else
                                     arrived - message["data"]["monotonic_time"])
                    received += 1
        counts.append(received)

    began = time.process_time()
    await asyncio.gather(*(one() for _ in range(count)))
    return {"latencies": latencies, "counts": counts,
            "cpu": (time.process_time() - began) / seconds}


def fan_out(port: int, clients: int, seconds: float, decoded: bool = False
            ) -> tuple[list[float], list[int], list[float]]:
    """(latencies s, messages per client, each client process's CPU in cores)."""
    url = f"ws://127.0.0.1:{port}/api/v1/telemetry?token={TOKEN}"
    halves = [clients - clients // 2, clients // 2] if clients > 1 else [1]
    latencies: list[float] = []
    counts: list[int] = []
    cpu: list[float] = []
    with tempfile.TemporaryDirectory() as folder:
        outputs = [Path(folder) / f"worker{i}.json" for i in range(len(halves))]
        workers = [subprocess.Popen([sys.executable, __file__, "--worker", url, str(n),
                                     str(seconds), str(output), str(int(decoded))])
                   for n, output in zip(halves, outputs, strict=True)]
        for worker, output in zip(workers, outputs, strict=True):
            if worker.wait(timeout=seconds + 60) != 0:
                raise SystemExit("a telemetry client process failed")
            result = json.loads(output.read_text())
            latencies += result["latencies"]
            counts += result["counts"]
            cpu.append(result["cpu"])
    return sorted(latencies), counts, cpu


def rest_rate(base: str, seconds: float, threads: int) -> tuple[float, float]:
    """(requests/s with `threads` clients, median latency in ms of one client)."""
    body = {"joints": [0.1, 0.9, -1.2, -0.5]}
    times: list[float] = []
    done = [0]
    lock = threading.Lock()

    def work(record: bool) -> None:
        with httpx.Client(base_url=base, headers={"Authorization": f"Bearer {TOKEN}"}) as c:
            end = time.monotonic() + seconds
            while time.monotonic() < end:
                start = time.perf_counter()
                c.post("/api/v1/kinematics/fk", json=body).raise_for_status()
                if record:
                    times.append(time.perf_counter() - start)
                with lock:
                    done[0] += 1

    pool = [threading.Thread(target=work, args=(i == 0,)) for i in range(threads)]
    for t in pool:
        t.start()
    for t in pool:
        t.join()
    return done[0] / seconds, statistics.median(times) * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 s per row")
    parser.add_argument("--worker", nargs=5, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:  # the subscribers stand in for other machines: as fast as they can be
        url, count, seconds, output, decoded = args.worker
        run = asyncio.run
        if decoded == "0":  # else as issue 32's clients: plain asyncio
            try:
                import uvloop
                run = uvloop.run
            except ImportError:
                pass
        Path(output).write_text(json.dumps(run(_clients(url, int(count), float(seconds),
                                                        decoded == "1"))))
        return
    seconds = 3.0 if args.quick else 10.0
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with tempfile.TemporaryDirectory() as data:
        env = {**os.environ, "ARMTWIN_ADMIN_TOKEN": TOKEN, "ARMTWIN_DATA_DIR": data}
        server = subprocess.Popen([sys.executable, "-m", "server.cli", "serve", "--port",
                                   str(port), "--viser-port", str(port + 1)], env=env,
                                  stdout=subprocess.DEVNULL)
        base = f"http://127.0.0.1:{port}"
        try:
            deadline = time.monotonic() + 60
            while True:
                try:
                    if httpx.get(f"{base}/api/v1/health").status_code == 200:
                        break
                except httpx.HTTPError:
                    pass
                if time.monotonic() > deadline:
                    raise SystemExit("the server did not start")
                time.sleep(0.2)
            headers = {"Authorization": f"Bearer {TOKEN}"}

            def loop_stats() -> dict[str, float]:
                stats: dict[str, float] = httpx.get(f"{base}/api/v1/twin/state",
                                                    headers=headers).json()["loop"]
                return stats

            rows = []
            for threads in (1, 4):
                rate, median = rest_rate(base, seconds, threads)
                rows.append((f"REST FK, {threads} client(s), one worker",
                             f"{rate:.0f} requests/s, median {median:.2f} ms", ""))
            time.sleep(2.0)  # let the loop's jitter window refill without load
            quiet = loop_stats()
            rows.append(("loop with no telemetry clients",
                         f"jitter p99 {quiet['jitter_p99_ms']:.3f} ms, max "
                         f"{quiet['jitter_max_ms']:.2f} ms", ""))
            for clients, decoded in ((1, False), (10, False), (100, False), (100, True)):
                latencies, counts, cpu = fan_out(port, clients, seconds, decoded)
                busy = loop_stats()
                p99 = latencies[int(0.99 * len(latencies))] * 1e3
                rate = statistics.median(counts) / seconds
                how = ", timed after decoding (plain asyncio)" if decoded else ""
                rows.append((f"telemetry to {clients} client(s) at 50 Hz{how}",
                             f"{min(counts) / seconds:.1f}-{max(counts) / seconds:.1f} Hz "
                             f"(median {rate:.1f}), latency p50 "
                             f"{statistics.median(latencies) * 1e3:.2f} / p99 {p99:.2f} ms; "
                             f"loop jitter p99 {busy['jitter_p99_ms']:.3f} ms; client "
                             f"processes {', '.join(f'{c:.0%}' for c in cpu)} of a core",
                             "p99 <= 20 ms" if clients == 100 and not decoded else ""))
        finally:
            server.terminate()
            server.wait(timeout=30)
    print_table(("what", "measured", "target"), rows)


if __name__ == "__main__":
    main()
