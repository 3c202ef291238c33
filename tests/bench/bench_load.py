"""Benchmark of the twin's truth on a busy machine (issue 28): a real `armtwin serve` on the
emulator, jogged over REST as the dashboard jogs (a renewal every 100 ms naming its press,
held 1.5 s, released with a stop), first on a quiet machine, then with both cores busy
(BUSY_LOOPS busy loops: a load of ~10, as the report's machine had) and one other
real-time process (SCHED_FIFO at the control loop's priority, busy 3 ms of every 10).
Measured in each phase:

- the loop's rate and start jitter p99 (its own statistics, sampled through the phase);
- faults raised (per hour of the phase; on a healthy arm each is a false one, LOOP_SLOW
  apart: that warning is the truth about a starved loop);
- banner truth: the twin's state sampled every 20 ms between two readings of the
  emulator's truth channel (the plant's joint speeds): a lie is a sample whose banner
  would say READY (enabled and not measured moving) or whose Stop would be disabled while
  both truth readings have a joint faster than the twin's standstill tolerance (0.2 rad/s);
  beside it the fastest truth seen under READY (the plant settling after a stop);
- the jog: presses refused as late ("expired", the deadman ended them) and, within a
  press, the lifecycle leaving "jogging" and coming back (the flicker).

Run: `make bench` or `.venv/bin/python tests/bench/bench_load.py [--quick]`. Every load ends
by itself (each busy loop after its phase plus 30 s) and with this script.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from tests.served import free_port
from tests.under_load import busy_loops
from twin.sync.process import LOOP_FIFO
from twin.sync.settings import SyncSettings

TOKEN = "bench-admin-token-0123456789abcdef"
#: the truth's joint speed above which the arm moves: the twin's own standstill tolerance (a
#: holding stepper hunts at up to ~0.06 rad/s; the plant settles through it after a stop)
MOVING_RAD_S = SyncSettings().start_velocity_tolerance
SAMPLE_S = 0.02
BUSY_LOOPS = 8
#: another real-time job on the controller PC: 3 ms of work every 10 ms at the loop's priority
REAL_TIME = ("import os, time\nos.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param({prio}))"
             "\nend = time.monotonic() + {limit}\nwhile time.monotonic() < end:\n"
             "    t = time.monotonic()\n    while time.monotonic() - t < 0.003:\n        pass\n"
             "    time.sleep(0.007)\n")


class Truth:
    """The emulator's truth channel (its control socket): the plant's joint speeds."""

    def __init__(self, data: Path) -> None:
        self.socket = socket.socket(socket.AF_UNIX)
        self.socket.settimeout(5)
        self.socket.connect(str(data / "emulator" / "emulator.sock"))
        self.lines = self.socket.makefile()

    def speed(self) -> float:
        """The fastest joint's speed now (rad/s)."""
        self.socket.sendall(b'{"cmd": "truth"}\n')
        return max(abs(v) for v in json.loads(self.lines.readline())["qd"])


def serve(data: Path, port: int) -> subprocess.Popen[bytes]:
    env = {**os.environ, "ARMTWIN_ADMIN_TOKEN": TOKEN, "ARMTWIN_DATA_DIR": str(data)}
    process = subprocess.Popen(
        [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--viser-port",
         str(free_port()), "--lease-seconds", "10"], env=env,
        stdout=(data / "server.log").open("w"), stderr=subprocess.STDOUT)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        try:
            if httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1).status_code \
                    in (200, 503):
                return process
        except httpx.HTTPError:
            pass
        time.sleep(0.2)
    process.kill()
    raise RuntimeError("armtwin serve did not start: " + (data / "server.log").read_text())


def ready(api: httpx.Client) -> None:
    """Faults acknowledged and reset, drives on, homed, the lease held (X-Lease set)."""
    if "X-Lease" not in api.headers:
        api.headers["X-Lease"] = api.post("/lease").json()["id"]
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        api.put(f"/lease/{api.headers['X-Lease']}")  # (homing outlasts a lease)
        s = api.get("/twin/state").json()
        life = s["lifecycle"]
        if life in ("fault", "estop"):
            api.post("/faults/ack")
            api.post("/motion/reset")
        elif life == "connected":
            api.post("/motion/enable")
        elif life == "enabled" and not all(s["homed"]):
            api.post("/motion/home")
        elif life == "enabled" and (s["motion"] is None or s["motion"]["outcome"] not in
                                    ("running", "braking")):
            return
        time.sleep(0.3)
    raise RuntimeError(f"the twin did not come ready: {api.get('/twin/state').text[:400]}")


def phase(base: str, data: Path, seconds: float) -> dict[str, float]:
    """Jog presses for `seconds` while sampling the state against the truth."""
    api = httpx.Client(base_url=f"{base}/api/v1", timeout=10,
                       headers={"Authorization": f"Bearer {TOKEN}"})
    sampler = httpx.Client(base_url=f"{base}/api/v1", timeout=10,
                           headers={"Authorization": f"Bearer {TOKEN}"})
    ready(api)
    known = {f["id"] for f in api.get("/faults").json()}  # (raised before this phase)
    truth = Truth(data)
    stop = threading.Event()
    pressed = threading.Event()
    samples = {"n": 0, "moving": 0, "ready_lies": 0, "stop_lies": 0, "flicker": 0,
               "ready_truth": 0.0}
    rates: list[float] = []
    jitters: list[float] = []
    lies: list[str] = []
    raised: dict[int, str] = {}  # fault id: code, as the samples saw them (latched till acked)

    def sample() -> None:
        left_jogging = seen_jogging = False
        while not stop.is_set():
            before = truth.speed()
            s = sampler.get("/twin/state").json()
            after = truth.speed()
            samples["n"] += 1
            rates.append(s["loop"]["rate_hz"])
            jitters.append(s["loop"]["jitter_p99_ms"])
            raised.update((f["id"], f["code"]) for f in s["faults"] if f["id"] not in known)
            life = s["lifecycle"]
            if pressed.is_set():
                if life == "jogging":
                    if left_jogging:  # back to jogging within one press: the flicker
                        samples["flicker"] += 1
                    seen_jogging, left_jogging = True, False
                elif seen_jogging:
                    left_jogging = True
            else:
                left_jogging = seen_jogging = False
            if life == "enabled" and not s["moving"]:  # READY: the truth's speed then
                samples["ready_truth"] = max(samples["ready_truth"], min(before, after))
            if min(before, after) > MOVING_RAD_S:
                samples["moving"] += 1
                if life == "enabled" and not s["moving"]:
                    samples["ready_lies"] += 1
                    lies.append(f"{before:.3f} {after:.3f} {s['lifecycle']} {s['moving']} "
                                f"{s['motion'] and s['motion']['outcome']} {s['qd']}")
                if not (life in ("moving", "jogging", "homing") or
                        (s["moving"] and life in ("enabled", "fault"))):
                    samples["stop_lies"] += 1
            time.sleep(SAMPLE_S)

    watcher = threading.Thread(target=sample, daemon=True)
    watcher.start()
    presses = expired = 0
    refused: list[str] = []
    end = time.monotonic() + seconds
    sign = 1.0
    while time.monotonic() < end:
        ready(api)  # (the lease renewed; a fault acknowledged and reset)
        hold = uuid.uuid4().hex
        jog = {"mode": "joint", "velocity": [0.3 * sign, 0, 0, 0], "hold": hold}
        presses += 1
        pressed.set()
        released = time.monotonic() + 1.5
        while time.monotonic() < released:
            answer = api.post("/motion/jog", json=jog)
            if answer.status_code == 409 and answer.json().get("state") == "expired":
                expired += 1
                break
            if answer.status_code != 200:
                refused.append(f"{answer.status_code} {answer.text[:160]}")
                break  # a fault: recovered below
            time.sleep(0.1)
        pressed.clear()
        api.post("/motion/stop", params={"hold": hold})
        time.sleep(1.0)
        sign = -sign
    stop.set()
    watcher.join()
    api.delete(f"/lease/{api.headers['X-Lease']}")
    hours = seconds / 3600
    false_faults = [c for c in raised.values() if c != "LOOP_SLOW"]
    return {"rate_hz": statistics.median(rates), "jitter_p99_ms": statistics.median(jitters),
            "false_per_h": len(false_faults) / hours,
            "faults": ",".join(sorted(set(raised.values()))),
            "samples": samples["n"], "moving": samples["moving"],
            "ready_lies": samples["ready_lies"], "stop_lies": samples["stop_lies"],
            "ready_truth": samples["ready_truth"],
            "presses": presses, "expired": expired, "flicker": samples["flicker"],
            "refused": refused, "lies": lies}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="20 s phases (else 120 s)")
    args = parser.parse_args()
    seconds = 20.0 if args.quick else 120.0
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        data = Path(folder)
        port = free_port()
        server = serve(data, port)
        base = f"http://127.0.0.1:{port}"
        try:
            results = {"quiet": phase(base, data, seconds)}
            limit = seconds + 30
            load = busy_loops(BUSY_LOOPS, limit)
            load.append(subprocess.Popen([sys.executable, "-c",
                                          REAL_TIME.format(prio=LOOP_FIFO, limit=limit)]))
            try:
                results["loaded"] = phase(base, data, seconds)
            finally:
                for process in load:
                    process.kill()
                    process.wait()
        finally:
            server.terminate()
            server.wait(timeout=30)
    for name, r in results.items():
        rows.append([name, f"{r['rate_hz']:.1f}", f"{r['jitter_p99_ms']:.1f}",
                     f"{r['false_per_h']:.0f}", r["faults"] or "-",
                     f"{r['ready_lies']}/{r['moving']}", f"{r['ready_truth']:.2f}",
                     f"{r['stop_lies']}/{r['moving']}",
                     f"{r['expired']}/{r['presses']}", str(r["flicker"])])
    print(f"{seconds:.0f} s per phase; lies: samples of {SAMPLE_S * 1e3:.0f} ms with the "
          f"truth above {MOVING_RAD_S} rad/s")
    print_table(["machine", "loop Hz", "jitter p99 ms", "false faults/h", "faults raised",
                 "READY lies", "truth at READY rad/s", "Stop-disabled lies",
                 "presses expired", "flicker"], rows)
    for name, r in results.items():
        for answer in sorted(set(r["refused"])):
            print(f"{name}: a press refused {r['refused'].count(answer)}x: {answer}")
        for lie in r["lies"][:10]:
            print(f"{name}: READY over truth (before after lifecycle moving motion qd): {lie}")


if __name__ == "__main__":
    main()
