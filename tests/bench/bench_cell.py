"""Benchmark of the pick-and-place cell against the emulator, in one run: cycle time and
picks per minute with the default arm limits (minimum-time moves) against the seed's fixed
timings (every joint move a 5 s quintic, every line 3 s at constant speed) as the baseline.

Run: `make bench` (all benchmarks) or `.venv/bin/python tests/bench/bench_cell.py [--quick]`.
Each configuration sorts N pieces (8, 3 with --quick) from the emulated line, no injected
failures. Every move the cell sends is recorded on its way to the twin and compared with the
minimum time the joints' limits allow for the same start and goal (the unscaled model; the
guarded descents, limited by the touch speed, are listed apart). A move the twin aborts (a
following error) is reset and retried as an operator would, and counted. Target: every move
within 5 % of that minimum.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from twin.arm.line import LineTrajectory, plan_line
from twin.arm.trajectory import JointTrajectory, Spline, plan_joint, plan_waypoints
from twin.cell.ledger import Ledger
from twin.cell.sequencer import Cell
from twin.cell.settings import CellSettings
from twin.description import load_model
from twin.emulator.process import EmulatorProcess
from twin.layout import load_layout
from twin.sync.lifecycle import Lifecycle
from twin.sync.process import ProcessConfig, SyncProcess
from twin.sync.settings import SyncSettings

MODEL = load_model()


class Recording:
    """The real twin, with every plan the cell executes noted on its way through."""

    def __init__(self, twin: SyncProcess) -> None:
        self._twin = twin
        self.plans: list[tuple[JointTrajectory, float | None]] = []

    def execute(self, trajectory: JointTrajectory, check_dt: float = 0.01,
                guard_n: float | None = None, payload: Any = None) -> Any:
        self.plans.append((trajectory, guard_n))
        return self._twin.execute(trajectory, check_dt, guard_n, payload)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._twin, name)


def minimum(plan: JointTrajectory) -> float:
    """The shortest time the unscaled joint limits allow for the same move."""
    if isinstance(plan, LineTrajectory):
        near = plan.evaluate(np.array([0.0]))[0][0]
        return plan_line(MODEL, plan.start, plan.goal, plan.pitch, plan.profile,
                         near=near).duration
    if isinstance(plan, Spline):
        return plan_waypoints(MODEL, plan.waypoints).duration
    ends = plan.evaluate(np.array([0.0, plan.duration]))[0]
    return plan_joint(MODEL, ends[0], ends[1], plan.profile).duration


def run(pieces: int, settings: CellSettings) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as name:
        folder = Path(name)
        emulator = EmulatorProcess(folder, "--pieces", str(pieces), "--holed", "0",
                                   "--seed", "2")
        twin = SyncProcess(ProcessConfig(MODEL, str(emulator.link), 1_000_000,
                                         SyncSettings(), load_layout(), None))
        twin.start()
        ledger = Ledger(folder / "cell.db")
        recording = Recording(twin)
        try:
            twin.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED
                          and s.controller == "IDLE", 30)
            cell = Cell(recording, ledger, settings)  # type: ignore[arg-type]
            started = time.monotonic()
            aborted = 0
            cell.start()
            deadline = started + 60 * pieces
            while time.monotonic() < deadline:
                counts = cell.status().metrics.counts
                if counts["placed"] + counts["scrapped"] + counts["failed"] >= pieces:
                    break
                prompt = cell.status().prompt
                if prompt is not None and prompt.code != "MOTION_FAILED":
                    raise RuntimeError(f"the cell asked the operator: {prompt}")
                if prompt is not None:  # an aborted move: reset and retry, counted
                    aborted += 1
                    twin.acknowledge(None).result(5)
                    twin.reset().result(10)
                    twin.wait_for(lambda s: s.lifecycle != Lifecycle.FAULT, 5)
                    cell.resolve("retry")
                time.sleep(0.1)
            wall = time.monotonic() - started
            cycles = [r["cycle_time"] for r in ledger.history(1000) if r["cycle_time"]]
            cell.close()
        finally:
            twin.stop()
            ledger.close()
            emulator.close()
    free = [(plan.duration, minimum(plan)) for plan, guard in recording.plans if guard is None]
    ratios = [d / m for d, m in free if m > 0]
    descents = [plan.duration for plan, guard in recording.plans if guard is not None]
    return {"cycle_median": statistics.median(cycles), "cycle_max": max(cycles),
            "per_minute": 60.0 * len(cycles) / wall, "moves": len(free),
            "ratio_median": statistics.median(ratios), "ratio_max": max(ratios),
            "descent_median": statistics.median(descents), "done": len(cycles),
            "aborted": aborted}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    pieces = 3 if args.quick else 8
    default = run(pieces, CellSettings())
    full = run(pieces, CellSettings(speed=1.0))
    seed = run(pieces, CellSettings(profile="quintic", joint_duration=5.0,
                                    line_timing="constant", line_duration=3.0))
    rows = []
    for name, r in ((f"default: minimum time at {CellSettings().speed:.0%} of the limits",
                     default), ("minimum time at 100 % of the limits", full),
                    ("seed timings (5 s joint, 3 s line)", seed)):
        rows.append([name, str(r["done"]), f"{r['cycle_median']:.2f}", f"{r['cycle_max']:.2f}",
                     f"{r['per_minute']:.2f}", str(r["moves"]), f"{r['ratio_median']:.3f}",
                     f"{r['ratio_max']:.3f}", f"{r['descent_median']:.2f}", str(r["aborted"])])
    print_table(["configuration", "pieces", "cycle p50 s", "cycle max s", "picks/min",
                 "moves", "move/min p50", "move/min max", "descent s", "aborted moves"], rows)
    print(f"speed-up over the seed's timings: "
          f"{seed['cycle_median'] / default['cycle_median']:.2f}x cycle time; target: every "
          f"move within 5 % of its minimum: {'met' if default['ratio_max'] <= 1.05 else 'NOT met'}"
          f" (max {default['ratio_max']:.3f})")


if __name__ == "__main__":
    main()
