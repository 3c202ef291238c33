"""Benchmark of the condition monitor (twin/health/) against issue 30's figures, on scenarios in
virtual time (twin/scenario.py: the cell, the twin and the emulated line in lockstep, the
sensors' noise on), with the monitor's default settings and the cup's limits of
urdf/cell.toml:

- wear: a cup that wears from new to a torn seal over --picks picks (its leak rising by the
  same amount each seal, the seal tearing where its held vacuum reaches the layout's worn
  limit): the pick of the first advisory, its RUL, the first failed pick (a drop or a grip
  that does not seal), and the RUL's error against the picks that truly remained. Bounds:
  the advisory at least 200 picks before the failure, its RUL within 25 % of the truth.
- clean: --clean picks with a new cup that does not wear: advisories raised (bound: none).

Beside them, the picks per minute over the 200 picks before the wear's first advisory and
the 200 after, in both runs (an advisory never slows the cell: the clean run's change over
the same picks is the noise).

Run: `.venv/bin/python tests/bench/bench_health.py [--picks 2000] [--clean 5000] [--only
wear|clean]`; each scenario runs in a process of its own, both at once (two cores): at ~20
picks a minute of the machine's time (2.3x real time), ~1.7 h for the wear and ~4 h for the
5,000-pick shift. Exits 1 when a bound is broken. The scenarios' reports stay in --out
(report.json, twin.db).
"""

from __future__ import annotations

import argparse
import json
import sqlite3
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from tests.bench.table import print_table
from twin.emulator.vacuum import VacuumModel
from twin.layout import load_layout
from twin.scenario import run

ADVISED_BEFORE = 200  # picks, at least
RUL_BOUND = 0.25  # relative
FAILURES = ("PICK_FAILED", "PART_DROPPED", "VACUUM_LOST")
ADVISORIES = ("CUP_WORN", "GAUGE_DRIFT")  # the condition monitor's (twin/health/monitor.py)
AROUND = 200  # picks before and after the advisory whose rate is compared


def scenario(picks: int, wear: bool, seed: int) -> str:
    """The scenario file: `picks` pieces (no holed ones: every pick is a grip that seals
    while the cup is whole), the cup wearing to its tear at pick `picks` if `wear`."""
    text = f"""
[run]
seed = {seed}
pieces = {picks + (2 if wear else 0)}
max_time = {7.0 * (picks + 10):.1f}
[line]
scrap = 0.3
holed = 0.0
unknown = 0.0
"""
    if wear:
        # the held vacuum is sealed_kpa / (1 + wear): it reaches the worn limit at the tear
        tear = VacuumModel().sealed_kpa / load_layout().cup.worn_kpa - 1.0
        text += f"""
[[fault]]
at = 0.0
cmd = "faults"
wear_per_grip = {tear / picks!r}
tear_at = {tear!r}
"""
    return text


def one(kind: str, picks: int, out: Path, seed: int) -> dict[str, Any]:
    """Run one scenario; its figures."""
    folder = out / kind
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / "scenario.toml"
    path.write_text(scenario(picks, kind == "wear", seed))
    started = time.monotonic()
    run(path, folder / "report", folder=folder)
    return figures(kind, picks, folder, time.monotonic() - started)


def figures(kind: str, picks: int, folder: Path, took: float | None) -> dict[str, Any]:
    """A run's figures from its report and record (in `folder`): the first advisory (the
    pick it came at, its RUL), the first failed pick, and picks per minute over the 200
    picks before and after `advised at` (the clean run: at the wear run's pick, if given)."""
    report = json.loads((folder / "report" / "report.json").read_text())
    with sqlite3.connect(folder / "report" / "twin.db") as db:
        faults = db.execute("SELECT t, code, action, data FROM faults ORDER BY id").fetchall()
        samples = db.execute("SELECT t, n FROM health WHERE asset = 'cup' ORDER BY id").fetchall()
    with sqlite3.connect(folder / "report" / "cell.db") as db:
        done = [t for (t,) in db.execute("SELECT finished FROM pieces WHERE finished IS NOT "
                                         "NULL ORDER BY finished")]
    advisories = [(t, code, json.loads(data)) for t, code, action, data in faults
                  if code in ADVISORIES and action == "raised"]
    cup = [data for _, code, data in advisories if code == "CUP_WORN"]
    failed = next((t for t, code, action, _ in faults
                   if code in FAILURES and action == "raised"), None)
    # the picks done by then: the samples (each a grip that held) before that time
    failed_at = None if failed is None else sum(1 for t, _ in samples if t < failed)
    return {"kind": kind, "picks": picks, "verdict": report["verdict"],
            "done": report["pieces_done"], "real_s": took or report["real_s"],
            "x": report["x_real_time"], "advisories": len(advisories),
            "advised_at": cup[0]["count"] if cup else None,
            "rul": cup[0]["rul"] if cup else None,
            "failed_at": failed_at, "faults": report["faults"], "done_times": done}


def rate(done: list[float], first: int, last: int) -> float | None:
    """Picks per minute from piece `first` to piece `last` done (0-based), None if short."""
    if first < 0 or last >= len(done) or last <= first:
        return None
    return 60.0 * (last - first) / (done[last] - done[first])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--picks", type=int, default=2000, help="the wearing cup's life")
    parser.add_argument("--clean", type=int, default=5000, help="the clean shift's picks")
    parser.add_argument("--only", choices=("wear", "clean"))
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench_health"))
    parser.add_argument("--figures", action="store_true", help="the figures of the runs in "
                        "--out, made before (no new run)")
    args = parser.parse_args()
    runs = [(k, n) for k, n in (("wear", args.picks), ("clean", args.clean))
            if args.only in (None, k)]
    if args.figures:  # (the runs in --out, made before: their figures only)
        results = [figures(k, n, args.out / k, None) for k, n in runs]
    else:
        with ProcessPoolExecutor(len(runs)) as pool:
            results = list(pool.map(one, *zip(*runs, strict=True),
                                    [args.out] * len(runs), [args.seed] * len(runs)))
    advised = next((r["advised_at"] for r in results if r["kind"] == "wear"), None)
    rows, broken = [], []
    for r in results:
        error = None
        if r["kind"] == "wear":
            if r["advised_at"] is None or r["failed_at"] is None:
                broken.append(f"wear: advised at {r['advised_at']}, failed at {r['failed_at']}")
            else:
                truth = r["failed_at"] - r["advised_at"]
                error = (r["rul"] - truth) / truth
                if truth < ADVISED_BEFORE or abs(error) > RUL_BOUND:
                    broken.append(f"wear: advised {truth} picks before the failure, the RUL "
                                  f"{r['rul']:.0f} off by {error:+.0%}")
        elif r["advisories"]:
            broken.append(f"clean: {r['advisories']} advisories")
        at = advised if advised is not None else r["done"] // 2
        before = rate(r["done_times"], at - AROUND, at - 1)
        after = rate(r["done_times"], at, at + AROUND - 1)
        speeds = "-" if before is None or after is None else f"{before:.2f} / {after:.2f}"
        rows.append([r["kind"], str(r["picks"]), str(r["done"]), str(r["advisories"]),
                     str(r["advised_at"]), "-" if r["rul"] is None else f"{r['rul']:.0f}",
                     str(r["failed_at"]), "-" if error is None else f"{error:+.1%}",
                     speeds, f"{r['real_s']:.0f}", f"{r['x']}", r["verdict"]])
    print_table(["run", "picks", "done", "advisories", "advised at pick", "RUL (picks)",
                 "failed at pick", "RUL error", f"picks/min {AROUND} before / after",
                 "real s", "x real time", "verdict"], rows)
    for r in results:
        print(f"{r['kind']}: faults {r['faults']}")
    if broken:
        print("BOUNDS BROKEN: " + "; ".join(broken))
        sys.exit(1)


if __name__ == "__main__":
    main()
