"""Benchmark of the twin synchroniser against the emulator on a real pty.

Run: `make bench` (all benchmarks) or `.venv/bin/python tests/bench/bench_sync.py [--quick]`.
The loop runs in its own process (twin.sync.process), as `armtwin serve` runs it.
Rows: the loop's achieved rate and cycle start jitter (p50 / p99 / max) at 100 and 250 Hz
while it streams back-and-forth motions for 60 s (10 s with --quick), and the e-stop latency
from `SyncLoop.estop()` to the emulator's plant joints at rest (|qd| < 0.01 rad/s), over 20
trials (5). Targets: 250 Hz with p99 jitter <= 1 ms; e-stop p99 <= 20 ms.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from twin.arm.trajectory import plan_joint
from twin.description import load_model
from twin.emulator.process import EmulatorProcess
from twin.layout import load_layout
from twin.sync.lifecycle import Lifecycle
from twin.sync.process import ProcessConfig, SyncProcess
from twin.sync.settings import SyncSettings

MODEL = load_model()


def session(folder: Path, settings: SyncSettings) -> tuple[EmulatorProcess, SyncProcess]:
    """The emulator and the twin's loop in its own process, as the server runs it."""
    emulator = EmulatorProcess(folder, "--feedback-hz", "500")
    loop = SyncProcess(ProcessConfig(MODEL, str(emulator.link), 1_000_000, settings,
                                     load_layout(), None))
    loop.start()
    loop.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED, 30)
    return emulator, loop


def loop_rate(rate: float, seconds: float) -> tuple[float, float, float, float, int, list[str]]:
    """The loop's statistics after `seconds` of back-and-forth motions, and the faults it
    raised meanwhile (each acknowledged and reset so that the run goes on)."""
    with tempfile.TemporaryDirectory() as folder:
        emulator, loop = session(Path(folder), SyncSettings(
            rate_hz=rate, jitter_window=int(rate * seconds) + 10))
        try:
            loop.enable().result(5)
            home = np.array(loop.snapshot().q)
            away = home + np.array([0.6, -0.2, 0.3, -0.3])
            t0 = time.monotonic()
            forth = True
            faults: list[str] = []
            while time.monotonic() - t0 < seconds:
                start, goal = (home, away) if forth else (away, home)
                plan = plan_joint(MODEL, np.array(loop.snapshot().q_command), goal, "quintic",
                                  max(1.0, plan_joint(MODEL, start, goal).duration))
                status = loop.wait_motion(loop.execute(plan).result(5), 10)
                if status.outcome != "succeeded":
                    faults.append(status.reason)
                    loop.acknowledge().result(5)
                    loop.reset().result(5)
                forth = not forth
            stats = loop.snapshot().loop
            return stats.rate_hz, stats.jitter_p50_ms, stats.jitter_p99_ms, stats.jitter_max_ms, \
                stats.overruns, faults
        finally:
            loop.stop()
            emulator.close()


def estop_latency(trials: int) -> tuple[list[float], list[float]]:
    """(call -> the controller in ESTOP, call -> the plant's joints at rest), s, sorted."""
    latencies, signals = [], []
    with tempfile.TemporaryDirectory() as folder:
        emulator, loop = session(Path(folder), SyncSettings(rate_hz=250))
        try:
            for _ in range(trials):
                loop.enable().result(5)
                q = np.array(loop.snapshot().q_command)
                sign = 1.0 if q[0] < 0 else -1.0
                loop.execute(plan_joint(MODEL, q, q + np.array([sign * 1.0, 0, 0, 0]),
                                        "quintic", 2.0)).result(5)
                loop.wait_for(lambda s: s.motion is not None and s.motion.elapsed > 0.9, 5)
                called = time.perf_counter()
                loop.estop()
                signalled = None
                while True:
                    truth = emulator.command(cmd="truth")
                    if signalled is None and truth["state"] == "ESTOP":
                        signalled = time.perf_counter() - called
                    if signalled is not None and max(abs(v) for v in truth["qd"]) < 0.01:
                        break
                latencies.append(time.perf_counter() - called)
                signals.append(signalled)
                loop.wait_for(lambda s: s.lifecycle == Lifecycle.ESTOP, 2)
                loop.acknowledge().result(2)
                loop.reset().result(5)
        finally:
            loop.stop()
            emulator.close()
    return sorted(signals), sorted(latencies)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="10 s per rate, 5 e-stops")
    args = parser.parse_args()
    seconds = 10.0 if args.quick else 60.0
    trials = 5 if args.quick else 20
    rows = []
    for rate in (100.0, 250.0):
        achieved, p50, p99, worst, overruns, faults = loop_rate(rate, seconds)
        rows.append((f"loop at {rate:.0f} Hz for {seconds:.0f} s, streaming motions",
                     f"{achieved:.2f} Hz, jitter p50 {p50:.3f} / p99 {p99:.3f} / max "
                     f"{worst:.2f} ms, {overruns} overruns, {len(faults)} aborted motions",
                     "p99 <= 1 ms" if rate == 250 else ""))
        for reason in faults:
            print(f"  {rate:.0f} Hz: a motion aborted: {reason}")
    signals, latencies = estop_latency(trials)
    for what, values, target in (("e-stop call -> controller in ESTOP", signals, ""),
                                 ("e-stop call -> plant joints at rest", latencies,
                                  "p99 <= 20 ms")):
        p99 = values[min(len(values) - 1, int(0.99 * len(values)))]
        rows.append((f"{what}, {trials} trials",
                     f"p50 {statistics.median(values) * 1e3:.1f} ms, p99 {p99 * 1e3:.1f} ms",
                     target))
    print_table(("what", "measured", "target"), rows)


if __name__ == "__main__":
    main()
