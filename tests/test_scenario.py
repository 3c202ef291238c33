"""Production scenarios in virtual time (twin/scenario.py) through `armtwin scenario run`, as
a user runs them: the report against the record it was made from, the same file twice,
faults on a schedule, the examples in scenarios/, and files that are refused before anything
runs."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import pytest

from twin.cell.ledger import Ledger
from twin.errors import InvalidInput
from twin.record.store import Recorder
from twin.scenario import DEFAULT_ANSWERS, load

pytestmark = pytest.mark.lockstep  # virtual time only: make test runs two at a time

ROOT = Path(__file__).resolve().parents[1]


def scenario(folder: Path, text: str, name: str = "s.toml") -> Path:
    path = folder / name
    path.write_text(text)
    return path


def armtwin_scenario(path: Path, out: Path) -> tuple[int, dict, str]:
    """`armtwin scenario run` in its own process: exit status, stdout's summary, stderr."""
    done = subprocess.run([sys.executable, "-m", "twin.cli", "scenario", "run", str(path),
                           "--out", str(out)], capture_output=True, text=True, timeout=600,
                          cwd=ROOT)
    summary = json.loads(done.stdout) if done.stdout.strip() else {}
    return done.returncode, summary, done.stderr


THREE = """
[run]
seed = 3
pieces = 3
max_time = 300
[line]
holed = 0.0
[operator]
after = 2.0
"""


def test_a_scenario_s_report_is_its_record_and_the_same_file_gives_the_same_report(tmp_path):
    path = scenario(tmp_path, THREE)
    status, summary, log = armtwin_scenario(path, tmp_path / "a")
    assert status == 0, log
    assert summary["verdict"] == "done" and summary["pieces_done"] == 3
    assert "3/3 pieces at" in log  # the progress, a line per piece
    report = json.loads((tmp_path / "a" / "report.json").read_text())
    book = Ledger(tmp_path / "a" / "cell.db")
    try:
        pieces = sorted(book.history(limit=100), key=lambda p: p.record)
        assert report["counts"] == book.counts()
    finally:
        book.close()
    assert [p["id"] for p in report["pieces"]] == [p.id for p in pieces]
    assert [p["status"] for p in report["pieces"]] == [p.status for p in pieces]
    assert report["picks_per_minute"] == pytest.approx(60 * 3 / report["time_s"])
    cycles = sorted(p.cycle_time for p in pieces)
    assert report["cycle_s"]["p50"] == cycles[1] and report["cycle_s"]["max"] == cycles[2]
    assert report["faults"] == {} and 0 < report["worst_tracking_error_rad"] < 0.05
    # when each piece was done, from the cell's start: the run ends a turn after the last
    done = report["timeline"]["done_s"]
    assert len(done) == 3 and done == sorted(done) and 0 <= report["time_s"] - done[-1] < 0.1
    # the cycle's phases, each visit entry to entry (the last to the run's end): together the
    # whole run, no gap, no overlap; the grip waits its settle
    phases = report["phases"]
    assert list(phases)[:3] == ["wait_part", "approach", "descend"]
    assert 3 * sum(p["per_piece"] for p in phases.values()) == pytest.approx(
        report["time_s"], abs=0.06)
    assert all(p["p50"] <= p["p90"] <= p["max"] for p in phases.values())
    assert phases["grip"]["p50"] >= 0.05 and phases["transfer"]["p50"] > 0.5
    page = (tmp_path / "a" / "report.html").read_text()
    assert page.count("<svg") == 2 and page.count("<tr><td>") == 3  # (no fault: no timeline)
    recorder = Recorder(tmp_path / "a" / "twin.db")  # the live twin's record, dated virtually
    try:
        telemetry = recorder.latest("telemetry", 100_000)
        assert len(telemetry) > 5 * report["time_s"]  # 10 Hz, over the run
        span = max(r["t"] for r in telemetry) - min(r["t"] for r in telemetry)
        # over the run and its homing before it
        assert span == pytest.approx(report["homing_s"] + report["time_s"], abs=1.0)
        assert 5.0 < report["homing_s"] < 15.0
    finally:
        recorder.close()
    status, _, log = armtwin_scenario(path, tmp_path / "b")
    assert status == 0, log
    again = json.loads((tmp_path / "b" / "report.json").read_text())
    for changes in ("real_s", "x_real_time"):
        report.pop(changes), again.pop(changes)
    assert again == report  # every piece's every time, to the microsecond


def test_a_leak_on_a_schedule_fails_the_picks_it_spans_and_the_operator_scraps_them(tmp_path):
    path = scenario(tmp_path, """
[run]
seed = 4
pieces = 3
max_time = 600
[line]
holed = 0.0
[operator]
after = 1.0
PICK_FAILED = "scrap"
[[fault]]
at = 0.0
cmd = "faults"
leak = true
[[fault]]
at = 25.0
cmd = "faults"
leak = false
""")
    status, _, log = armtwin_scenario(path, tmp_path / "out")
    assert status == 0, log
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["answers"] == {"PICK_FAILED": 1} == report["faults"]
    first, *rest = sorted(report["pieces"], key=lambda p: p["record"])
    # the first piece never sealed in its five tries (the search's four beside it) and went
    # into the reject chute; once the cup was mended, the pieces after it went where their
    # marking says, at the first try
    assert (first["attempts"], first["destination"]) == (5, "reject chute")
    assert report["rejected"] == 1 and rest[-1]["attempts"] == 1
    assert report["pieces_done"] == 3 and report["counts"]["in_cell"] == 0


def test_a_scenario_that_cannot_finish_ends_with_its_verdict(tmp_path):
    path = scenario(tmp_path, "[run]\npieces = 5\nmax_time = 4.0\n")
    status, summary, log = armtwin_scenario(path, tmp_path / "out")
    assert status == 1, log
    assert summary["verdict"].startswith("not done in 4 s") and summary["pieces_done"] == 0
    assert summary["time_s"] == pytest.approx(4.0, abs=0.1)


def test_the_example_scenarios_load():
    examples = sorted((ROOT / "scenarios").glob("*.toml"))
    assert examples
    for path in examples:
        loaded = load(path)
        assert loaded.pieces >= 1
        if path.name == "shift.toml":  # the reference example shows faults on a schedule
            assert loaded.faults


@pytest.mark.parametrize(("text", "says"), [
    ("[run]\npeices = 3\n", ":2: [run] peices: unknown key"),
    ("[run]\nseed = 1\n\n[cell]\nspeed = \"fast\"\n", ":5: [cell] speed: must be float"),
    ("[cell]\nspeed = 1.5\n", ":2: [cell] speed:"),
    ("[line]\nscrap = 1.5\n", ":2: [line] scrap: count >= 0 and fractions in [0, 1]"),
    ("[lines]\nscrap = 0.1\n", ":1: unknown table [lines]"),
    ("[run]\ncontroller = \"firmware\"\nfirmware = \"missing.elf\"\n", ":3: [run] firmware:"),
    ("[run]\nfirmware = \"x.elf\"\n", "given with controller = \"model\""),
    ("[operator]\nPICK_FAILD = \"scrap\"\n", ":2: [operator] PICK_FAILD: not a prompt"),
    ("[[fault]]\nat = 5.0\n", "each [[fault]] needs at"),
    ("[run]\npieces = 0\n", ":2: [run] pieces: pieces >= 1"),
    ("[run\n", "not TOML"),
])
def test_a_bad_scenario_is_refused_before_anything_runs(tmp_path, text, says):
    path = scenario(tmp_path, text)
    with pytest.raises(InvalidInput) as refused:
        load(path)
    assert says in str(refused.value) and str(path) in str(refused.value)
    status, _, log = armtwin_scenario(path, tmp_path / "out")
    assert status == 2 and says in log
    assert not (tmp_path / "out").exists()  # nothing ran, nothing was written


def test_a_sweep_runs_every_combination_and_names_the_best(tmp_path):
    path = scenario(tmp_path, "[run]\nseed = 3\npieces = 2\nmax_time = 300\n[line]\nholed = 0.0\n")
    out = tmp_path / "sweep"
    done = subprocess.run([sys.executable, "-m", "twin.cli", "scenario", "sweep", str(path),
                           "--set", "cell.speed=0.5,0.96", "--set", "cell.blend=true",
                           "--out", str(out)], capture_output=True, text=True, timeout=900,
                          cwd=ROOT)
    assert done.returncode == 0, done.stderr
    summary = json.loads((out / "sweep.json").read_text())
    runs = summary["runs"]
    assert [r["settings"] for r in runs] == [{"cell.speed": 0.5, "cell.blend": True},
                                             {"cell.speed": 0.96, "cell.blend": True}]
    for row in runs:  # each row is its run's own report
        report = json.loads((out / f"run-{row['run']}" / "report.json").read_text())
        assert report["settings"] == row["settings"]
        assert report["picks_per_minute"] == row["picks_per_minute"]
        assert report["verdict"] == "done" and report["pieces_done"] == 2
    slow, fast = runs
    assert fast["picks_per_minute"] > 1.4 * slow["picks_per_minute"]  # nearly twice the speed
    assert summary["best"] == 2 and "| 2 (best) | True | 0.96 | done |" in done.stdout


def test_a_sweep_with_a_bad_value_is_refused_before_anything_runs(tmp_path):
    path = scenario(tmp_path, "[run]\npieces = 2\n")
    out = tmp_path / "sweep"
    done = subprocess.run([sys.executable, "-m", "twin.cli", "scenario", "sweep", str(path),
                           "--set", "cell.speed=0.5,2.0", "--out", str(out)],
                          capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert done.returncode == 2 and "--set cell.speed:" in done.stderr
    assert not out.exists()


def test_every_default_answer_is_one_its_prompt_offers():
    """The operator's default answers against the prompts as the cell asks them (each
    `ask(code, ..., actions, ...)` call in twin/cell/, read from the source): a default the
    prompt does not offer stopped a run on its first drop ("retry" for PART_DROPPED)."""
    offered: dict[str, set[str]] = {}
    for path in (ROOT / "twin" / "cell").glob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and getattr(node.func, "attr", "") == "ask" and \
                    isinstance(node.args[0], ast.Constant):
                actions = node.args[3]
                assert isinstance(actions, ast.Tuple), ast.dump(actions)
                offered.setdefault(node.args[0].value, set()).update(
                    e.value for e in actions.elts)  # type: ignore[attr-defined]
    assert set(offered) == set(DEFAULT_ANSWERS)
    assert {code: answer for code, answer in DEFAULT_ANSWERS.items()
            if answer not in offered[code]} == {}
