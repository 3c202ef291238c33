"""Scenario runs on a real `armtwin serve`: a file of its scenarios folder run on the
server's worker gives the report `twin.scenario.run` gives for the same file (made here, in
this process, at the same time); a bad file is refused naming its key and line and queues
nothing; runs are cancelled; a run's cell settings are applied to the live cell by the
lease's holder, with the cell stopped, and recorded. The runner keeps its runs across a
restart (tested on the runner itself)."""

from __future__ import annotations

import json
import os
import re
import threading
import time
from pathlib import Path

import pytest

from server.scenarios import ScenarioRunner
from twin import scenario

from .served import processes, serve_for_tests, server_pid, wait_for
from .test_server import ADMIN, client, problem

#: one piece on the Python model, the cell slower than its default (0.96)
ONE = """[run]
seed = 5
pieces = 1
max_time = 120.0

[line]
holed = 0.0

[cell]
speed = 0.8
settle = 0.04
"""
#: what differs between two reports of the same file: how fast the machine ran it, and where
VARYING = ("real_s", "x_real_time", "scenario")


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    folder = tmp_path_factory.mktemp("scenario-files")
    (folder / "one.toml").write_text(ONE)
    (folder / "two.toml").write_text(ONE.replace("pieces = 1", "pieces = 2"))
    for served in serve_for_tests(tmp_path_factory.mktemp("scenario-server"), ADMIN,
                                  "--pieces", "3", "--scenarios-dir", str(folder)):
        yield served, folder


def tokens(base: str) -> dict[str, str]:
    with client(base) as admin:
        return {role: admin.post("/tokens", json={"name": f"{role}-s{time.monotonic_ns()}",
                                                  "role": role}).json()["token"]
                for role in ("viewer", "operator")}


def faster(page: str) -> str:
    """A report page without its one varying row (how much faster than real time)."""
    return re.sub(r"<tr><th>faster than real time</th><td>[^<]*</td></tr>", "", page)


def same(report: dict, reference: dict) -> None:
    for key in set(report) | set(reference):
        if key not in VARYING:
            assert report[key] == reference[key], key


@pytest.mark.background  # (the worker's run at SCHED_IDLE waits while the machine is busy)
@pytest.mark.timeout(400)
def test_a_run_on_the_worker_reports_what_the_command_reports_for_the_file(server,
                                                                           tmp_path):
    (base, _, _), folder = server
    made = tokens(base)
    with client(base, made["operator"]) as api, client(base, made["viewer"]) as viewer:
        offered = viewer.get("/scenarios").json()
        assert [f["name"] for f in offered] == ["one.toml", "two.toml"]
        assert offered[0]["text"] == ONE
        problem(viewer.post("/scenarios/runs", json={"scenario": "one.toml"}), 403,
                "forbidden")
        queued = api.post("/scenarios/runs", json={"scenario": "one.toml"})
        assert queued.status_code == 202, queued.text
        run = queued.json()
        assert (run["state"], run["scenario"], run["edited"], run["pieces"]) == \
            ("queued", "one.toml", False, 1)
        assert run["cell"]["speed"] == 0.8 and run["cell"]["settle"] == 0.04
        problem(viewer.get(f"/scenarios/runs/{run['id']}/report"), 409, "conflict")
        # the reference: the same file run here, while the server's worker runs it
        reference: dict = {}
        here = threading.Thread(target=lambda: reference.update(
            scenario.run(folder / "one.toml", tmp_path / "here")))
        here.start()
        ended = wait_for(viewer, f"/scenarios/runs/{run['id']}",
                         lambda r: r["state"] not in ("queued", "running"), 300, period=0.5)
        here.join(300)
        assert ended["state"] == "done", ended
        assert ended["done"] == 1 and ended["summary"]["verdict"] == "done"
        assert ended["started"] >= run["submitted"] and ended["ended"] > ended["started"]
        report = viewer.get(f"/scenarios/runs/{run['id']}/report").json()
        same(report, reference)
        assert report["phases"]["grip"]["p50"] > 0 and report["timeline"]["done_s"]
        for key in ("picks_per_minute", "cycle_s", "counts", "faults"):
            assert ended["summary"][key] == reference[key]
        page = viewer.get(f"/scenarios/runs/{run['id']}/report.html")
        assert page.headers["content-type"].startswith("text/html")
        assert "attachment" in page.headers["content-disposition"]
        assert page.text.count("<svg") == 2 and "Scenario one.toml: done" in page.text
        assert faster(page.text) == faster((tmp_path / "here" / "report.html").read_text())
        assert viewer.get("/scenarios/runs").json()[0]["id"] == run["id"]
        events = viewer.get("/events", params={"limit": 50}).json()
        assert any(f"scenario run {run['id']} of one.toml queued" in e["message"] and
                   e["source"].startswith("operator-s") for e in events)


def test_a_file_that_cannot_run_is_refused_naming_its_line_and_queues_nothing(server):
    (base, _, _), _ = server
    made = tokens(base)
    with client(base, made["operator"]) as api:
        before = api.get("/scenarios/runs").json()
        edited = ONE.replace("settle = 0.04", "settle = 0.04\nsetle = 0.1")
        body = problem(api.post("/scenarios/runs", json={"scenario": "one.toml",
                                                         "text": edited}), 422,
                       "invalid-input")
        assert body["detail"].startswith("one.toml:12: [cell] setle: unknown key"), body
        body = problem(api.post("/scenarios/runs", json={
            "scenario": "one.toml", "text": ONE.replace("speed = 0.8", "speed = 3.0")}), 422,
            "invalid-input")
        assert "one.toml:10: [cell] speed" in body["detail"], body
        problem(api.post("/scenarios/runs", json={"scenario": "none.toml"}), 422,
                "invalid-input")
        problem(api.post("/scenarios/runs", json={"scenario": "../etc/passwd"}), 422,
                "validation")
        problem(api.post("/scenarios/runs", json={"scenario": "one.toml",
                                                  "text": "[run\n"}), 422, "invalid-input")
        assert api.get("/scenarios/runs").json() == before
        assert api.get("/scenarios/runs/999999").status_code == 404


@pytest.mark.timeout(300)
@pytest.mark.background  # (the worker's run at SCHED_IDLE waits while the machine is busy)
def test_runs_are_cancelled_and_a_runs_settings_are_applied_to_the_stopped_cell(server):
    (base, port, _), _ = server
    made = tokens(base)
    with client(base, made["operator"]) as api, client(base, made["viewer"]) as viewer:
        first = api.post("/scenarios/runs", json={"scenario": "two.toml"}).json()
        second = api.post("/scenarios/runs", json={
            "scenario": "one.toml", "text": ONE.replace("speed = 0.8", "speed = 0.7")}).json()
        assert second["edited"] and second["cell"]["speed"] == 0.7
        wait_for(viewer, f"/scenarios/runs/{first['id']}", lambda r: r["state"] == "running",
                 60, period=0.2)
        assert viewer.get(f"/scenarios/runs/{second['id']}").json()["state"] == "queued"
        # the run's process, and every thread of it, at the lowest CPU priority
        worker = [pid for pid, (parent, argv) in processes().items()
                  if b"server.scenario_worker" in argv and parent == server_pid(port)]
        assert len(worker) == 1, worker
        deadline = time.monotonic() + 60
        while len(threads := [int(t.name) for t in Path(f"/proc/{worker[0]}/task").iterdir()
                              ]) < 4:  # (the lockstep's emulator, loop and cell among them)
            assert time.monotonic() < deadline, threads
            time.sleep(0.2)
        assert {os.sched_getscheduler(t) for t in threads} == {os.SCHED_IDLE}
        assert api.delete(f"/scenarios/runs/{first['id']}").status_code == 200
        stopped = wait_for(viewer, f"/scenarios/runs/{first['id']}",
                           lambda r: r["state"] != "running", 30, period=0.2)
        assert stopped["state"] == "cancelled", stopped
        assert worker[0] not in processes()  # (ended, and reaped)
        problem(api.delete(f"/scenarios/runs/{first['id']}"), 409, "conflict")
        done = wait_for(viewer, f"/scenarios/runs/{second['id']}",
                        lambda r: r["state"] not in ("queued", "running"), 300, period=0.5)
        assert done["state"] == "done", done
        # applying its settings: the operator with the lease, the cell stopped
        live = viewer.get("/cell/settings").json()
        assert live["speed"] == 0.96 and live["settle"] == 0.05
        problem(api.post(f"/scenarios/runs/{second['id']}/apply"), 409, "conflict")  # no lease
        problem(viewer.post(f"/scenarios/runs/{second['id']}/apply"), 403, "forbidden")
        lease = api.post("/lease").json()["id"]
        problem(api.post(f"/scenarios/runs/{first['id']}/apply", headers={"X-Lease": lease}),
                409, "conflict")  # (cancelled: it has no report)
        assert viewer.get("/cell/settings").json() == live
        applied = api.post(f"/scenarios/runs/{second['id']}/apply", headers={"X-Lease": lease})
        assert applied.status_code == 200, applied.text
        assert applied.json() == viewer.get("/cell/settings").json()
        assert (applied.json()["speed"], applied.json()["settle"]) == (0.7, 0.04)
        assert {k: v for k, v in applied.json().items() if k not in ("speed", "settle")} == \
            {k: v for k, v in live.items() if k not in ("speed", "settle")}
        events = viewer.get("/events", params={"limit": 50}).json()
        said = [e for e in events if f"scenario run {second['id']} applied" in e["message"]]
        assert said and said[0]["message"].endswith("speed 0.96 -> 0.7, settle 0.05 -> 0.04")
        assert said[0]["source"] == next(e["source"] for e in events
                                         if "queued" in e["message"])
        api.delete(f"/lease/{lease}")


def test_the_runs_outlive_the_runner_and_one_cut_short_says_so(tmp_path):
    """The runner itself: a record of a run that was running when the server stopped is
    `interrupted` at the next start; ended ones come back as they were; a record that is not
    one is skipped."""
    source, kept = tmp_path / "files", tmp_path / "runs"
    source.mkdir()
    (source / "one.toml").write_text(ONE)
    runner = ScenarioRunner(source, kept)
    try:
        queued = runner.submit("one.toml", None, "alice")
        runner.cancel(queued.id)
    finally:
        runner.close()
    record = json.loads((kept / "1" / "run.json").read_text())
    assert record["state"] == "cancelled"
    (kept / "2").mkdir()
    (kept / "2" / "run.json").write_text(json.dumps(record | {"id": 2, "state": "running"}))
    (kept / "3").mkdir()
    (kept / "3" / "run.json").write_text("{not json")
    again = ScenarioRunner(source, kept)
    try:
        assert [(r.id, r.state) for r in again.runs()] == [(2, "interrupted"), (1, "cancelled")]
        assert json.loads((kept / "2" / "run.json").read_text())["state"] == "interrupted"
        assert again.submit("one.toml", None, "bob").id == 3  # (after the last run kept)
    finally:
        again.close()
