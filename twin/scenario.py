"""A production scenario in virtual time: the cell, the twin and the emulated line run in
lockstep (twin/lockstep.py) as a scenario file says, and a report says how it went.

A scenario file (TOML; `scenarios/` holds examples) has these tables, every key optional:

    [run]       seed (int: the line's pieces and the emulator's noise), controller ("model"
                or "firmware"), firmware (for "firmware": the ELF `make firmware` builds, its
                path relative to the file's folder), pieces (the run
                ends when that many are done), max_time (s of the cell's time: the run ends
                there with that verdict, never hangs), start (4 joint angles, rad: where the
                arm stands at power-up, parked by default; the run homes it before the cell
                starts, as the operator does)
    [line]      the piece stream: scrap, unknown, holed (fractions)
    [cell]      any of the cell's settings (twin/cell/settings.py: speed, settle, ...)
    [operator]  after (s: how long the operator takes to answer a prompt), and per prompt
                code the answer (PICK_FAILED = "scrap", ...); the answer is one the prompt
                offers, else the run stops with that verdict
    [[fault]]   at (s), cmd and its fields: an emulator control command at that time
                (cmd = "faults", leak = true; cmd = "faults", stalled = [2]; a cup that
                wears: cmd = "faults", wear_per_grip = 0.00025, tear_at = 0.5; j2's
                reducer 30 % stiffer: cmd = "faults", friction = [1, 1.3, 1, 1]; ...)
    [health]    the condition monitor's settings (twin/health/assets.py: baseline, window,
                trust, horizon, repeat, hold_after_s)

The run's times (max_time, a fault's at, the report's) count from the cell's start, once the
run has enabled and homed the arm (`homing_s` in the report: when that was).

`run(path, out)` writes into `out` the record the live twin keeps (twin.db, cell.db: the
dashboard's replay opens them) and `report.json`: the verdict, the pieces, picks per minute,
cycle times, each phase of the cycle's times (p50, p90, max, and per piece), retries, the
operator's answers, the faults raised by code (the condition monitor's advisories too), each
asset's health at the end, the worst tracking error, every piece's fate,
when each piece was done and each fault raised, and how much faster than real time it ran;
and `report.html`, the same on one page with its plots (twin/scenario_page.py). The same
file gives the same report, but for that last figure.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import re
import statistics
import tomllib
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .cell.ledger import Ledger
from .cell.sequencer import Cell
from .cell.settings import CellSettings
from .cell.status import RunState
from .clock import REAL, VirtualClock
from .description import load_model
from .emulator.feeder import StreamSettings
from .emulator.server import EmulatorSettings
from .errors import ArmtwinError, Conflict, InvalidInput
from .health.assets import HealthSettings
from .health.monitor import HealthMonitor, health_json
from .lockstep import Lockstep
from .record.store import Recorder
from .scenario_page import page
from .sync.lifecycle import Lifecycle

#: what the operator answers a prompt the file does not name (an answer it offers)
DEFAULT_ANSWERS = {"PICK_FAILED": "scrap", "RACK_FULL": "emptied", "PART_DROPPED": "continue",
                   "MOTION_FAILED": "retry", "PART_MISSING": "continue",
                   "PIECE_UNACCOUNTED": "continue", "PIECE_REPEATED": "scrap"}
RUN_KEYS: dict[str, type] = {"seed": int, "controller": str, "firmware": str, "pieces": int,
            "max_time": float, "start": list}
LINE_KEYS: dict[str, type] = {"scrap": float, "unknown": float, "holed": float}


@dataclass(frozen=True)
class Fault:
    """An emulator control command (`command`, with "cmd") at `at` s of the cell's time."""

    at: float
    command: dict[str, Any]


@dataclass(frozen=True)
class Scenario:
    """A scenario file, checked (see the module's docstring)."""

    seed: int = 0
    firmware: Path | None = None
    start: tuple[float, ...] | None = None
    pieces: int = 10
    max_time: float = 3600.0
    stream: StreamSettings = field(default_factory=StreamSettings)
    cell: CellSettings = field(default_factory=CellSettings)
    after: float = 5.0
    answers: dict[str, str] = field(default_factory=dict)
    faults: tuple[Fault, ...] = ()
    health: HealthSettings = field(default_factory=HealthSettings)


def load(path: Path, overrides: dict[str, Any] | None = None,
         folder: Path | None = None) -> Scenario:
    """The scenario in `path`, with `overrides` ("table.key": value, a sweep's) in place of
    the file's values, its firmware's path relative to `folder` (default: the file's);
    InvalidInput naming the key (and its line, or the override) for an unknown key, a bad
    value or an impossible combination, before anything runs."""
    text = Path(path).read_text()
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InvalidInput(f"{path}: not TOML: {exc}") from None
    for name, value in (overrides or {}).items():
        table, _, key = name.partition(".")
        if not key or table == "fault" or not isinstance(data.get(table, {}), dict):
            raise InvalidInput(f"--set {name}: give a table's key, as cell.speed")
        data.setdefault(table, {})[key] = value

    def bad(table: str, key: str, why: str) -> InvalidInput:
        if f"{table}.{key}" in (overrides or {}):
            return InvalidInput(f"{path}: --set {table}.{key}: {why}")
        return InvalidInput(f"{path}:{_line(text, table, key)}: [{table}] {key}: {why}")

    def typed(table: str, key: str, value: Any, kind: type) -> Any:
        if kind is float and isinstance(value, int) and not isinstance(value, bool):
            value = float(value)
        if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
            raise bad(table, key, f"must be {kind.__name__}, got {value!r}")
        return value

    unknown = set(data) - {"run", "line", "cell", "operator", "fault", "health"}
    if unknown:
        key = sorted(unknown)[0]
        raise InvalidInput(f"{path}:{_line(text, key, '')}: unknown table [{key}]; the tables "
                           "are run, line, cell, operator, health and [[fault]]")
    def known(name: str, keys: dict[str, type]) -> dict[str, Any]:
        """A table of known keys, each of its type."""
        values = {}
        for key, value in data.get(name, {}).items():
            if key not in keys:
                raise bad(name, key, f"unknown key; [{name}] takes {', '.join(keys)}")
            values[key] = typed(name, key, value, keys[key])
        return values

    run = known("run", RUN_KEYS)
    controller = run.get("controller", "model")
    if controller not in ("model", "firmware"):
        raise bad("run", "controller", f"\"model\" or \"firmware\", got {controller!r}")
    folder = folder or Path(path).resolve().parent
    firmware = folder / run["firmware"] if "firmware" in run else None
    if controller == "firmware":
        if firmware is None or not firmware.is_file():
            raise bad("run", "firmware", f"the ELF (built by make firmware) is needed with "
                      f"controller = \"firmware\"; {firmware or 'none given'} is not a file")
    elif firmware is not None:
        raise bad("run", "firmware", "given with controller = \"model\"")
    start = run.get("start")
    if start is not None:
        limits = load_model().limits
        if len(start) != 4 or not all(isinstance(v, int | float) and not isinstance(v, bool)
                                      for v in start) or not all(
                lo <= v <= hi for v, lo, hi in zip(start, limits.lower, limits.upper,
                                                   strict=True)):
            raise bad("run", "start", f"4 joint angles (rad) within the joint limits, got "
                      f"{start!r}")
        start = tuple(float(v) for v in start)
    pieces, max_time = run.get("pieces", 10), run.get("max_time", 3600.0)
    if pieces < 1 or not 0 < max_time <= 7 * 24 * 3600:
        raise bad("run", "pieces" if pieces < 1 else "max_time",
                  "pieces >= 1 and 0 < max_time <= a week")
    line = known("line", LINE_KEYS)
    try:
        stream = StreamSettings(count=pieces, seed=run.get("seed", 0), **line)
    except ValueError as exc:
        raise bad("line", next(iter(line), ""), str(exc)) from None
    cell = _cell(data.get("cell", {}), bad, typed)
    operator = dict(data.get("operator", {}))
    after = typed("operator", "after", operator.pop("after", 5.0), float)
    if not 0.0 <= after <= 3600.0:
        raise bad("operator", "after", "in [0, 3600] s")
    for code, answer in operator.items():
        if code not in DEFAULT_ANSWERS:
            raise bad("operator", code, f"not a prompt; the prompts are "
                      f"{', '.join(DEFAULT_ANSWERS)}")
        typed("operator", code, answer, str)
    faults = []
    for entry in data.get("fault", []):
        entry = dict(entry)
        at = typed("fault", "at", entry.pop("at", None), float)
        if "cmd" not in entry or not 0.0 <= at <= max_time:
            raise bad("fault", "at", "each [[fault]] needs at (s, within max_time) and cmd")
        faults.append(Fault(at, entry))
    health_keys = {f.name: type(getattr(HealthSettings(), f.name))
                   for f in dataclasses.fields(HealthSettings)}
    health_values = known("health", health_keys)
    try:
        health = HealthSettings(**health_values)
    except ValueError as exc:
        raise bad("health", next(iter(health_values), ""), str(exc)) from None
    return Scenario(run.get("seed", 0), firmware, start, pieces, max_time, stream, cell, after,
                    operator, tuple(sorted(faults, key=lambda f: f.at)), health)


def _cell(table: dict[str, Any], bad: Callable[[str, str, str], InvalidInput],
          typed: Callable[[str, str, Any, type], Any]) -> CellSettings:
    fields = {f.name: f for f in dataclasses.fields(CellSettings)}
    values = {}
    for key, value in table.items():
        if key not in fields:
            raise bad("cell", key, "unknown key; see twin/cell/settings.py")
        default = getattr(CellSettings(), key)
        kind = type(default) if default is not None else float
        values[key] = typed("cell", key, value, kind)
    try:
        settings = CellSettings(**values)
        load_model().scaled(settings.speed)  # (the cell refuses a speed the arm cannot take)
    except (ValueError, ArmtwinError) as exc:
        raise bad("cell", next(iter(values), ""), str(exc)) from None
    return settings


def _line(text: str, table: str, key: str) -> int:
    """The line (1-based) of `key` in `[table]` (of the table itself for no key), or 0."""
    inside = False
    for number, line in enumerate(text.splitlines(), 1):
        header = re.match(r"\s*\[\[?\s*([\w.-]+)\s*\]\]?", line)
        if header:
            inside = header.group(1) == table
            if inside and not key:
                return number
        elif inside and re.match(rf"\s*{re.escape(key)}\s*=", line):
            return number
    return 0


class _Operator:
    """Answers the cell's prompts as the scenario says, `after` s after each appears."""

    def __init__(self, scenario: Scenario, rig: Lockstep, cell: Cell) -> None:
        self.scenario, self.rig, self.cell = scenario, rig, cell
        self.answers: Counter[str] = Counter()
        self._seen: tuple[str, int | None, float] | None = None  # prompt, piece, since

    def tend(self) -> None:
        prompt = self.cell.status().prompt
        now = self.rig.clock.now()
        if prompt is None:
            self._seen = None
            return
        if self._seen is None or self._seen[:2] != (prompt.code, prompt.piece_id):
            self._seen = (prompt.code, prompt.piece_id, now)
        if now - self._seen[2] < self.scenario.after:
            return
        answer = self.scenario.answers.get(prompt.code, DEFAULT_ANSWERS[prompt.code])
        if answer not in prompt.actions:
            raise Conflict(f"[operator] {prompt.code} = {answer!r}: the prompt offers "
                           f"{', '.join(prompt.actions)}", state="operator")
        emulator, loop, clock = self.rig.emulator, self.rig.loop, self.rig.clock
        if prompt.code == "PART_DROPPED" and prompt.piece_id is not None:
            emulator.command(cmd="remove_piece", id=prompt.piece_id)  # picked off the floor
        snapshot = loop.snapshot()
        if snapshot is not None and snapshot.lifecycle in (Lifecycle.FAULT, Lifecycle.ESTOP):
            for attempt in range(3):  # acknowledge and reset; an arm still settling: again
                clock.result(loop.acknowledge(None), 5)
                try:
                    clock.result(loop.reset(), 10)
                    break
                except Conflict:
                    if attempt == 2:
                        raise
                    clock.sleep(1.0)
            loop.wait_for(lambda s: s.lifecycle not in (Lifecycle.FAULT, Lifecycle.ESTOP), 5)
        self.answers[prompt.code] += 1
        self.cell.resolve(answer)
        self._seen = None


def run(path: Path, out: Path, progress: Callable[[str], None] | None = None,
        overrides: dict[str, Any] | None = None, folder: Path | None = None) -> dict[str, Any]:
    """Run the scenario in `path` (with `overrides` and `folder`, as `load`), writing its
    record, report.json and report.html into `out`; the report. `progress` gets a line as
    each piece is done."""
    scenario = load(path, overrides, folder)
    out.mkdir(parents=True, exist_ok=True)
    for name in ("twin.db", "cell.db", "report.json", "report.html"):
        for stale in out.glob(name + "*"):
            stale.unlink()
    clock = VirtualClock()
    recorder = Recorder(out / "twin.db", clock=clock)
    ledger = Ledger(out / "cell.db", clock)
    started = REAL.now()
    verdict = "done"
    try:
        with Lockstep(load_model(), EmulatorSettings(stream=scenario.stream,
                                                     seed=scenario.seed, start=scenario.start),
                      recorder=recorder, clock=clock, firmware=scenario.firmware) as rig:
            def empty_racks() -> None:  # the operator's hands, in the emulated cell
                for rack in rig.layout.racks:
                    rig.emulator.command(cmd="empty_rack", rack=rack.name)

            cell = Cell(rig.loop, ledger, scenario.cell, on_racks_emptied=empty_racks)
            monitor = HealthMonitor(rig.loop, recorder, rig.layout, scenario.health)
            phases: list[tuple[float, str]] = []  # (wall s, the phase entered)
            cell.on_change(lambda s: phases.append((s.time, s.phase.value))
                           if not phases or phases[-1][1] != s.phase.value else None)
            operator = _Operator(scenario, rig, cell)
            faults = list(scenario.faults)
            # the run's time counts from the cell's start (t0 s, wall0 epoch s) ...
            done, t0, wall0 = 0, 0.0, clock.wall()
            homing: float | None = None  # ... after the arm is homed (s of the cell's time)
            try:
                clock.result(rig.loop.enable(), 5)  # as the operator after power-up: the
                clock.result(rig.loop.home(), 40)   # cell runs in auto on a homed arm only
                homing = t0 = round(clock.now(), 6)
                wall0 = clock.wall()
                cell.start()
                while True:
                    counts = cell.status().metrics.counts
                    now_done = counts["placed"] + counts["scrapped"] + counts["failed"]
                    if now_done > done and progress is not None:
                        progress(f"{now_done}/{scenario.pieces} pieces at "
                                 f"{clock.now() - t0:.1f} s")
                    done = now_done
                    if done >= scenario.pieces:
                        break
                    if clock.now() - t0 >= scenario.max_time:
                        verdict = f"not done in {scenario.max_time:g} s: {done} pieces"
                        break
                    if cell.status().run_state == RunState.STOPPED:
                        verdict = f"the cell stopped: {cell.status().message}"
                        break
                    while faults and t0 + faults[0].at <= clock.now():
                        fault = faults.pop(0)
                        answer = rig.emulator.command(**fault.command)
                        if not answer.get("ok"):
                            raise InvalidInput(f"the [[fault]] at {fault.at:g} s: "
                                               f"{answer.get('error')}")
                    operator.tend()
                    clock.sleep(0.05)
            except ArmtwinError as exc:
                verdict = f"stopped: {exc}"
            took, simulated = clock.now() - t0, clock.now()  # (the latter with the homing)
            visits = [*phases, (clock.wall(), "end")]  # (the cell's closing is not the run's)
            cell.close()
        real = REAL.now() - started
        report = _report(scenario, path, verdict, took, (simulated, real), ledger, recorder,
                         operator.answers, overrides)
        report["homing_s"] = homing
        report["health"] = [health_json(h) for h in monitor.health()]
        report["phases"] = _phases(visits, report["pieces_done"])
        report["timeline"] = _timeline(report, recorder, wall0)
    finally:
        recorder.close()
        ledger.close()
    (out / "report.json").write_text(json.dumps(report, indent=1) + "\n")
    (out / "report.html").write_text(page(report))
    return report


def _phases(entries: list[tuple[float, str]], pieces: int) -> dict[str, dict[str, float]]:
    """Per phase of the cycle (entry to the next phase's entry, or the run's end, s): each
    visit's p50, p90 and max, and the time spent in it per piece done."""
    spent: dict[str, list[float]] = {}
    for (t0, phase), (t1, _) in itertools.pairwise(entries):
        if phase != "idle":
            spent.setdefault(phase, []).append(t1 - t0)
    return {phase: {k: round(v, 6) for k, v in (
                ("p50", statistics.median(times)), ("p90", sorted(times)[int(0.9 * len(times))]),
                ("max", max(times)), ("per_piece", sum(times) / max(pieces, 1)))}
            for phase, times in spent.items()}


def _timeline(report: dict[str, Any], recorder: Recorder, wall0: float) -> dict[str, Any]:
    """When each piece was done and each fault raised, s of the run's time."""
    done = sorted(p["finished"] - wall0 for p in report["pieces"]
                  if p["finished"] is not None and p["status"] != "in_cell")
    faults = [{"t": f["t"] - wall0, "code": f["code"]}
              for f in reversed(recorder.latest("faults", 100_000)) if f["action"] == "raised"]
    return {"done_s": [round(t, 6) for t in done],
            "faults": [f | {"t": round(f["t"], 6)} for f in faults]}


def _quantile(ordered: list[float], q: float) -> float | None:
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))] if ordered else None


def _report(scenario: Scenario, path: Path, verdict: str, took: float,
            pace: tuple[float, float],
            ledger: Ledger, recorder: Recorder, answers: Counter[str],
            overrides: dict[str, Any] | None) -> dict[str, Any]:
    pieces = ledger.history(limit=100_000)
    cycles = sorted(p.cycle_time for p in pieces if p.cycle_time)
    recorder.flush()
    faults = Counter(f["code"] for f in recorder.latest("faults", 100_000)
                     if f["action"] == "raised")
    worst = max((max(m["plan"]["worst_error"])
                 for m in recorder.latest("motions", 100_000)), default=None)
    counts = ledger.counts()
    done = sum(counts.get(k, 0) for k in ("placed", "scrapped", "failed"))

    return {
        "scenario": str(path), "settings": dict(sorted((overrides or {}).items())),
        "verdict": verdict, "pieces_done": done,
        "time_s": round(took, 6), "picks_per_minute": 60.0 * done / took if took else None,
        "cycle_s": {"p50": statistics.median(cycles) if cycles else None,
                    "p90": _quantile(cycles, 0.9), "max": cycles[-1] if cycles else None},
        "counts": counts, "retries": sum(p.retries for p in pieces),
        "rejected": sum(p.destination == "reject chute" for p in pieces),
        "answers": dict(sorted(answers.items())), "faults": dict(sorted(faults.items())),
        "worst_tracking_error_rad": worst,
        "pieces": [{**dataclasses.asdict(p), "flag_list": list(p.flag_list)}  # (as JSON)
                   for p in sorted(pieces, key=lambda p: p.record)],
        # how much faster than real time: the cell's time (its homing too) over the machine's
        "real_s": round(pace[1], 3), "x_real_time": round(pace[0] / pace[1], 2)
        if pace[1] else None}

