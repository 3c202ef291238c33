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
    report = run(path, folder / "report", folder=folder)
    took = time.monotonic() - started
    with sqlite3.connect(folder / "report" / "twin.db") as db:
        faults = db.execute("SELECT t, code, action, data FROM faults ORDER BY id").fetchall()
        samples = db.execute("SELECT t, n FROM health WHERE asset = 'cup' ORDER BY id").fetchall()
    advisories = [(t, json.loads(data)) for t, code, action, data in faults
                  if code == "CUP_WORN" and action == "raised"]
    failed = next((t for t, code, action, _ in faults
                   if code in FAILURES and action == "raised"), None)
    # the picks done by then: the samples (each a grip that held) before that time
    failed_at = None if failed is None else sum(1 for t, _ in samples if t < failed)
    return {"kind": kind, "picks": picks, "verdict": report["verdict"],
            "done": report["pieces_done"], "real_s": took, "x": report["x_real_time"],
            "advisories": len(advisories),
            "advised_at": advisories[0][1]["count"] if advisories else None,
            "rul": advisories[0][1]["rul"] if advisories else None,
            "failed_at": failed_at, "faults": report["faults"]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--picks", type=int, default=2000, help="the wearing cup's life")
    parser.add_argument("--clean", type=int, default=5000, help="the clean shift's picks")
    parser.add_argument("--only", choices=("wear", "clean"))
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--out", type=Path, default=Path("/tmp/bench_health"))
    args = parser.parse_args()
    runs = [(k, n) for k, n in (("wear", args.picks), ("clean", args.clean))
            if args.only in (None, k)]
    with ProcessPoolExecutor(len(runs)) as pool:
        results = list(pool.map(one, *zip(*runs, strict=True),
                                [args.out] * len(runs), [args.seed] * len(runs)))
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
        rows.append([r["kind"], str(r["picks"]), str(r["done"]), str(r["advisories"]),
                     str(r["advised_at"]), "-" if r["rul"] is None else f"{r['rul']:.0f}",
                     str(r["failed_at"]), "-" if error is None else f"{error:+.1%}",
                     f"{r['real_s']:.0f}", f"{r['x']}", r["verdict"]])
    print_table(["run", "picks", "done", "advisories", "advised at pick", "RUL (picks)",
                 "failed at pick", "RUL error", "real s", "x real time", "verdict"], rows)
    for r in results:
        print(f"{r['kind']}: faults {r['faults']}")
    if broken:
        print("BOUNDS BROKEN: " + "; ".join(broken))
        sys.exit(1)


if __name__ == "__main__":
    main()
