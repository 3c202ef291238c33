"""Benchmark of virtual time against real time, in one run: the same cell sorting the same
pieces (the emulator's line, one seed), once live (the emulator and the loop as processes of
their own on a pty, on the wall clock, as `armtwin serve` runs them) and once in lockstep on
a virtual clock (twin/lockstep.py), with the Python controller model and, unless --no-firmware,
with the firmware on the simulated chip (live: `armtwin emulate --firmware`, simavr paced to
real time; each controller is judged against live runs of its own).

Run: `make bench` (all benchmarks) or `.venv/bin/python tests/bench/bench_lockstep.py
[--quick] [--no-firmware]`. Reported per run: the pieces done, the cell's time (virtual s in
lockstep), the machine's time and the ratio of the two (how much faster than real time), the
picks per minute and the median cycle, the tool's tracking error (RMS while moving, mm: the
twin's estimate against its command, from the record's 10 Hz telemetry) and the faults
raised; then how far the lockstep runs lie from the live runs' mean (the peer: if they
differ, the virtual run is the suspect; live runs differ from each other, so the peer is
their mean over --live-runs, and their spread is printed), against issue 27's bounds: picks
per minute within 2 %, the same fault codes, the tracking error within 0.1 mm RMS. It exits
1 when a bound is broken.
"""

from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from tests.firmware_host import firmware_elf
from twin.arm.kinematics import tool_point
from twin.cell.ledger import Ledger
from twin.cell.sequencer import Cell
from twin.cell.settings import CellSettings
from twin.cell.status import RunState
from twin.clock import REAL, Clock, VirtualClock
from twin.description import load_model
from twin.emulator.feeder import StreamSettings
from twin.emulator.process import EmulatorProcess
from twin.emulator.server import EmulatorSettings
from twin.layout import load_layout
from twin.lockstep import Lockstep
from twin.record.store import Recorder
from twin.sync.lifecycle import Lifecycle
from twin.sync.process import ProcessConfig, SyncProcess
from twin.sync.settings import SyncSettings

MODEL = load_model()
SEED = 7
#: issue 27's faithfulness bounds, lockstep against live
PICKS_BOUND = 0.02  # relative
TRACKING_BOUND_MM = 0.1  # RMS, absolute difference


def sort(cell: Cell, clock: Clock, pieces: int) -> float:
    """Run the cell until `pieces` are done (no operator: a prompt ends the run); the cell's
    time taken, s on `clock`."""
    clock.result(cell.twin.enable(), 5)  # the cell needs a homed arm: before the timing
    clock.result(cell.twin.home(), 40)
    # (the homing's answer may come before the state that says its park move ended)
    cell.twin.wait_for(lambda s: s.lifecycle == Lifecycle.ENABLED and all(s.homed), 30)
    started = clock.now()
    cell.start()
    while True:
        status = cell.status()
        counts = status.metrics.counts
        if counts["placed"] + counts["scrapped"] + counts["failed"] >= pieces:
            return clock.now() - started
        if status.prompt is not None:
            raise RuntimeError(f"the cell asked the operator: {status.prompt}")
        if status.run_state == RunState.STOPPED:
            raise RuntimeError(f"the cell stopped: {status.message}")
        if clock.now() - started > 60 * pieces:
            raise RuntimeError(f"not done in {60 * pieces} s: {status}")
        clock.sleep(0.05)


def outcome(ledger: Ledger, recorder: Recorder, took: float, real: float) -> dict[str, Any]:
    cycles = [r.cycle_time for r in ledger.history(1000) if r.cycle_time]
    recorder.flush()
    faults = Counter(f["code"] for f in recorder.latest("faults", 10_000)
                     if f["action"] == "raised")
    rows = recorder.latest("telemetry", 1_000_000)
    span = rows[0]["t"] - rows[-1]["t"] if rows else 0.0
    still = sum(r["data"]["lifecycle"] == "enabled" for r in rows) / max(len(rows), 1)
    return {"done": len(cycles), "took": took, "real": real,
            "per_minute": 60.0 * len(cycles) / took, "cycle": statistics.median(cycles),
            "tracking_mm": tracking_rms_mm(recorder), "faults": dict(faults),
            "still_s": still * span / max(len(cycles), 1)}


def tracking_rms_mm(recorder: Recorder) -> float:
    """The tool's tracking error while the arm moves (a plan or a jog), RMS, mm: the tool
    point of the twin's estimate against that of its command, over the record's telemetry."""
    errors = [float(1e3 * math.dist(tool_point(MODEL, row["data"]["q"], False),
                                    tool_point(MODEL, row["data"]["q_command"], False)))
              for row in recorder.latest("telemetry", 1_000_000)
              if row["data"]["lifecycle"] in ("moving", "jogging")
              and row["data"]["q_command"] is not None]
    return math.sqrt(sum(e * e for e in errors) / len(errors)) if errors else float("nan")


def broken_bounds(run: dict[str, Any], peer: dict[str, Any]) -> list[str]:
    """Which of the faithfulness bounds `run` breaks against the live `peer` (none: [])."""
    broken = []
    if abs(run["per_minute"] / peer["per_minute"] - 1) > PICKS_BOUND:
        broken.append(f"picks/min off by more than {100 * PICKS_BOUND:g} %")
    if set(run["faults"]) != set(peer["faults"]):
        broken.append(f"fault codes {sorted(run['faults'])} against {sorted(peer['faults'])}")
    if not abs(run["tracking_mm"] - peer["tracking_mm"]) <= TRACKING_BOUND_MM:
        broken.append(f"tracking error off by more than {TRACKING_BOUND_MM} mm RMS")
    return broken


def live(pieces: int, firmware: Path | None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        chip = ("--firmware", str(firmware)) if firmware is not None else ()
        emulator = EmulatorProcess(folder, "--pieces", str(pieces), "--seed", str(SEED), *chip)
        twin = SyncProcess(ProcessConfig(MODEL, str(emulator.link), 1_000_000, SyncSettings(),
                                         load_layout(), folder / "twin.db"))
        twin.start()
        ledger = Ledger(folder / "cell.db")
        try:
            twin.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED
                          and s.controller == "IDLE", 30)
            cell = Cell(twin, ledger, CellSettings())
            started = time.perf_counter()
            took = sort(cell, REAL, pieces)
            real = time.perf_counter() - started
            cell.close()
        finally:
            twin.stop()
            emulator.close()
        recorder = Recorder(folder / "twin.db")
        try:
            return outcome(ledger, recorder, took, real)
        finally:
            recorder.close()
            ledger.close()


def lockstep(pieces: int, firmware: Path | None) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        clock = VirtualClock()
        recorder = Recorder(folder / "twin.db", clock=clock)
        ledger = Ledger(folder / "cell.db", clock)
        settings = EmulatorSettings(stream=StreamSettings(count=pieces, seed=SEED), seed=SEED)
        try:
            started = time.perf_counter()
            with Lockstep(MODEL, settings, recorder=recorder, clock=clock,
                          firmware=firmware) as rig:
                cell = Cell(rig.loop, ledger, CellSettings())
                took = sort(cell, clock, pieces)
                real = time.perf_counter() - started
                cell.close()
            return outcome(ledger, recorder, took, real)
        finally:
            recorder.close()
            ledger.close()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="3 pieces instead of 10")
    parser.add_argument("--no-firmware", action="store_true")
    parser.add_argument("--live-runs", type=int, default=3, help="live runs (default 3): the "
                        "peer is their mean, and their spread is shown")
    args = parser.parse_args()
    pieces = 3 if args.quick else 10
    controllers: dict[str, Path | None] = {"Python controller model": None}
    if not args.no_firmware:
        controllers["firmware on the simulated chip"] = firmware_elf()
    results: dict[str, dict[str, Any]] = {}
    for controller, elf in controllers.items():  # each against live runs of its own kind
        for i in range(args.live_runs):
            results[f"live {i + 1}, {controller} (processes, pty, wall clock)"] = live(
                pieces, elf)
        results[f"lockstep, {controller}"] = lockstep(pieces, elf)
    print_table(["run", "pieces", "cell's time s", "machine's s", "x real time", "picks/min",
                 "cycle p50 s", "tracking mm RMS", "at rest s/piece", "faults raised"], [
        [name, str(r["done"]), f"{r['took']:.1f}", f"{r['real']:.1f}",
         f"{r['took'] / r['real']:.2f}", f"{r['per_minute']:.2f}", f"{r['cycle']:.2f}",
         f"{r['tracking_mm']:.3f}", f"{r['still_s']:.2f}",
         ", ".join(f"{k} {v}" for k, v in sorted(r["faults"].items())) or "none"]
        for name, r in results.items()])
    unfaithful = False
    for controller in controllers:
        lives = [r for name, r in results.items()
                 if name.startswith("live") and controller in name]
        peer: dict[str, Any] = {key: statistics.mean(r[key] for r in lives)
                                for key in ("per_minute", "cycle", "tracking_mm")}
        peer["faults"] = {code: 1 for r in lives for code in r["faults"]}

        def spread(key: str, lives: list[dict[str, Any]] = lives,
                   peer: dict[str, Any] = peer) -> str:
            values = [r[key] for r in lives]
            return f"{peer[key]:.3f} mean ({min(values):.3f} .. {max(values):.3f})"

        r = results[f"lockstep, {controller}"]
        broken = broken_bounds(r, peer)
        unfaithful |= bool(broken)
        print(f"{controller}, live, {len(lives)} runs: picks/min {spread('per_minute')}, "
              f"tracking {spread('tracking_mm')} mm RMS; lockstep: picks/min "
              f"{100 * (r['per_minute'] / peer['per_minute'] - 1):+.1f} %, cycle p50 "
              f"{100 * (r['cycle'] / peer['cycle'] - 1):+.1f} %, tracking "
              f"{r['tracking_mm'] - peer['tracking_mm']:+.3f} mm RMS against the live mean: "
              + ("; ".join(broken) if broken else "within the bounds"))
    if unfaithful:
        sys.exit(1)


if __name__ == "__main__":
    main()
