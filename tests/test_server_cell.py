"""The cell over HTTP against a real `armtwin serve` (emulator feeding three pieces): a MES
job, roles and the lease, the operating mode (the cell runs in auto only; manual motion is
refused in auto), the cell's telemetry topic, the pieces' record and the metrics."""

from __future__ import annotations

import json
import time
from datetime import datetime, timedelta

import pytest
from websockets.sync.client import connect

from .served import serve_for_tests, wait_for
from .test_server import ADMIN, client, problem
from .test_webhooks import SECRET, Receiver, verified


@pytest.fixture(scope="module")
def receiver():
    """The MES's webhook receiver (a real HTTP server on loopback)."""
    server = Receiver()
    yield server
    server.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory, receiver):
    with pytest.MonkeyPatch.context() as env:
        env.setenv("ARMTWIN_WEBHOOK_SECRET", SECRET)
        # one shift a day, its start 12 h from now: the test never crosses one
        shift = (datetime.now() - timedelta(hours=12)).strftime("%H:%M")
        yield from serve_for_tests(tmp_path_factory.mktemp("cell-server"), ADMIN, "--pieces",
                                   "3", "--holed", "0", "--webhooks", receiver.url,
                                   "--shifts", shift)


def wait_cell(api, predicate, timeout: float = 120.0) -> dict:
    return wait_for(api, "/cell", predicate, timeout, period=0.2)


@pytest.mark.timeout(400)
def test_the_cell_runs_a_mes_job_over_rest(server, receiver):
    base, port, _ = server
    with client(base) as admin:
        tokens = {role: admin.post("/tokens", json={"name": f"{role}-c", "role": role})
                  .json()["token"] for role in ("viewer", "operator")}
    with client(base, tokens["operator"]) as mes, client(base, tokens["viewer"]) as viewer:
        # a bad job is refused naming the field, and stores nothing
        body = problem(mes.post("/cell/jobs", json={"id": "J 1", "pieces": []}), 422,
                       "validation")
        assert {e["field"] for e in body["errors"]} == {"id", "pieces"}
        both = problem(mes.post("/cell/jobs", json={"id": "J2", "next": 2, "pieces": [
            {"id": 5, "kind": "blank"}]}), 422, "invalid-input")
        assert "either" in both["detail"]
        problem(mes.post("/cell/jobs", json={"id": "J3"}), 422, "invalid-input")
        assert mes.get("/cell/jobs").json() == []
        job = mes.post("/cell/jobs", json={"id": "MES-1", "pieces": [
            {"id": 1001, "kind": "scrap"}, {"id": 1002, "kind": "blank"},
            {"id": 1003, "kind": "blank"}]})
        assert job.status_code == 201 and job.json()["pieces"][0]["status"] == "pending"
        problem(mes.post("/cell/jobs", json={"id": "MES-1", "pieces": [
            {"id": 9, "kind": "blank"}]}), 409, "conflict")
        problem(viewer.post("/cell/jobs", json={"id": "V", "pieces": [
            {"id": 9, "kind": "blank"}]}), 403, "forbidden")
        assert viewer.get("/cell/jobs/nothing").status_code == 404
        problem(viewer.post("/cell/start"), 403, "forbidden")
        problem(mes.post("/cell/start"), 409, "conflict")  # no lease
        lease = mes.post("/lease").json()["id"]
        mes.headers["X-Lease"] = lease
        problem(mes.post("/cell/resolve", json={"action": "retry"}), 409, "conflict")
        problem(mes.post("/cell/resolve", json={"action": "dance"}), 422, "validation")
        # the mode selector: the cell runs in auto only; the lease's holder switches it
        current = viewer.get("/mode").json()
        assert (current["mode"], current["by"]) == ("manual", "")  # as the server started
        body = problem(mes.post("/cell/start"), 409, "conflict")
        assert body["state"] == "manual" and "switch to auto" in body["detail"]
        problem(viewer.put("/mode", json={"mode": "auto"}), 403, "forbidden")
        problem(mes.put("/mode", json={"mode": "automatic"}), 422, "validation")
        switched = mes.put("/mode", json={"mode": "auto"})
        assert switched.status_code == 200, switched.text
        assert (switched.json()["mode"], switched.json()["by"]) == ("auto", "operator-c")
        assert viewer.get("/mode").json() == switched.json()
        body = problem(mes.post("/cell/start"), 409, "conflict")
        assert body["state"] == "not homed", body  # after power-up: the arm is homed first
        assert mes.post("/motion/enable").json()["result"] == "enabled"
        problem(viewer.post("/motion/home"), 403, "forbidden")
        homing = mes.post("/motion/home")
        assert homing.status_code == 202 and homing.json()["result"] == "homing", homing.text
        homed = wait_for(mes, "/twin/state", lambda s: all(s["homed"])  # and parked again
                         and s["lifecycle"] == "enabled" and s["motion"] is not None
                         and s["motion"]["outcome"] == "succeeded", 40.0)
        # (LOOP_SLOW, a warning, is the machine's: a loaded CI host starves the loop now and
        # then, and the twin says so; it stops nothing. Homing itself raises nothing.)
        assert not [f for f in homed["faults"] if f["code"] != "LOOP_SLOW"], homed["faults"]
        mes.headers["X-Lease"] = mes.post("/lease").json()["id"]  # (renewed: homing is long)
        url = f"ws://127.0.0.1:{port}/api/v1/telemetry?token={tokens['viewer']}"
        with connect(url) as ws:
            ws.send(json.dumps({"subscribe": ["cell"], "rate_hz": 10}))
            assert json.loads(ws.recv(timeout=5))["topic"] == "hello"
            now = json.loads(ws.recv(timeout=5))  # where the cell is, at once
            assert now["topic"] == "cell" and now["data"]["run_state"] == "stopped"
            assert now["data"]["mode"] == "stopped"  # its old name, deprecated, kept in v1
            started_at = time.monotonic()
            started = mes.post("/cell/start")
            assert started.status_code == 200, started.text
            assert started.json()["run_state"] == started.json()["mode"] == "running"
            phases = set()
            deadline = time.monotonic() + 60
            while not {"descend", "grip", "transfer"} <= phases:
                try:
                    message = json.loads(ws.recv(timeout=10))
                except TimeoutError:  # say what the cell and the twin were doing
                    raise AssertionError(f"no cell change in 10 s after {phases}: cell "
                                         f"{mes.get('/cell').json()}, faults "
                                         f"{mes.get('/faults').json()}") from None
                assert message["topic"] == "cell"
                phases.add(message["data"]["phase"])
                assert time.monotonic() < deadline, phases
        # the sequencer owns the arm while it runs: no manual motion, no switch to manual
        mes.headers["X-Lease"] = mes.post("/lease").json()["id"]
        body = problem(mes.post("/suction", json={"on": True}), 409, "conflict")
        assert body["state"] == "auto" and "switch to manual" in body["detail"]
        body = problem(mes.put("/mode", json={"mode": "manual"}), 409, "conflict")
        assert "cell is running: stop it first" in body["detail"]
        done = wait_cell(mes, lambda s: s["metrics"]["counts"]["placed"]
                         + s["metrics"]["counts"]["scrapped"] == 3)
        assert done["metrics"]["picks_per_minute"] > 3
        # the job says "stop" at its end (the default): the cell takes no 4th piece
        ended = wait_cell(viewer, lambda s: s["run_state"] == "stopped", 30)
        assert "job MES-1 complete" in ended["message"] and ended["cycles"] == 3
        # the rate over the cell's running time: between the pieces' own cycle times and the
        # wall time from the start to now
        cycles = sum(p["cycle_time"] for p in viewer.get("/cell/parts").json())
        assert cycles <= ended["running_s"] <= time.monotonic() - started_at
        assert ended["picks_per_minute_running"] == pytest.approx(
            60 * 3 / ended["running_s"], rel=1e-9)
        # as a line machine: Idle again; the time it ran is the cell's running time (the
        # states it ran in, summed from the snapshots), its three pieces good
        line = viewer.get("/cell/line").json()
        assert (line["state"], line["state_current"], line["unit_mode"]) == (
            "Idle", 4, "Production")
        shift = line["shift"]
        ran = sum(shift["state_s"].get(s, 0.0) for s in ("Execute", "Suspended", "Holding",
                                                          "Held", "Stopping"))
        assert ran == pytest.approx(ended["running_s"], abs=0.5), shift["state_s"]
        execute = shift["state_s"]["Execute"]
        assert (shift["handled"], shift["good"], shift["failed"], shift["quality"]) == (
            3, 3, 0, 1.0)
        assert shift["availability"] == pytest.approx(execute / shift["planned_s"])
        assert shift["performance"] == pytest.approx(min(1.0, 5.0 * 3 / execute))
        assert shift["oee"] == pytest.approx(shift["availability"] * shift["performance"])
        stopped = viewer.post("/cell/stop")  # any role may stop the cell, stopped or not
        assert stopped.status_code == 200
        mes.headers["X-Lease"] = mes.post("/lease").json()["id"]
        back = mes.put("/mode", json={"mode": "manual"})
        assert back.status_code == 200 and back.json()["mode"] == "manual", back.text
        deadline = time.monotonic() + 5  # the recorder's writer commits on its own thread
        while True:  # (a loaded machine's: ci7 read the events before the switch was in)
            switches = [e["message"] for e in viewer.get("/events").json()
                        if e["kind"] == "mode"]
            if len(switches) >= 2 or time.monotonic() > deadline:
                break
            time.sleep(0.1)
        assert switches == ["auto -> manual", "manual -> auto"]  # recorded, newest first
        job = viewer.get("/cell/jobs/MES-1").json()
        assert job["at_end"] == "stop"
        assert job["complete"] and [p["sorted_as"] for p in job["pieces"]] == [
            "scrap", "blank", "blank"]
        scrap = job["pieces"][0]
        assert (scrap["destination_kind"], scrap["rack"][:6]) == ("rack", "scrap-")
        assert scrap["destination"] == f"{scrap['rack']}:{scrap['slot']}"  # deprecated, kept
        parts = viewer.get("/cell/parts", params={"status": "placed"}).json()
        assert sorted(p["id"] for p in parts) == [1002, 1003]
        assert {(p["destination_kind"], p["destination"]) for p in parts} == {
            ("output", "output")}
        assert scrap["record"] in {p["record"] for p in viewer.get("/cell/parts").json()}
        assert all(0.002 < p["thickness"] < 0.022 and p["peak_force"] >= 4.0 for p in parts)
        problem(viewer.get("/cell/parts", params={"status": "lost"}), 422, "validation")
        metrics = viewer.get("/metrics").text
        assert 'armtwin_cell_pieces{status="placed"} 2' in metrics
        assert "armtwin_cell_picks_per_minute" in metrics
        # the MES was told, signed, without polling: each piece, then the job once
        calls = receiver.wait(4)
        assert all(verified(headers, body) for _, headers, body in calls)
        told = [json.loads(body) for _, _, body in calls]
        assert [(t["event"], t["data"]["id"]) for t in told] == [
            ("piece.done", 1001), ("piece.done", 1002), ("piece.done", 1003),
            ("job.completed", "MES-1")]
        assert told[3]["data"]["complete"] and told[3]["data"]["completed"] is not None
        assert told[0]["data"]["destination_kind"] == "rack"
        assert 'armtwin_webhook_deliveries_total{outcome="delivered"} 4.0' in \
            viewer.get("/metrics").text


def test_the_cell_s_picks_are_the_cup_s_health_and_an_operator_says_its_maintenance(server):
    """After the MES job above (three pieces, each a grip that held): the cup's samples, read
    through the emulator's gauge, the pty and the twin; a maintenance said by an operator."""
    base, _, _ = server
    with client(base) as admin:
        tokens = {role: admin.post("/tokens", json={"name": f"{role}-h", "role": role})
                  .json()["token"] for role in ("viewer", "operator")}
    with client(base, tokens["operator"]) as fitter, client(base, tokens["viewer"]) as viewer:
        counts = viewer.get("/cell").json()["metrics"]["counts"]
        picks = counts["placed"] + counts["scrapped"]
        assets = {a["name"]: a for a in viewer.get("/health/assets").json()}
        assert set(assets) == {"cup", "vacuum_gauge", "vacuum_pump", "input_belt", "link", "j1",
                               "j2", "j3", "j4"}
        j1 = assets["j1"]  # each motion's following error; the yaw turned to and fro
        assert j1["unit"] == "moves" and j1["count"] > 10 and j1["counters"]["reversals"] >= 2
        assert j1["counters"]["travel_rad"] > 3.0 and j1["counters"]["hours_powered"] > 0.0
        following = {m["name"]: m for m in j1["metrics"]}
        assert 0.0 < following["following_rms"]["value"] <= following["following_peak"][
            "value"] < 0.05 and following["following_rms"]["limit"] is None
        zero = assets["vacuum_gauge"]["metrics"][0]  # read vented before each grip
        assert assets["vacuum_gauge"]["count"] >= 3 and zero["value"] < 0.3
        link = assets["link"]["counters"]
        assert 0.001 < link["hours"] < 1.0  # (the server's minutes so far)
        assert link["crc_errors_per_h"] == pytest.approx(link["crc_errors"] / link["hours"])
        assert assets["link"]["metrics"][0]["limit"] == 60.0  # urdf/cell.toml's [link]
        pump = assets["vacuum_pump"]  # a sample a grip: its hours running since its service
        assert pump["unit"] == "grips" and pump["count"] == pump["counters"]["starts"] >= 3
        belt = assets["input_belt"]  # indexing while the cell ran, a flush a scrap
        assert belt["unit"] == "runs" and belt["counters"]["indexes"] >= 1
        assert belt["counters"]["hours_run"] > 0.0 and belt["metrics"][0]["limit"] == 2000.0
        cup = assets["cup"]
        assert cup["unit"] == "picks" and cup["count"] == picks == 3
        metrics = {m["name"]: m for m in cup["metrics"]}
        # a new cup (twin/emulator/vacuum.py): -75 kPa sealed, ~0.12 s to seal at -40 kPa
        assert metrics["held_kpa"]["value"] == pytest.approx(-75.0, abs=1.0)
        assert 0.08 < metrics["evacuation_s"]["value"] < 0.2
        assert metrics["held_kpa"]["limit"] == -50.0 and cup["advise"] == ""
        assert cup["rul"] is None and cup["counters"]["pump_on_s"] > 1.0
        # the pump's hours as the controller ran it (STATE's outputs), the cup's as the twin
        # asked: the same within a loop cycle a grip (neither maintained yet)
        assert pump["counters"]["hours_on"] * 3600.0 == pytest.approx(
            cup["counters"]["pump_on_s"], abs=0.01 * pump["count"])
        assert pump["metrics"][0]["limit"] == 5000.0 and pump["advise"] == ""
        trend = viewer.get("/health/assets/cup/trend").json()
        assert [t["name"] for t in trend] == ["held_kpa", "evacuation_s"]
        assert trend[0]["n"] == [1, 2, 3] and trend[0]["slope"] is None  # too few to fit
        problem(viewer.post("/health/assets/cup/maintenance"), 403, "forbidden")
        problem(fitter.post("/health/assets/belt/maintenance"), 422, "validation")
        problem(fitter.post("/health/assets/j1/maintenance"), 422, "validation")
        assert viewer.get("/health/assets").json()[0]["count"] == 3  # refused: unchanged
        done = fitter.post("/health/assets/cup/maintenance")
        assert done.status_code == 200, done.text
        fresh = done.json()
        assert (fresh["count"], fresh["by"], fresh["counters"]["pump_on_s"]) == (
            0, "operator-h", 0.0)
        assert abs(fresh["since"] - time.time()) < 30
        said = wait_for(viewer, "/events", lambda events: any(
            e["kind"] == "maintenance" for e in events), 5.0, period=0.1)
        event = next(e for e in said if e["kind"] == "maintenance")
        assert event["data"] == {"asset": "cup", "by": "operator-h"}
        families = viewer.get("/metrics").text
        assert 'armtwin_asset_samples{asset="cup"} 0.0' in families
        assert 'armtwin_asset_metric_limit{asset="cup",metric="held_kpa"} -50.0' in families
