"""Benchmark of the serial link against the emulator on a real pty.

Run: `make bench-link` (or `.venv/bin/python tests/bench/bench_link.py [--quick]`).
Rows: setpoint-to-acknowledgement round trip (median, p99) over N sequential frames; the
feedback rate the host decodes at 500 Hz and the frames lost. Targets: p99 <= 5 ms; 500 Hz
feedback without a lost frame.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from twin.emulator.process import EmulatorProcess
from twin.link.protocol import ControllerState, Enable, Setpoint
from twin.link.transport import SerialLink


def round_trips(link: SerialLink, message: Setpoint, frames: int) -> list[float]:
    """`frames` sequential frame -> acknowledgement round trips, sorted, s."""
    rtts = []
    for _ in range(frames):
        start = time.perf_counter()
        link.wait_ack(link.send(message), 1.0)
        rtts.append(time.perf_counter() - start)
    return sorted(rtts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="1,000 frames, 3 s of feedback")
    args = parser.parse_args()
    frames = 1000 if args.quick else 10_000
    seconds = 3.0 if args.quick else 10.0
    with tempfile.TemporaryDirectory() as folder:
        emulator = EmulatorProcess(Path(folder), "--feedback-hz", "500")
        try:
            with SerialLink(str(emulator.link)) as link:
                link.wait_connected(5.0)
                state = link.wait_state(lambda s: s.state == ControllerState.IDLE, 5.0)
                link.wait_ack(link.send(Enable(True)), 1.0)
                hold = Setpoint(0, state.position, (0.0,) * 4)
                rtts = round_trips(link, hold, frames)
                before = link.stats()
                received_before = before.frames_rx
                t0 = time.monotonic()
                while time.monotonic() - t0 < seconds:
                    link.send(hold)  # keep the watchdog fed
                    time.sleep(0.01)
                after = link.stats()
                elapsed = time.monotonic() - t0
        finally:
            emulator.close()
    acks = (after.frames_tx - before.frames_tx)
    states = after.frames_rx - received_before - acks
    p50, p99 = statistics.median(rtts) * 1e3, rtts[int(0.99 * len(rtts))] * 1e3
    print_table(("what", "measured", "target"), [
        (f"setpoint -> ack round trip, {frames} frames", f"p50 {p50:.3f} ms, p99 {p99:.3f} ms",
         "p99 <= 5 ms"),
        (f"feedback at 500 Hz for {seconds:.0f} s",
         f"{states / elapsed:.1f} Hz decoded, {after.dropped - before.dropped} lost",
         "500 Hz, 0 lost"),
        ("link errors (crc, malformed) over the run", f"{after.crc_errors}, {after.malformed}",
         "0, 0"),
    ])

if __name__ == "__main__":
    main()
