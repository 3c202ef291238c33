"""The server's scenario runs (the dashboard's Scenarios panel, and gateways over REST): a
scenario file from the scenarios folder, or its text as edited, checked at once (a bad file
is refused, naming its key and line, and nothing runs), then run in virtual time by a
process of its own (server/scenario_worker.py, at the lowest CPU priority), one run at a
time, never on the live twin's loop.

Each run has a folder under <data_dir>/scenarios/<id>/: the scenario (the text it ran, named
as the file),
`run.json` (this record: who asked, when, its state and progress), and what `armtwin scenario
run` writes (twin.db, cell.db, report.json, report.html). The runs outlive the server: one
that was queued or running when it stopped is `interrupted` at the next start.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import threading
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from twin.cell.settings import CellSettings
from twin.clock import REAL
from twin.errors import Conflict, InvalidInput
from twin.scenario import load

#: runs waiting (queued) at most; more is a Conflict
MAX_QUEUED = 8
#: finished runs kept: the oldest folders are deleted beyond this
MAX_KEPT = 50
#: an edited scenario's text, at most (bytes)
MAX_TEXT = 64_000
#: the figures of report.json a run's record carries (the rest is its report)
SUMMARY = ("verdict", "pieces_done", "time_s", "picks_per_minute", "cycle_s", "counts",
           "retries", "rejected", "faults", "worst_tracking_error_rad", "x_real_time")
NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.-]{0,63}\.toml$")


@dataclass
class ScenarioFile:
    """A scenario file the server offers."""

    name: Annotated[str, "its file name in the scenarios folder"]
    text: Annotated[str, "its TOML"]


@dataclass
class ScenarioRun:
    """One run of a scenario on the server's worker."""

    id: Annotated[int, "the run's number, never reused"]
    scenario: Annotated[str, "the file it ran (edited: its text differs from the file's)"]
    edited: Annotated[bool, "the text was edited before the run"]
    by: Annotated[str, "who asked for it"]
    submitted: Annotated[float, "s since the epoch"]
    state: Annotated[str, "queued, running, done (its report is written), failed, "
                          "cancelled or interrupted (the server stopped)"]
    pieces: Annotated[int, "the pieces the run ends after"]
    done: Annotated[int, "pieces done so far"] = 0
    started: Annotated[float | None, "s since the epoch"] = None
    ended: Annotated[float | None, "s since the epoch"] = None
    message: Annotated[str, "why it failed, or what it is doing"] = ""
    cell: Annotated[dict[str, Any], "the cell's settings it ran with "
                                    "(twin/cell/settings.py)"] = field(default_factory=dict)
    summary: Annotated[dict[str, Any] | None, "its report's figures (report.json: verdict, "
                                              "picks_per_minute, cycle_s, counts, faults, "
                                              "...), once done"] = None


class ScenarioRunner:
    """Scenario runs, queued and run one at a time by a thread of the server's."""

    def __init__(self, source: Path, folder: Path) -> None:
        """source: the scenarios folder offered; folder: where the runs are kept."""
        self.source = source
        self.folder = folder
        folder.mkdir(parents=True, exist_ok=True)
        self._lock = threading.Condition()
        self._runs: dict[int, ScenarioRun] = {}
        for record in sorted(folder.glob("*/run.json")):
            with contextlib.suppress(OSError, ValueError, TypeError):
                run = ScenarioRun(**json.loads(record.read_text()))
                if run.state in ("queued", "running"):
                    run.state, run.message = "interrupted", "the server stopped during it"
                    self._save(run)
                self._runs[run.id] = run
        self._queue: deque[int] = deque()
        self._process: subprocess.Popen[str] | None = None
        self._closing = False
        self._thread = threading.Thread(target=self._work, name="scenarios", daemon=True)
        self._thread.start()

    def files(self) -> list[ScenarioFile]:
        if not self.source.is_dir():
            return []
        return [ScenarioFile(p.name, p.read_text()) for p in sorted(self.source.glob("*.toml"))
                if NAME.match(p.name)]

    def runs(self) -> list[ScenarioRun]:
        """Every run kept, newest first."""
        with self._lock:
            return [dataclasses.replace(r) for r in sorted(self._runs.values(),
                                                           key=lambda r: -r.id)]

    def get(self, run_id: int) -> ScenarioRun:
        """A run; LookupError for one not kept (never made, or pruned)."""
        with self._lock:
            run = self._runs.get(run_id)
            if run is None:
                raise LookupError(f"no scenario run {run_id}")
            return dataclasses.replace(run)

    def report(self, run_id: int, name: str = "report.json") -> Path:
        """A finished run's report file (report.json or report.html)."""
        run = self.get(run_id)
        path = self.folder / str(run_id) / name
        if run.state != "done" or not path.is_file():
            raise Conflict(f"scenario run {run_id} is {run.state}: it has no report",
                           state=run.state)
        return path

    def settings(self, run_id: int) -> CellSettings:
        """The cell's settings a finished run ran with (its own copy of the file, checked
        again); Conflict before it is done."""
        self.report(run_id)
        run = self.get(run_id)
        return load(self.folder / str(run_id) / run.scenario, folder=self.source).cell

    def submit(self, name: str, text: str | None, by: str) -> ScenarioRun:
        """Queue a run of the file `name`, or of `text` in its place (edited); InvalidInput
        for a file that is not offered or a scenario that cannot run (its key and line)."""
        if not NAME.match(name) or not (self.source / name).is_file():
            raise InvalidInput(f"no scenario {name!r}; the scenarios are "
                               f"{', '.join(f.name for f in self.files()) or 'none'}")
        original = (self.source / name).read_text()
        text = original if text is None else text
        if len(text.encode()) > MAX_TEXT:
            raise InvalidInput(f"a scenario's text is at most {MAX_TEXT} bytes")
        with self._lock:
            if len(self._queue) >= MAX_QUEUED:
                raise Conflict(f"{MAX_QUEUED} runs are queued already: wait, or cancel one",
                               state="queued")
            run_id = max(self._runs, default=0) + 1
            folder = self.folder / str(run_id)
            shutil.rmtree(folder, ignore_errors=True)
            folder.mkdir(parents=True)
            path = folder / name  # (the report names the file it ran)
            path.write_text(text)
            try:
                scenario = load(path, folder=self.source)
            except InvalidInput as exc:
                shutil.rmtree(folder, ignore_errors=True)
                raise InvalidInput(str(exc).replace(str(path), name)) from None
            run = ScenarioRun(run_id, name, text != original, by, REAL.wall(), "queued",
                              scenario.pieces, cell=dataclasses.asdict(scenario.cell))
            self._runs[run_id] = run
            self._queue.append(run_id)
            self._save(run)
            self._prune()
            self._lock.notify_all()
            return dataclasses.replace(run)

    def cancel(self, run_id: int) -> ScenarioRun:
        """Cancel a queued run, or stop a running one; Conflict for one that ended."""
        with self._lock:
            run = self._runs.get(run_id)
            if run is None:
                raise LookupError(f"no scenario run {run_id}")
            if run.state == "queued":
                self._queue.remove(run_id)
                self._end(run, "cancelled", "cancelled before it ran")
            elif run.state == "running":
                run.message = "cancelling"
                if self._process is not None:
                    self._process.terminate()
            else:
                raise Conflict(f"scenario run {run_id} is {run.state}", state=run.state)
            return dataclasses.replace(run)

    def close(self) -> None:
        with self._lock:
            self._closing = True
            process = self._process
            self._lock.notify_all()
        if process is not None:
            process.terminate()
        self._thread.join(10)

    # -- the worker's side -----------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            with self._lock:
                while not self._queue and not self._closing:
                    self._lock.wait()
                if self._closing:
                    return
                run = self._runs[self._queue.popleft()]
                run.state, run.started, run.message = "running", REAL.wall(), "starting"
                self._save(run)
                folder = self.folder / str(run.id)
                process = self._process = subprocess.Popen(
                    [sys.executable, "-m", "server.scenario_worker", str(folder / run.scenario),
                     str(folder), str(self.source.resolve()), str(os.getpid())],
                    stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                    stdin=subprocess.DEVNULL)
            self._follow(run, process)

    def _follow(self, run: ScenarioRun, process: subprocess.Popen[str]) -> None:
        """Follow a run's worker to its end: progress, then the run's state and figures."""
        errors: list[str] = []
        drain = threading.Thread(target=lambda: errors.extend(process.stderr or ()),
                                 daemon=True)
        drain.start()
        for line in process.stdout or ():
            done = re.match(r"(\d+)/\d+$", line.strip())
            if done:
                with self._lock:
                    run.done, run.message = int(done.group(1)), "running"
        code = process.wait()
        drain.join(5)
        report = self.folder / str(run.id) / "report.json"
        with self._lock:
            self._process = None
            if code == 0 and report.is_file():
                data = json.loads(report.read_text())
                run.summary = {k: data[k] for k in SUMMARY}
                run.done = data["pieces_done"]
                self._end(run, "done", data["verdict"])
            elif self._closing:
                self._end(run, "interrupted", "the server stopped during it")
            elif run.message == "cancelling":
                self._end(run, "cancelled", "stopped while running")
            else:
                why = [e.strip() for e in errors if e.strip() and "pybullet build" not in e]
                self._end(run, "failed", why[-1] if why else f"the worker exited {code}")

    def _end(self, run: ScenarioRun, state: str, message: str) -> None:
        run.state, run.message, run.ended = state, message, REAL.wall()
        self._save(run)

    def _save(self, run: ScenarioRun) -> None:
        folder = self.folder / str(run.id)
        with contextlib.suppress(OSError):
            folder.mkdir(parents=True, exist_ok=True)
            (folder / "run.json.tmp").write_text(json.dumps(dataclasses.asdict(run)))
            (folder / "run.json.tmp").replace(folder / "run.json")

    def _prune(self) -> None:
        """Delete the oldest ended runs beyond MAX_KEPT (under the lock)."""
        ended = sorted(r.id for r in self._runs.values()
                       if r.state not in ("queued", "running"))
        for run_id in ended[:max(0, len(self._runs) - MAX_KEPT)]:
            del self._runs[run_id]
            shutil.rmtree(self.folder / str(run_id), ignore_errors=True)
