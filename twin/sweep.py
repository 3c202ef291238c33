"""A sweep: one scenario run for every combination of the values given for some of its
settings (`--set cell.speed=0.6,0.8,1.0 --set cell.settle=0.02,0.05`: six runs), each in a
process of its own, as many at once as there are workers; then one table comparing them, and
the best by the objective: the most picks per minute of the runs that did every piece
without a drop (a run that did not end, or dropped one, is not a candidate).

Every combination is checked (twin/scenario.py's `load`) before the first runs. The folder
holds a folder per run (its record and report.json), `sweep.json` (every run's figures and
the best) and `sweep.md` (the table).
"""

from __future__ import annotations

import itertools
import json
import multiprocessing
import tomllib
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any

from .errors import InvalidInput
from .scenario import load, run

#: at most this many runs in one sweep
MAX_RUNS = 256


def parse_set(text: str) -> tuple[str, list[Any]]:
    """"cell.speed=0.6,0.8" -> ("cell.speed", [0.6, 0.8]); each value as TOML reads it (a
    word that is not TOML is a string: profile=jerk,trapezoid)."""
    name, sep, values = text.partition("=")
    if not sep or not name.strip() or not values.strip():
        raise InvalidInput(f"--set {text!r}: give table.key=value[,value...]")
    parsed = []
    for item in values.split(","):
        try:
            parsed.append(tomllib.loads(f"v = {item.strip()}")["v"])
        except tomllib.TOMLDecodeError:
            parsed.append(item.strip())
    return name.strip(), parsed


def _one(job: tuple[Path, Path, dict[str, Any]]) -> dict[str, Any]:
    path, folder, overrides = job
    return run(path, folder, None, overrides)


def sweep(path: Path, out: Path, sets: dict[str, list[Any]], workers: int = 2,
          progress: Callable[[str], None] | None = None) -> dict[str, Any]:
    """Run every combination of `sets` ("table.key": values) of the scenario in `path` into
    `out`; the summary (also `out`/sweep.json and sweep.md)."""
    names = list(sets)
    combinations = [dict(zip(names, values, strict=True))
                    for values in itertools.product(*(sets[n] for n in names))]
    if not combinations or len(combinations) > MAX_RUNS or not 1 <= workers <= 64:
        raise InvalidInput(f"a sweep runs 1 to {MAX_RUNS} combinations ({len(combinations)} "
                           f"given) on 1 to 64 workers")
    for overrides in combinations:
        load(path, overrides)  # every one is checked before the first runs
    out.mkdir(parents=True, exist_ok=True)
    jobs = [(Path(path), out / f"run-{i + 1}", overrides)
            for i, overrides in enumerate(combinations)]
    reports = []
    # fresh processes: each run's pybullet worlds and threads are its own
    with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool:
        for i, report in enumerate(pool.map(_one, jobs)):
            reports.append(report)
            if progress is not None:
                progress(f"run {i + 1}/{len(jobs)} {report['settings']}: {report['verdict']}, "
                         f"{report['picks_per_minute'] or 0:.2f} picks/min")
    rows = [{"run": i + 1, "settings": r["settings"], "verdict": r["verdict"],
             "pieces_done": r["pieces_done"], "picks_per_minute": r["picks_per_minute"],
             "cycle_p50_s": r["cycle_s"]["p50"], "dropped": r["faults"].get("PART_DROPPED", 0),
             "faults": r["faults"], "time_s": r["time_s"], "real_s": r["real_s"]}
            for i, r in enumerate(reports)]
    candidates = [row for row in rows if row["verdict"] == "done" and row["dropped"] == 0]
    best = max(candidates, key=lambda row: row["picks_per_minute"], default=None)
    summary = {"scenario": str(path), "objective": "the most picks per minute with every "
               "piece done and none dropped", "runs": rows,
               "best": best["run"] if best else None}
    (out / "sweep.json").write_text(json.dumps(summary, indent=1) + "\n")
    (out / "sweep.md").write_text(_table(rows, best))
    return summary


def _table(rows: list[dict[str, Any]], best: dict[str, Any] | None) -> str:
    names = list(rows[0]["settings"])
    lines = ["| run | " + " | ".join(names) + " | verdict | picks/min | cycle p50 s | "
             "dropped | faults |", "|" + " --- |" * (len(names) + 6)]
    for row in rows:
        mark = " (best)" if best is row else ""
        faults = ", ".join(f"{k} {v}" for k, v in row["faults"].items()) or "none"
        lines.append(f"| {row['run']}{mark} | " + " | ".join(
            str(row["settings"][n]) for n in names) + f" | {row['verdict']} | "
            f"{row['picks_per_minute'] or 0:.2f} | {row['cycle_p50_s'] or 0:.2f} | "
            f"{row['dropped']} | {faults} |")
    return "\n".join(lines) + "\n"
