"""The API against a hostile or unlucky client, on a real `armtwin serve`: a control loop
that stops publishing (health, metrics and commands say so, as problems), plans too large to
store, huge responses paged and streamed, deep paging of the record."""

from __future__ import annotations

import csv
import io
import os
import signal
import time

import httpx
import numpy as np
import pytest

from .served import loop_pid, serve_for_tests
from .test_server import ADMIN, client, problem


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    yield from serve_for_tests(tmp_path_factory.mktemp("hostile"), ADMIN)


def test_a_loop_that_stops_publishing_is_not_ready_and_commands_answer_problems(server):
    base, port, _ = server
    pid = loop_pid(port)
    os.kill(pid, signal.SIGSTOP)  # the loop's process is alive but runs no cycle
    try:
        time.sleep(0.3)
        health = httpx.get(f"{base}/api/v1/health")
        assert health.status_code == 503
        body = health.json()
        assert not body["ready"] and any("has not published for" in r for r in body["reasons"])
        metrics = httpx.get(f"{base}/api/v1/metrics").text
        assert "armtwin_up 0" in metrics and "armtwin_loop_rate_hz 0.0" in metrics
        age = float(next(line.split()[1] for line in metrics.splitlines()
                         if line.startswith("armtwin_snapshot_age_seconds")))
        assert age > 0.25
        with client(base) as api:
            stopped = api.post("/motion/stop")  # waits for the loop's answer, in vain
        body = problem(stopped, 504, "timeout")
        assert "faults" in body and isinstance(body["faults"], list)
    finally:
        os.kill(pid, signal.SIGCONT)
    deadline = time.monotonic() + 10
    while (health := httpx.get(f"{base}/api/v1/health")).status_code != 200:
        assert time.monotonic() < deadline, health.text
        time.sleep(0.05)


def test_plans_beyond_the_sample_limit_are_refused_before_any_work(server):
    base, _, _ = server
    with client(base) as api:
        huge = api.post("/trajectories", json={"kind": "joint", "start": {"pose": "home"},
                                               "goal": {"pose": "zero"}, "duration": 600,
                                               "dt": 1e-4})
        body = problem(huge, 422, "invalid-input")
        assert "duration 600 s at dt 0.0001 s" in body["detail"] and "200,000" in body["detail"]
        line = api.post("/trajectories", json={"kind": "line", "start": {"point": [0.6, 0, 0.2]},
                                               "goal": {"point": [0.7, 0, 0.2]},
                                               "duration": 30, "dt": 1e-4})
        problem(line, 422, "invalid-input")
        problem(api.post("/trajectories", json={"kind": "joint", "start": {"pose": "home"},
                                                "goal": {"pose": "zero"}, "dt": 1e-6}),
                422, "validation")


def test_a_large_plan_is_paged_as_json_and_streamed_as_csv(server):
    base, _, _ = server
    with client(base) as api:
        plan = api.post("/trajectories", json={"kind": "joint", "start": {"pose": "home"},
                                               "goal": {"pose": "zero"}, "duration": 19.99,
                                               "dt": 1e-4}).json()
        assert plan["samples"] == 199_901
        first = api.get(f"/trajectories/{plan['id']}").json()
        assert first["offset"] == 0 and first["next_offset"] == 10_000
        assert len(first["data"]["t"]) == 10_000
        last = api.get(f"/trajectories/{plan['id']}",
                       params={"offset": 190_000, "limit": 10_000}).json()
        assert last["next_offset"] is None and len(last["data"]["t"]) == 9_901
        assert last["data"]["t"][-1] == pytest.approx(19.99, abs=1e-12)
        problem(api.get(f"/trajectories/{plan['id']}", params={"offset": 199_901}),
                422, "invalid-input")
        problem(api.get(f"/trajectories/{plan['id']}", params={"limit": 10_001}),
                422, "validation")
        with api.stream("GET", f"/trajectories/{plan['id']}.csv") as response:
            assert response.headers["content-type"].startswith("text/csv")
            assert "content-length" not in response.headers  # streamed, not built whole
            text = "".join(response.iter_text())
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[0][:2] == ["t", "q1"] and len(rows) == 1 + 199_901
    # the CSV and the JSON pages are the same samples
    assert np.allclose(np.array(rows[1 + 190_000][1:5], float), last["data"]["q"][0],
                       rtol=0, atol=1e-15)
    assert float(rows[-1][0]) == pytest.approx(19.99, abs=1e-12)


def test_the_record_pages_by_id_and_caps_offsets(server):
    base, _, _ = server
    with client(base) as api:
        problem(api.get("/events", params={"offset": 10_001}), 422, "validation")
        for i in range(6):  # events to page through
            api.post("/tokens", json={"name": f"gateway-{i}", "role": "viewer"})
        page = api.get("/events", params={"limit": 3}).json()
        assert len(page) == 3 and page[0]["id"] > page[1]["id"] > page[2]["id"]
        older = api.get("/events", params={"limit": 3, "before_id": page[-1]["id"]}).json()
        assert all(row["id"] < page[-1]["id"] for row in older)
        both = api.get("/events", params={"limit": 6}).json()
        assert [r["id"] for r in both][: 3 + len(older)] == [r["id"] for r in page + older]
        oldest = api.get("/events", params={"since": 0, "limit": 2}).json()
        assert isinstance(oldest, list), oldest
        on = api.get("/events", params={"since": 0, "limit": 2,
                                        "after_id": oldest[-1]["id"]}).json()
        assert oldest[0]["id"] < oldest[1]["id"] < on[0]["id"]
