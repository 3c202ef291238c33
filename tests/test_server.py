"""The HTTP API against a real `armtwin serve` on loopback (emulator, control loop process,
SQLite): every route family, errors as problem+json, roles, the lease, telemetry."""

from __future__ import annotations

import base64
import json
import math
import socket
import time

import httpx
import numpy as np
import pytest
import viser
from prometheus_client.parser import text_string_to_metric_families
from websockets.client import ClientProtocol
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.frames import Frame, Opcode
from websockets.http11 import Response
from websockets.protocol import State
from websockets.sync.client import connect
from websockets.uri import parse_uri

from server.lease import ReleasedHolds
from twin.arm.ik import ik_closed_form
from twin.arm.kinematics import jacobian_position, tool_point
from twin.arm.seed import SEED_P2, SEED_P3, SEED_PITCH
from twin.description import load_model
from twin.link.protocol import COUNTS_PER_RAD

from .served import serve_for_tests, wait_for

ADMIN = "admin-token-for-the-tests-0123456789"
MODEL = load_model()


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    yield from serve_for_tests(tmp_path_factory.mktemp("server"), ADMIN)


def client(base: str, token: str | None = ADMIN) -> httpx.Client:
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=f"{base}/api/v1", headers=headers, timeout=15)


@pytest.fixture(scope="module")
def tokens(server):
    base, _, _ = server
    with client(base) as admin:
        made = {role: admin.post("/tokens", json={"name": f"{role}-1", "role": role}).json()
                for role in ("viewer", "operator")}
        made["operator2"] = admin.post("/tokens", json={"name": "plc-gateway",
                                                        "role": "operator"}).json()
    return {k: v["token"] for k, v in made.items()}


def problem(response: httpx.Response, status: int, slug: str) -> dict:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith("application/problem+json")
    body = response.json()
    assert body["type"] == f"/problems/{slug}" and body["status"] == status
    return body


def test_health_and_metrics(server):
    base, _, _ = server
    health = httpx.get(f"{base}/api/v1/health").json()
    assert health["live"] and health["ready"] and len(health["session"]) == 32
    assert health["degraded"] == []  # the loop keeps its rate, the link is clean
    metrics = httpx.get(f"{base}/api/v1/metrics").text
    assert "armtwin_up 1" in metrics and 'armtwin_joint_position_rad{joint="j2"}' in metrics
    families = {f.name: f for f in text_string_to_metric_families(metrics)}  # Prometheus's
    assert families["armtwin_link_frames_rx"].type == "counter"  # own parser reads it
    assert families["armtwin_link_frames_rx"].samples[0].value > 0
    assert {s.labels["joint"] for s in families["armtwin_joint_position_rad"].samples} == {
        "j1", "j2", "j3", "j4"}
    assert all(f.documentation for f in families.values())  # every one has its HELP


def test_the_viser_view_is_served(server):
    base, port, _ = server
    with client(base) as api:
        view = api.get("/view").json()
    assert view["url"] == "/view/"
    problem(httpx.get(f"{base}/view/", timeout=10), 401, "unauthorized")  # behind the token
    with httpx.Client(base_url=base, timeout=10) as browser:
        page = browser.get(f"/view/?token={ADMIN}")  # viser's bundled web client, no network
        assert page.status_code == 200 and "<html" in page.text.lower()
        assert browser.get("/view/").status_code == 200  # the cookie it set lets it in again
        cookie = browser.cookies["armtwin_view"]
    # its WebSocket: viser's own messages, passed through with the cookie, refused without
    with connect(f"ws://127.0.0.1:{port}/view", subprotocols=[f"viser-v{viser.__version__}"],
                 additional_headers={"Cookie": f"armtwin_view={cookie}"}) as ws:
        assert isinstance(ws.recv(10), bytes)  # msgpack scene messages
    with pytest.raises(InvalidStatus):
        connect(f"ws://127.0.0.1:{port}/view", subprotocols=[f"viser-v{viser.__version__}"])



def test_authentication_and_roles(server, tokens):
    base, _, _ = server
    problem(httpx.get(f"{base}/api/v1/robot"), 401, "unauthorized")
    with client(base, "wrong") as wrong:
        problem(wrong.get("/robot"), 401, "unauthorized")
    with client(base, tokens["viewer"]) as viewer:
        assert viewer.get("/robot").json()["dimensions"]["L2"] == 0.5
        problem(viewer.post("/motion/enable"), 403, "forbidden")
        problem(viewer.post("/tokens", json={"name": "x", "role": "admin"}), 403, "forbidden")
    with client(base, tokens["operator"]) as operator:
        body = problem(operator.post("/motion/enable"), 409, "conflict")
        assert "lease" in body["detail"]
    with client(base) as admin:
        names = [t["name"] for t in admin.get("/tokens").json()]
        assert {"admin", "viewer-1", "operator-1", "plc-gateway"} <= set(names)
        assert "token" not in admin.get("/tokens").json()[0]


def test_kinematics_routes_match_the_core(server):
    base, _, _ = server
    with client(base) as api:
        fk = api.post("/kinematics/fk", json={"joints": [0.1, 0.9, -1.2, -0.5]}).json()
        assert np.allclose(fk["point"], tool_point(MODEL, [0.1, 0.9, -1.2, -0.5]))
        assert math.isclose(fk["pitch"], -0.8)
        ik = api.post("/kinematics/ik", json={"point": list(SEED_P2), "pitch": SEED_PITCH,
                                               "all": True}).json()
        assert len(ik["solutions"]) == 2 and ik["point"] == list(SEED_P2)
        old = api.post("/kinematics/ik", json={"position": list(SEED_P2), "pitch": SEED_PITCH})
        assert old.status_code == 200  # the old name still works, asked and answered:
        assert old.json()["position"] == ik["point"] and fk["position"] == fk["point"]
        spec = httpx.get(f"{base}/openapi.json", timeout=10).json()["components"]["schemas"]
        assert all(spec[s]["properties"]["position"]["deprecated"]
                   for s in ("FKResponse", "IKResponse"))
        for s in ik["solutions"]:
            assert np.allclose(tool_point(MODEL, s["joints"]), SEED_P2, atol=1e-12)
        jac = api.post("/kinematics/jacobian", json={"joints": [0, 0.3, 0, 0.2]}).json()
        assert jac["singular"] and "arm stretched" in jac["reasons"]
        assert np.array(jac["geometric"]).shape == (6, 4)


def test_bad_input_is_422_naming_the_field(server):
    base, _, _ = server
    with client(base) as api:
        nan = api.post("/kinematics/fk", content='{"joints": [0, NaN, 0, 0]}',
                       headers={"content-type": "application/json"})
        assert "joints" in problem(nan, 422, "validation")["detail"]
        problem(api.post("/kinematics/fk", json={"joints": [0, 0, 0]}), 422, "validation")
        limit = problem(api.post("/kinematics/fk", json={"joints": [0, 3.0, 0, 0]}), 422,
                        "joint-limit")
        assert limit["joint"] == "j2" and limit["limit"] == pytest.approx(2.61799)
        far = problem(api.post("/kinematics/ik", json={"point": [3, 0, 0], "pitch": 0}), 422,
                      "unreachable")
        assert far["distance"] == pytest.approx(1.8)
        bad_pose = api.post("/trajectories", json={"kind": "joint", "start": {"pose": "nope"},
                                                   "goal": {"pose": "home"}})
        assert "unknown pose" in problem(bad_pose, 422, "invalid-input")["detail"]
        both = api.post("/trajectories", json={"kind": "joint", "start": {"pose": "home",
                                               "current": True}, "goal": {"pose": "home"}})
        problem(both, 422, "validation")
        problem(api.get("/trajectories/999999"), 404, "not-found")
        big = api.post("/kinematics/fk", content=b"x" * 2_000_000,
                       headers={"content-type": "application/json"})
        problem(big, 413, "too-large")
        # a body that is not JSON says where it broke, naming no field (it said "18: JSON
        # decode error", the offset shown as a field)
        broken = problem(api.post("/kinematics/fk", content='{"joints": [0, 1',
                                  headers={"content-type": "application/json"}), 422,
                         "validation")
        assert broken["detail"].startswith("the body is not valid JSON at character 16")
        assert broken["errors"][0]["field"] == ""
        # numbers and flags as JSON has them: a string of one is refused (it was taken),
        # an integer stands for a float
        for body, field in (({"joints": ["0.1", 0, 0, 0]}, "joints.0"),
                            ({"joints": [True, 0, 0, 0]}, "joints.0"),
                            ({"point": [0.5, 0, 0.3], "pitch": "0"}, "pitch"),
                            ({"point": [0.5, 0, 0.3], "all": "yes"}, "all")):
            route = "/kinematics/fk" if "joints" in body else "/kinematics/ik"
            refused = problem(api.post(route, json=body), 422, "validation")
            assert [e["field"] for e in refused["errors"]] == [field], refused
        assert api.post("/kinematics/fk", json={"joints": [0, 1, -1, 0]}).status_code == 200


def test_a_mes_job_is_cancelled_over_rest_and_kept(server, tokens):
    """DELETE /cell/jobs/{id}: the operator's (a viewer's is 403), answered with the job as
    it is now (cancelled, when, by whom), recorded; again, 409; unknown, 404."""
    base, _, _ = server
    with client(base, tokens["operator"]) as mes, client(base, tokens["viewer"]) as screen:
        made = mes.post("/cell/jobs", json={"id": "CANCEL-ME", "next": 5})
        assert made.status_code == 201 and made.json()["cancelled"] is None
        problem(screen.delete("/cell/jobs/CANCEL-ME"), 403, "forbidden")
        before = time.time()
        cancelled = mes.delete("/cell/jobs/CANCEL-ME")
        assert cancelled.status_code == 200, cancelled.text
        job = cancelled.json()
        assert job["cancelled_by"] == "operator-1" and before - 1 < job["cancelled"] < \
            time.time() + 1
        assert mes.get("/cell/jobs/CANCEL-ME").json() == job
        assert "cancelled already" in problem(mes.delete("/cell/jobs/CANCEL-ME"), 409,
                                              "conflict")["detail"]
        problem(mes.delete("/cell/jobs/NO-SUCH-JOB"), 404, "not-found")
        events = [e["message"] for e in screen.get("/events").json()]
        assert "job 'CANCEL-ME' cancelled with 0 of 5 pieces done" in events


def test_the_openapi_says_every_error_is_problem_json(server):
    """Every documented 4xx and 5xx is application/problem+json alone, as the server
    answers (FastAPI listed its HTTPValidationError as application/json beside it, and only
    that on enable, home, reset and the cell's start, resume and step); /health's 503 is its
    own Health body. Every route that takes X-Lease requires it (each refuses a call
without it: 409) and documents its 409 and 422 (it was optional on all 12)."""
    base, _, _ = server
    document = httpx.get(f"{base}/openapi.json", timeout=10).json()
    wrong = []
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            responses = operation["responses"]
            for status, response in responses.items():
                types = list(response.get("content", {}))
                if status[0] in "45" and types != ["application/problem+json"] and \
                        not (path.endswith("/health") and status == "503"):
                    wrong.append((method, path, status, types))
            lease = [p for p in operation.get("parameters", []) if p["name"] == "X-Lease"]
            if lease and not ({"409", "422"} <= set(responses) and lease[0]["required"]):
                wrong.append((method, path, "X-Lease optional, or no 409 or 422"))
    assert not wrong, wrong
    assert "HTTPValidationError" not in json.dumps(document)


def test_plans_are_stored_with_samples_and_csv(server):
    base, _, _ = server
    with client(base) as api:
        line = api.post("/trajectories", json={
            "kind": "line", "start": {"point": list(SEED_P2)}, "goal": {"point": list(SEED_P3)},
            "timing": "constant", "duration": 3.0, "dt": 0.1})
        assert line.status_code == 201, line.text
        plan = line.json()
        assert plan["samples"] == 31 and plan["coefficients"] is None
        assert plan["timing"] == "constant" and plan["profile"] is None  # as asked for
        detail = api.get(f"/trajectories/{plan['id']}").json()
        z = np.array(detail["data"]["tool"])[:, 2]
        assert np.allclose(z, 0.3 - 0.1 * np.array(detail["data"]["t"]), atol=1e-12)
        csv = api.get(f"/trajectories/{plan['id']}.csv")
        assert csv.headers["content-type"].startswith("text/csv")
        assert len(csv.text.strip().splitlines()) == 32
        refused = api.post("/trajectories", json={
            "kind": "line", "start": {"point": [0, 0.9, 0.3]}, "goal": {"point": [0, 1.9, 0.3]}})
        assert problem(refused, 422, "trajectory-refused")["reason"] == "unreachable"


def test_one_clock_convention_and_commands_recorded_once_as_json(server):
    base, _, _ = server
    with client(base) as api:
        snapshot = api.get("/twin/state").json()
        assert abs(snapshot["time"] - time.time()) < 5  # wall clock, like every other time
        assert abs(snapshot["monotonic_time"] - time.monotonic()) < 5  # named so
        lease = api.post("/lease").json()
        answer = api.post("/suction", json={"on": False}, headers={"X-Lease": lease["id"]})
        assert answer.status_code == 200, answer.text
        api.delete(f"/lease/{lease['id']}")
        # the recorder's writer thread commits the row: on a loaded machine a moment later
        # (a CI run read the commands before it)
        deadline = time.monotonic() + 5
        while True:
            commands = api.get("/events", params={"table": "commands", "limit": 5}).json()
            suction = [c for c in commands if c["name"] == "suction"]
            if suction or time.monotonic() > deadline:
                break
            time.sleep(0.05)
        assert len(suction) == 1 and suction[0]["params"] == {"on": False}  # once, JSON
        assert suction[0]["source"] == "admin"
        released = wait_for(api, "/events?limit=20", lambda rows: "admin released the control "
                            "lease" in [e["message"] for e in rows], 5.0)
        assert "admin took the control lease" in [e["message"] for e in released]


def state(api: httpx.Client) -> dict:
    return api.get("/twin/state").json()


def wait_state(api: httpx.Client, predicate, timeout: float = 15.0) -> dict:
    return wait_for(api, "/twin/state", predicate, timeout)


def test_lease_rules(server, tokens):
    base, _, _ = server
    with client(base, tokens["operator"]) as first, client(base, tokens["operator2"]) as second:
        lease = first.post("/lease").json()
        assert lease["holder"] == "operator-1" and lease["expires_in"] > 2
        body = problem(second.post("/lease"), 409, "conflict")
        assert "operator-1" in body["detail"]
        # whose it is, as each caller asks: the holder's own token (another page of it, a
        # reload) may take it back; anyone else sees it taken
        assert first.get("/lease").json()["yours"] is True
        assert second.get("/lease").json() == {"holder": "operator-1", "yours": False,
                                               "expires_in": pytest.approx(3, abs=0.5)}
        back = first.post("/lease").json()  # (the same token: no takeover needed)
        assert back["took_over"] is None and back["id"] != lease["id"]
        problem(first.put(f"/lease/{lease['id']}"), 409, "conflict")  # the old page's: gone
        lease = back
        problem(second.post("/lease", params={"takeover": True}), 409, "conflict")  # not admin
        renewed = first.put(f"/lease/{lease['id']}").json()
        assert renewed["id"] == lease["id"]
        with client(base) as admin:
            taken = admin.post("/lease", params={"takeover": True}).json()
            assert taken["took_over"] == "operator-1"
            events = admin.get("/events").json()
            assert any("took the lease over" in e["message"] for e in events)
            admin.delete(f"/lease/{taken['id']}")
        problem(first.put(f"/lease/{lease['id']}"), 409, "conflict")  # taken over, gone
        time.sleep(0.1)
        again = second.post("/lease").json()
        deadline = time.monotonic() + 5  # not renewed: it expires on the server's own clock
        while second.get("/lease").json()["holder"] is not None:
            assert time.monotonic() < deadline, "the lease was not given up in 3 s"
            time.sleep(0.05)
        assert time.monotonic() > deadline - 5 + 2.9  # (and not before its 3 s)
        assert first.post("/lease").json()["holder"] == "operator-1"
        problem(second.put(f"/lease/{again['id']}"), 409, "conflict")
        with client(base) as admin:
            events = [e["message"] for e in admin.get("/events").json()]
        assert "the control lease of plc-gateway expired (not renewed in 3 s)" in events


def test_execute_the_seed_line_then_estop_and_reset(server, tokens):
    base, _, _ = server
    with client(base, tokens["operator"]) as api:
        lease = api.post("/lease", params={"takeover": False})
        deadline = time.monotonic() + 5
        while lease.status_code == 409:  # an earlier test's lease may still run (3 s)
            assert time.monotonic() < deadline, lease.text
            time.sleep(0.1)
            lease = api.post("/lease")
        lease_id = lease.json()["id"]
        api.headers["X-Lease"] = lease_id
        assert api.post("/motion/enable").json()["result"] == "enabled"
        q = np.array(state(api)["q_command"])
        q2 = ik_closed_form(MODEL, SEED_P2, SEED_PITCH, near=q).joints
        to_p2 = api.post("/trajectories", json={"kind": "joint", "start": {"current": True},
                                                "goal": {"joints": q2.tolist()}}).json()
        motion = api.post("/motion/execute", json={"plan_id": to_p2["id"]})
        assert motion.status_code == 202, motion.text
        wait_state(api, lambda s: s["motion"] and s["motion"]["id"] == motion.json()["result"]
                   and s["motion"]["outcome"] == "succeeded")
        line = api.post("/trajectories", json={
            "kind": "line", "start": {"current": True}, "goal": {"point": list(SEED_P3)},
            "timing": "constant", "duration": 3.0}).json()
        motion_id = api.post("/motion/execute", json={"plan_id": line["id"]}).json()["result"]
        api.headers["X-Lease"] = api.post("/lease").json()["id"]  # re-acquire: still ours
        done = wait_state(api, lambda s: s["motion"]["id"] == motion_id
                          and s["motion"]["outcome"] == "succeeded")
        # the plan a motion ran, by its id: the stored plan's samples, exactly
        ran = api.get(f"/motion/{motion_id}/plan", params={"dt": 0.01}).json()
        stored = api.get(f"/trajectories/{line['id']}").json()
        assert (ran["id"], ran["profile"], ran["duration"]) == (motion_id, "constant", 3.0)
        assert ran["data"]["t"] == stored["data"]["t"] and ran["data"]["q"] == \
            stored["data"]["q"] and ran["data"]["tool"] == stored["data"]["tool"]
        problem(api.get(f"/motion/{motion_id + 99}/plan"), 404, "not-found")
        problem(api.get(f"/motion/{motion_id}/plan", params={"dt": 0.0001}), 422, "validation")
        # "succeeded" is the goal tolerance reached (0.002 rad a joint) at rest; the hold
        # then settles each drive within its 1-count deadband: 0.93 mm at the tool at most,
        # one count a joint through the Jacobian (1.0476 mm was seen once at the moment of
        # success)
        deadline = time.monotonic() + 2
        settled = state(api)
        while np.linalg.norm(np.array(settled["tool"]) - SEED_P3) >= 1e-3:  # settling
            assert time.monotonic() < deadline, (done["tool"], settled["tool"])
            time.sleep(0.05)
            settled = state(api)
        q = np.array(settled["q"])
        worst = float(np.sum(np.linalg.norm(jacobian_position(MODEL, q), axis=0))
                      / COUNTS_PER_RAD)
        assert worst < 1e-3
        assert np.linalg.norm(np.array(settled["tool"]) - SEED_P3) < 1e-3, (done["tool"],
                                                                            settled["tool"])
        with client(base, tokens["viewer"]) as viewer:  # any role may stop
            assert viewer.post("/motion/estop").json()["result"] == "estop"
        faulted = wait_state(api, lambda s: s["lifecycle"] == "estop")
        assert any(f["code"] == "ESTOP" for f in faulted["faults"])
        api.headers["X-Lease"] = api.post("/lease").json()["id"]  # 3 s leases in this test
        assert problem(api.post("/motion/reset"), 409, "conflict")["detail"].startswith(
            "acknowledge first")
        for fault in api.get("/faults").json():
            api.post(f"/faults/{fault['id']}/ack")
        assert api.post("/motion/reset").json()["result"] == "connected"
        records = api.get("/events", params={"table": "commands"}).json()
        assert {"execute", "estop", "reset"} <= {r["name"] for r in records}


def test_telemetry_topics_seq_and_session(server):
    _, port, _ = server
    url = f"ws://127.0.0.1:{port}/api/v1/telemetry?token={ADMIN}"
    with connect(url) as ws:
        ws.send(json.dumps({"subscribe": ["state", "link"], "rate_hz": 20}))
        hello = json.loads(ws.recv(timeout=5))
        assert hello["topic"] == "hello" and hello["data"]["rate_hz"] == 20
        messages = [json.loads(ws.recv(timeout=5)) for _ in range(30)]
    seqs = [m["seq"] for m in messages]
    assert seqs == list(range(hello["seq"] + 1, hello["seq"] + 31))
    assert {m["session"] for m in messages} == {hello["data"]["session"]}
    states = [m for m in messages if m["topic"] == "state"]
    gaps = np.diff([m["time"] for m in states])
    assert np.median(gaps) == pytest.approx(0.05, abs=0.02)  # 20 Hz
    assert len(states[0]["data"]["q"]) == 4


def refusal(refused: pytest.ExceptionInfo[InvalidStatus], status: int, slug: str) -> dict:
    """A refused WebSocket handshake's answer: problem+json, as REST's."""
    response = refused.value.response
    assert response.status_code == status
    assert response.headers["content-type"].startswith("application/problem+json")
    body = json.loads(response.body)
    assert body["type"] == f"/problems/{slug}" and body["status"] == status
    return body


def test_telemetry_needs_a_token_and_valid_topics(server):
    """A wrong or missing token is refused at the handshake with REST's 401 problem+json; a
    bad subscription gets an error naming what is allowed; a client that waits for the hello
    before subscribing is told, after 5 s, to subscribe first (1008 with that reason)."""
    _, port, _ = server
    url = f"ws://127.0.0.1:{port}/api/v1/telemetry"
    with pytest.raises(InvalidStatus) as refused:
        connect(f"{url}?token=wrong")
    assert refusal(refused, 401, "unauthorized")["detail"] == "unknown token"
    with pytest.raises(InvalidStatus) as refused:
        connect(url)
    assert "token is required" in refusal(refused, 401, "unauthorized")["detail"]
    with connect(f"{url}?token={ADMIN}") as ws:
        ws.send(json.dumps({"subscribe": ["weather"]}))
        error = json.loads(ws.recv(timeout=5))
        assert error["topic"] == "error" and "topics must be among" in error["data"]
    with connect(f"{url}?token={ADMIN}") as ws:
        began = time.monotonic()
        error = json.loads(ws.recv(timeout=15))  # waiting for a hello that answers nothing
        assert error["topic"] == "error" and "no subscription within 5 s" in error["data"]
        assert 4.5 < time.monotonic() - began < 10
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(timeout=5)
        assert closed.value.rcvd.code == 1008
        assert closed.value.rcvd.reason.startswith("no subscription within 5 s")


def test_a_new_faults_subscriber_gets_the_active_list_at_once(server):
    """The faults topic sends the active list on subscribing, as the cell topic its state
    (before, nothing until the list changed: a gateway that connects after a fault did not
    know of it)."""
    base, port, _ = server
    with client(base) as api:
        active = {f["code"] for f in api.get("/faults").json()}
    for _ in range(2):  # the server's first subscriber, and one after it
        with connect(f"ws://127.0.0.1:{port}/api/v1/telemetry?token={ADMIN}") as ws:
            ws.send(json.dumps({"subscribe": ["faults"]}))
            assert json.loads(ws.recv(timeout=5))["topic"] == "hello"
            first = json.loads(ws.recv(timeout=2))
        assert first["topic"] == "faults"
        assert {f["code"] for f in first["data"]} == active


def offered_token(token: str) -> list[str]:
    """The subprotocols the dashboard offers: its token rides there, not in the URL."""
    encoded = base64.urlsafe_b64encode(token.encode()).decode().rstrip("=")
    return ["armtwin", f"armtwin.token.{encoded}"]


def test_telemetry_takes_the_token_as_a_subprotocol_and_faults_say_who_acknowledged(
        server, tokens):
    """The token offered as a subprotocol opens the socket (the answer names "armtwin"; a
    wrong one is refused at the handshake); the faults topic carries wall-clock times and,
    once acknowledged, by whom and when; acknowledging all twice acknowledges nothing more."""
    base, port, _ = server
    url = f"ws://127.0.0.1:{port}/api/v1/telemetry"
    with pytest.raises(InvalidStatus) as refused:
        connect(url, subprotocols=offered_token("wrong"))
    refusal(refused, 401, "unauthorized")
    with pytest.raises(InvalidStatus):  # not base64 at all: refused, not an error
        connect(url, subprotocols=["armtwin", "armtwin.token.%%%"])

    def faults_message(ws, predicate):
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline:
            message = json.loads(ws.recv(timeout=5))
            if message["topic"] == "faults" and predicate(message["data"]):
                return message
        raise AssertionError("no such faults message")

    with connect(url, subprotocols=offered_token(ADMIN)) as ws, client(base) as api:
        assert ws.subprotocol == "armtwin"
        ws.send(json.dumps({"subscribe": ["faults"], "rate_hz": 10}))
        assert json.loads(ws.recv(timeout=5))["topic"] == "hello"
        before = time.time()
        with client(base, tokens["operator"]) as operator:
            assert operator.post("/motion/estop").status_code == 200
            raised = faults_message(ws, lambda data: any(f["code"] == "ESTOP" for f in data))
            estop = next(f for f in raised["data"] if f["code"] == "ESTOP")
            assert before - 0.5 < estop["first_time"] <= time.time() + 0.5  # the wall clock
            assert estop["acknowledged_by"] == "" and estop["acknowledged_time"] is None
            acked = operator.post("/faults/ack")
            assert acked.status_code == 200, acked.text
            assert estop["id"] in acked.json()["result"]
            done = faults_message(ws, lambda data: all(f["acknowledged"] for f in data))
            assert operator.post("/faults/ack").json()["result"] == []  # nothing more
        mine = next(f for f in done["data"] if f["code"] == "ESTOP")
        assert mine["acknowledged_by"] == "operator-1"
        assert before < mine["acknowledged_time"] <= time.time() + 0.5
        wait_for(api, "/lease", lambda lease: lease["holder"] is None, 10)  # (3 s leases)
        lease = api.post("/lease").json()["id"]
        api.headers["X-Lease"] = lease
        assert api.post("/motion/reset").json()["result"] == "connected"
        api.delete(f"/lease/{lease}")


def test_a_stop_wins_over_the_renewals_of_its_hold(server):
    """A jog's renewals name their hold; once a stop named it, a renewal of it (one that
    overtook the stop on another connection) is refused and the arm stays stopped; a new
    hold jogs again; a hold whose deadman ended its jog is not restarted by a late one."""
    base, _, _ = server
    with client(base) as api:
        wait_for(api, "/lease", lambda lease: lease["holder"] is None, 10)  # (3 s leases)
        api.headers["X-Lease"] = api.post("/lease").json()["id"]
        if state(api)["lifecycle"] in ("fault", "estop"):
            api.post("/faults/ack")
            api.post("/motion/reset")
        if state(api)["lifecycle"] == "connected":
            assert api.post("/motion/enable").status_code == 200
        jog = {"mode": "joint", "velocity": [0.05, 0, 0, 0], "hold": "press-1"}
        assert api.post("/motion/jog", json=jog).status_code == 200
        wait_state(api, lambda s: s["lifecycle"] == "jogging")
        assert api.post("/motion/stop", params={"hold": "press-1"}).status_code == 200
        late = api.post("/motion/jog", json=jog)  # a renewal that overtook the stop
        assert problem(late, 409, "conflict")["state"] == "released"
        time.sleep(0.5)  # beyond the 0.2 s deadman: nothing restarted it
        assert state(api)["lifecycle"] == "enabled"
        again = api.post("/motion/jog", json={**jog, "hold": "press-2"})  # a new press
        assert again.status_code == 200, again.text
        wait_state(api, lambda s: s["lifecycle"] == "jogging")
        api.post("/motion/stop", params={"hold": "press-2"})
        wait_state(api, lambda s: s["lifecycle"] == "enabled")
        # a press whose renewals stopped coming: its deadman ended the jog, and a renewal
        # that comes late is refused (the arm would stop and go): the operator presses again
        newest = api.get("/events", params={"limit": 1}).json()
        seen = newest[0]["id"] if newest else 0
        assert api.post("/motion/jog", json={**jog, "hold": "press-3"}).status_code == 200
        # the deadman's end, recorded (the state alone can read enabled before the jog began:
        # so it did under load, and the renewal then was a live one)
        wait_for(api, "/events?limit=20", lambda events: any(
            e["id"] > seen and "deadman expired" in e["message"] for e in events), 10)
        wait_state(api, lambda s: s["lifecycle"] == "enabled")
        late = api.post("/motion/jog", json={**jog, "hold": "press-3"})
        assert problem(late, 409, "conflict")["state"] == "expired"
        assert "release and press again" in late.json()["detail"]
        assert state(api)["lifecycle"] == "enabled"
        problem(api.post("/motion/jog", json={**jog, "hold": ""}), 422, "validation")
        api.delete(f"/lease/{api.headers['X-Lease']}")


def test_poses_are_taught_from_the_arm_and_planned_to(server, tokens):
    """An operator teaches a pose where the arm holds (no lease: nothing moves); plans name
    it as they name the model's; the model's own names, bad names and joints outside the
    limits are refused; a forgotten pose is unknown again."""
    base, _, _ = server
    with client(base, tokens["operator"]) as api, client(base, tokens["viewer"]) as viewer:
        problem(viewer.put("/poses/over-belt"), 403, "forbidden")
        held = state(api)["q_command"]
        taught = api.put("/poses/over-belt")
        assert taught.status_code == 200, taught.text
        assert taught.json()["joints"] == pytest.approx(held, abs=1e-9)
        assert taught.json()["taught_by"] == "operator-1"
        given = [0.3, 1.0, -1.5, -1.1]
        assert api.put("/poses/beside", json={"joints": given}).json()["joints"] == given
        problem(api.put("/poses/home"), 409, "conflict")
        problem(api.put("/poses/two words"), 422, "validation")
        problem(api.put("/poses/far", json={"joints": [9, 0, 0, 0]}), 422, "joint-limit")
        listed = {p["name"]: p for p in viewer.get("/poses").json()}
        assert listed["home"]["source"] == "model" and listed["beside"]["source"] == "taught"
        assert "far" not in listed
        plan = api.post("/trajectories", json={"kind": "joint", "start": {"pose": "home"},
                                               "goal": {"pose": "beside"}})
        assert plan.status_code == 201, plan.text
        detail = api.get(f"/trajectories/{plan.json()['id']}",
                         params={"offset": 0, "limit": 10000}).json()
        assert detail["data"]["q"][-1] == pytest.approx(given, abs=1e-12)
        assert api.delete("/poses/beside").status_code == 204
        api.delete("/poses/over-belt")
        gone = api.post("/trajectories", json={"kind": "joint", "start": {"pose": "home"},
                                               "goal": {"pose": "beside"}})
        assert "unknown pose 'beside'" in problem(gone, 422, "invalid-input")["detail"]
        problem(api.delete("/poses/home"), 409, "conflict")
        assert "no taught pose 'beside'" in problem(api.delete("/poses/beside"), 404,
                                                    "not-found")["detail"]  # (gone already)


def test_a_stalled_client_does_not_slow_the_others(server):
    _, port, _ = server
    url = f"ws://127.0.0.1:{port}/api/v1/telemetry?token={ADMIN}"
    with connect(url, max_queue=1) as stalled, connect(url) as fast:
        stalled.send(json.dumps({"subscribe": ["state"], "rate_hz": 100}))
        fast.send(json.dumps({"subscribe": ["state"], "rate_hz": 50}))
        stalled.recv(timeout=5)
        fast.recv(timeout=5)
        received = []
        start = time.monotonic()
        while time.monotonic() - start < 3.0:  # the stalled one reads nothing meanwhile
            received.append(json.loads(fast.recv(timeout=5)))
        assert len(received) > 120  # the fast client kept its ~50 Hz
        ages = [time.time() - m["time"] for m in received[-10:]]
        assert max(ages) < 0.5


def test_client_queue_drops_oldest_frames_and_counts():
    from server.telemetry import MAX_AGE, Client

    client = Client({"events"}, 100.0, capacity=8)
    for k in range(20):  # a history: every message kept while it fits
        client.offer("events", f"{k}", now=100.0)
    assert [m for _, _, m in client.frames] == [f"{k}" for k in range(12, 20)]
    assert client.dropped == 12
    client.offer("events", "20", now=100.0 + MAX_AGE + 0.1)  # everything older is stale
    assert [m for _, _, m in client.frames] == ["20"] and client.dropped == 20


def test_a_newer_state_supersedes_an_unsent_one_and_history_is_kept():
    from server.telemetry import Client

    client = Client({"state", "faults", "events"}, 100.0, capacity=64)
    for k in range(5):
        client.offer("state", f"s{k}", now=100.0)
        client.offer("events", f"e{k}", now=100.0)
    client.offer("faults", "f0", now=100.0)
    client.offer("faults", "f1", now=100.0)
    assert [m for _, _, m in client.frames] == ["e0", "e1", "e2", "e3", "s4", "e4", "f1"]
    assert client.dropped == 5  # four states and a fault list superseded, each counted


def raw_subscriber(port: int, receive_buffer: int) -> tuple[socket.socket, ClientProtocol]:
    """A telemetry client that reads its socket only when told: the kernel holds what it
    has not read (`receive_buffer` bytes asked of SO_RCVBUF), as a busy client's does."""
    protocol = ClientProtocol(parse_uri(f"ws://127.0.0.1:{port}/api/v1/telemetry?token="
                                        f"{ADMIN}"), max_size=None)
    peer = socket.socket()
    peer.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, receive_buffer)
    peer.connect(("127.0.0.1", port))
    protocol.send_request(protocol.connect())
    peer.sendall(b"".join(protocol.data_to_send()))
    peer.settimeout(5.0)
    while not any(isinstance(e, Response) for e in protocol.events_received()):
        protocol.receive_data(peer.recv(4096))  # the handshake's answer
    assert protocol.state == State.OPEN, protocol.handshake_exc
    return peer, protocol


def read_messages(peer: socket.socket, protocol: ClientProtocol, count: int,
                  timeout: float = 5.0) -> list[tuple[float, dict]]:
    """The next `count` messages, each with the client's wall clock as it was parsed."""
    messages: list[tuple[float, dict]] = []
    peer.settimeout(timeout)
    while len(messages) < count:
        protocol.receive_data(peer.recv(4096))
        peer.sendall(b"".join(protocol.data_to_send()))  # pongs
        for event in protocol.events_received():
            if isinstance(event, Frame) and event.opcode == Opcode.TEXT:
                messages.append((time.time(), json.loads(event.data)))
    return messages


def test_a_client_that_falls_behind_gets_the_newest_state_not_a_backlog(server):
    """A client that reads nothing for 3 s (its machine busy), then reads again: after the
    few frames its socket's buffers held, the next state is the newest, and it is told how
    many it missed. Before: up to a second of old frames waited in the server's queue, and
    more in the socket's buffers (the report of issue 32: p99 0.5-1.1 s)."""
    _, port, _ = server
    peer, protocol = raw_subscriber(port, receive_buffer=4096)
    with peer:
        protocol.send_text(json.dumps({"subscribe": ["state"], "rate_hz": 50}).encode())
        peer.sendall(b"".join(protocol.data_to_send()))
        assert read_messages(peer, protocol, 1)[0][1]["topic"] == "hello"
        read_messages(peer, protocol, 25)  # keeping up
        time.sleep(3.0)  # 150 state frames due meanwhile
        after = read_messages(peer, protocol, 60)
    ages = [(arrived - m["time"]) for arrived, m in after if m["topic"] == "state"]
    stale = next((i for i, age in enumerate(ages) if age < 0.25), len(ages))
    assert stale <= 40, f"{stale} old frames before a fresh one (ages {ages[:stale + 1]})"
    assert max(ages[stale:]) < 0.25
    missed = sum(m["data"]["frames"] for _, m in after if m["topic"] == "dropped")
    assert missed >= 100, missed


def test_released_holds_are_bounded():
    holds = ReleasedHolds(size=2)
    for hold in ("a", "b", "b", "c"):
        holds.release(hold)
    assert [holds.released(h) for h in ("a", "b", "c", None)] == [False, True, True, False]
