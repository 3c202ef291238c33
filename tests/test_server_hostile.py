"""The API against a hostile or unlucky client, on a real `armtwin serve`: a control loop
that stops publishing (health, metrics and commands say so, as problems), plans too large to
store, huge responses paged and streamed, deep paging of the record, token revocation and
replacement, guessing tokens, WebSocket abuse, slow headers, file modes and headers."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import signal
import socket
import sqlite3
import stat
import subprocess
import sys
import time
from pathlib import Path

import httpx
import numpy as np
import pytest
from viser import __version__ as viser_version
from websockets.exceptions import ConnectionClosed, InvalidStatus
from websockets.sync.client import connect

from server.settings import Settings
from twin.errors import InvalidInput

from .served import children, loop_pid, processes, serve_for_tests, server_pid
from .test_server import ADMIN, client, problem


@pytest.fixture(scope="module")
def server(tmp_path_factory):
    yield from serve_for_tests(tmp_path_factory.mktemp("hostile"), ADMIN,
                               "--header-timeout", "1.5")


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


def telemetry_url(port: int, token: str) -> str:
    return f"ws://127.0.0.1:{port}/api/v1/telemetry?token={token}"


def test_revoking_a_token_closes_its_telemetry(server):
    base, port, _ = server
    with client(base) as admin:
        made = admin.post("/tokens", json={"name": "to-revoke", "role": "viewer"}).json()
        other = admin.post("/tokens", json={"name": "stays", "role": "viewer"}).json()
        with connect(telemetry_url(port, made["token"])) as doomed, \
                connect(telemetry_url(port, other["token"])) as kept:
            for ws in (doomed, kept):
                ws.send(json.dumps({"subscribe": ["state"], "rate_hz": 50}))
                assert json.loads(ws.recv(5))["topic"] == "hello"
            assert admin.delete(f"/tokens/{made['id']}").status_code == 204
            with pytest.raises(ConnectionClosed) as closed:
                for _ in range(500):  # a few frames may be on their way still
                    doomed.recv(5)
            assert closed.value.rcvd.code == 1008 and "revoked" in closed.value.rcvd.reason
            assert json.loads(kept.recv(5))["topic"] == "state"  # the others go on
        with pytest.raises(InvalidStatus):
            connect(telemetry_url(port, made["token"]))
        problem(admin.delete("/tokens/48885545990416090481557504"), 422, "validation")
        problem(admin.delete("/tokens/0"), 422, "validation")
        problem(admin.delete("/tokens/999999"), 404, "not-found")
        problem(admin.post("/faults/48885545990416090481557504/ack"), 422, "validation")


def test_a_revoked_token_loses_its_lease_and_its_id_is_never_given_again(server):
    """An operator token holding the control lease is revoked: the lease ends with it, and
    the next token gets a new id. (The lease survived; the new token reused the id and
    inherited the lease, taking it back without a takeover.)"""
    base, _, _ = server
    with client(base) as admin:
        made = admin.post("/tokens", json={"name": "leaseholder", "role": "operator"}).json()
        with client(base, made["token"]) as operator:
            assert operator.post("/lease").status_code == 200
            assert admin.get("/lease").json()["holder"] == "leaseholder"
            assert admin.delete(f"/tokens/{made['id']}").status_code == 204
            assert admin.get("/lease").json()["holder"] is None
            assert operator.post("/lease").status_code == 401
        again = admin.post("/tokens", json={"name": "next", "role": "operator"}).json()
        assert again["id"] > made["id"]
        assert made["id"] not in [t["id"] for t in admin.get("/tokens").json()]
        with client(base, again["token"]) as other:
            assert other.get("/lease").json()["yours"] is False


def test_another_host_name_is_refused(server):
    """DNS rebinding: a page whose own name resolves to this machine calls it with that name
    in Host (and Origin): 400 problem+json, and the WebSocket upgrade refused; loopback names
    are served."""
    base, port, _ = server
    rebound = {"Host": f"evil.example:{port}", "Origin": f"http://evil.example:{port}"}
    refused = httpx.get(f"{base}/api/v1/metrics", headers=rebound)
    body = problem(refused, 400, "bad-host")
    assert "evil.example" in body["detail"]
    with pytest.raises(InvalidStatus):
        connect(telemetry_url(port, ADMIN), additional_headers={"Host": f"evil.example:{port}"},
                origin=f"http://evil.example:{port}")
    for name in (f"localhost:{port}", f"127.0.0.1:{port}"):
        assert httpx.get(f"{base}/api/v1/health", headers={"Host": name}).status_code == 200


def test_the_3d_views_own_port_gives_nothing_without_the_servers_secret(server):
    """A local client on viser's loopback port, with no token: its page and its WebSocket
    (the whole scene, the live pose, the shared IK target) refused with 403. Before, it got
    all of them. Through the API, with a token, the view is served."""
    base, port, _ = server
    command = processes()[server_pid(port)][1]
    viser_port = int(command[command.index(b"--viser-port") + 1])
    assert httpx.get(f"http://127.0.0.1:{viser_port}/", timeout=10).status_code == 403
    with pytest.raises(InvalidStatus) as refused:
        connect(f"ws://127.0.0.1:{viser_port}", subprotocols=[f"viser-v{viser_version}"],
                open_timeout=10)
    assert refused.value.response.status_code == 403
    page = httpx.get(f"{base}/view/", params={"token": ADMIN}, timeout=10)
    assert page.status_code == 200 and b"<html" in page.content.lower()


def test_websocket_abuse_gets_a_close_code_not_a_traceback(server):
    _, port, data = server
    with connect(telemetry_url(port, ADMIN)) as ws:
        ws.send(b"\x00\x01binary")
        assert json.loads(ws.recv(5))["topic"] == "error"
        with pytest.raises(ConnectionClosed) as closed:
            ws.recv(5)
        assert closed.value.rcvd.code == 1003
    with connect(telemetry_url(port, ADMIN)):
        pass  # gone before subscribing
    with pytest.raises(InvalidStatus):  # another site's page with a stolen token
        connect(telemetry_url(port, ADMIN), origin="http://evil.example")
    with connect(telemetry_url(port, ADMIN), origin=f"http://127.0.0.1:{port}") as ws:
        ws.send(json.dumps({"subscribe": ["state"]}))
        assert json.loads(ws.recv(5))["topic"] == "hello"  # the dashboard's own origin
    time.sleep(0.3)
    log = (data / "server.log").read_text()
    assert "Traceback" not in log and "ERROR" not in log, log[-2000:]


def test_guessing_tokens_is_throttled_and_logged(server):
    base, _, data = server
    with client(base, token="wrong-token-0123456789") as guesser:
        codes = [guesser.get("/twin/state").status_code for _ in range(25)]
    first_429 = codes.index(429)  # 20 failures in 10 s (earlier tests may have made some)
    assert 15 <= first_429 <= 20 and set(codes[first_429:]) == {429}
    with client(base, token="wrong-token-0123456789") as guesser:
        refused = guesser.get("/twin/state")
        body = problem(refused, 429, "http")
        assert "too many failed authentications" in body["detail"]
        assert 1 <= int(refused.headers["retry-after"]) <= 10
    with client(base) as operator:  # the right token from the same address still works
        assert operator.get("/twin/state").status_code == 200
    time.sleep(0.2)
    assert "failed authentication from 127.0.0.1" in (data / "server.log").read_text()


def test_slow_headers_are_cut_off_and_the_api_stays_up(server):
    base, port, _ = server
    slow = []
    for _ in range(50):
        s = socket.create_connection(("127.0.0.1", port))
        s.sendall(b"GET /api/v1/health HTTP/1.1\r\nHost: x\r\n")  # and never the rest
        slow.append(s)
    assert httpx.get(f"{base}/api/v1/health").status_code == 200  # others are served
    time.sleep(2.5)  # the header timeout is 1.5 s here
    for s in slow:
        s.settimeout(2)
        assert s.recv(100) == b""  # closed by the server
        s.close()


def test_the_estop_is_reached_while_slow_bodies_hold_every_connection(tmp_path):
    """40 connections whose headers promise a 100 kB body that then trickles in a byte at a
    time, against a pool of 20: the e-stop still gets in (on the connections kept for it,
    where anything else is a 503), and the body timeout frees the pool. (Before, with the
    pool full every e-stop was refused, connection closed, for as long as the bodies
    trickled: 40 s in the attack as found.)"""
    for base, port, _ in serve_for_tests(tmp_path, ADMIN, "--max-connections", "20",
                                         "--body-timeout", "2.0"):
        with client(base) as api:
            api.headers["X-Lease"] = api.post("/lease").json()["id"]
            assert api.post("/motion/enable").json()["result"] == "enabled"
        held = []
        for _ in range(40):
            s = socket.create_connection(("127.0.0.1", port))
            s.sendall(b"POST /api/v1/trajectories HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      b"Authorization: Bearer " + ADMIN.encode() + b"\r\n"
                      b"Content-Type: application/json\r\nContent-Length: 100000\r\n\r\n{")
            held.append(s)
        time.sleep(0.3)
        with client(base) as api:
            busy = api.get("/twin/state")  # a new connection: only the e-stop is served
            assert busy.status_code == 503 and busy.json()["type"] == "/problems/busy"
            asked = time.monotonic()
            stopped = api.post("/motion/estop")
            took = time.monotonic() - asked
            assert stopped.status_code == 200 and stopped.json()["result"] == "estop", stopped
            assert took < 1.0
        for _ in range(6):  # a byte every 0.5 s does not keep a connection
            for s in held:
                with contextlib.suppress(OSError):
                    s.sendall(b" ")
            time.sleep(0.5)
        for s in held:  # each closed by the server (a 503 first on the reserved ones)
            s.settimeout(2)
            with contextlib.suppress(ConnectionResetError):
                while s.recv(100000):
                    pass
            s.close()
        with client(base) as api:
            state = api.get("/twin/state")
            assert state.status_code == 200 and state.json()["lifecycle"] == "estop"


def test_token_create_before_any_serve_makes_a_private_folder(tmp_path):
    """`armtwin token create --data-dir NEW` before the server ever ran: NEW 0700,
    tokens.db 0600, as the server makes them. (They were 0755 and 0644.)"""
    folder = tmp_path / "new"
    made = subprocess.run([sys.executable, "-m", "server.cli", "token", "create", "--data-dir",
                           str(folder), "--name", "gateway", "--role", "operator"],
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert [p.name for p in folder.iterdir() if stat.S_IMODE(p.stat().st_mode) != 0o600] == []


def test_headers_and_file_modes(server):
    base, _, data = server
    page = httpx.get(f"{base}/")
    csp = page.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "frame-ancestors 'none'" in csp
    assert page.headers["x-frame-options"] == "DENY"
    assert page.headers["x-content-type-options"] == "nosniff"
    assert page.headers["referrer-policy"] == "no-referrer"
    assert stat.S_IMODE(data.stat().st_mode) == 0o700
    for name in ("tokens.db", "twin.db", "cell.db"):
        assert stat.S_IMODE((data / name).stat().st_mode) == 0o600, name


def test_the_admin_token_is_never_a_flag_nor_inherited(tmp_path):
    refused = subprocess.run([sys.executable, "-m", "server.cli", "serve", "--admin-token",
                              "x" * 20], capture_output=True, text=True, timeout=60)
    assert refused.returncode == 2 and "ps" in refused.stderr
    token_file = tmp_path / "admin.token"
    token_file.write_text("from-a-file-admin-token-0123\n")
    for mode in (0o644, 0o640, 0o604):  # readable by the group or the world: refused
        token_file.chmod(mode)
        with pytest.raises(InvalidInput, match="chmod 600"):
            Settings.load(["--admin-token-file", str(token_file)], {})
    token_file.chmod(0o600)
    assert Settings.load(["--admin-token-file", str(token_file)], {}).admin_token == \
        "from-a-file-admin-token-0123"
    first, second = "first-admin-token-0123456789", "second-admin-token-0123456789"
    for token in (first, second):  # the same data folder, a new token: the old one ends
        for base, port, _ in serve_for_tests(tmp_path, token):
            with client(base, token) as api:
                names = [t["name"] for t in api.get("/tokens").json()]
                assert names.count("admin") == 1
            if token == second:
                with client(base, first) as old:
                    assert old.get("/twin/state").status_code == 401
            kids = children(server_pid(port))
            assert len(kids) >= 2  # the control loop and the emulator never see it
            for pid in kids:
                environ = Path(f"/proc/{pid}/environ").read_bytes()
                assert b"ARMTWIN_ADMIN_TOKEN" not in environ



def test_a_token_made_on_the_command_line_works_at_once(server):
    base, _, data = server
    made = subprocess.run([sys.executable, "-m", "server.cli", "token", "create", "--name",
                           "night-shift", "--role", "operator", "--data-dir", str(data)],
                          capture_output=True, text=True, timeout=60)
    assert made.returncode == 0, made.stderr
    token = made.stdout.strip()
    with client(base, token) as api:  # the running server takes it without a restart
        assert api.get("/twin/state").status_code == 200
    listed = subprocess.run([sys.executable, "-m", "server.cli", "token", "list", "--data-dir",
                             str(data)], capture_output=True, text=True, timeout=60)
    assert "operator\tnight-shift" in listed.stdout and token not in listed.stdout
    bad = subprocess.run([sys.executable, "-m", "server.cli", "token", "create", "--name", "x",
                          "--role", "king"], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1


def test_the_docs_work_offline_with_an_authorize_button(server):
    base, _, _ = server
    page = httpx.get(f"{base}/docs")
    assert page.status_code == 200
    assets = ["/vendor/swagger-ui/swagger-ui-bundle.js", "/vendor/swagger-ui/swagger-ui.css"]
    for asset in assets:  # from this server, not a CDN
        assert asset in page.text
        assert httpx.get(f"{base}{asset}").status_code == 200
    assert "cdn" not in page.text.lower()
    schema = httpx.get(f"{base}/openapi.json").json()
    schemes = schema["components"]["securitySchemes"]
    assert any(s["type"] == "http" and s["scheme"] == "bearer" for s in schemes.values())
    assert schema["paths"]["/api/v1/twin/state"]["get"]["security"]
    def errors(path: str, method: str) -> set[str]:
        return {c for c in schema["paths"][path][method]["responses"] if c[0] in "45"}

    # each route lists the errors it can return, not all of them
    assert errors("/api/v1/motion/estop", "post") == {"401", "429"}  # an e-stop never fails
    assert errors("/api/v1/motion/enable", "post") >= {"403", "409", "503", "504"}
    assert "403" not in errors("/api/v1/twin/state", "get")  # every role may read
    assert errors("/api/v1/health", "get") == {"503"}  # no token needed
    assert "404" in errors("/api/v1/trajectories/{plan_id}", "get")
    assert "404" not in errors("/api/v1/kinematics/fk", "post")


def test_a_start_that_prints_no_token_says_how_to_get_in(tmp_path):
    for _ in serve_for_tests(tmp_path, ADMIN):  # the token is the environment's: not printed
        pass
    log = (tmp_path / "server.log").read_text()
    assert "?token=" not in log and "armtwin token create" in log


def descendants(pid: int) -> set[int]:
    """Every process below `pid`, children and theirs."""
    found, frontier = set(), [pid]
    while frontier:
        kids = children(frontier.pop())
        found.update(kids)
        frontier += kids
    return found


def test_a_server_killed_outright_leaves_no_process_behind(tmp_path):
    """kill -9 of `armtwin serve`: the control loop, the emulator, the offload worker and
    multiprocessing's resource tracker all end within seconds (the offload worker and the
    tracker were left running, orphaned, holding the data folder's files)."""
    for _, port, _ in serve_for_tests(tmp_path, ADMIN):
        server = server_pid(port)
        below = descendants(server)
        commands = [b" ".join(processes()[pid][1]) for pid in below]
        assert len(below) >= 4, commands  # loop, emulator, offload worker, tracker
        os.kill(server, signal.SIGKILL)
        deadline = time.monotonic() + 10
        while (left := below & set(processes())) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not left, [b" ".join(processes()[pid][1]) for pid in left if pid in processes()]


def test_ctrl_c_closes_the_telemetry_without_a_fault_and_records_the_stop(tmp_path):
    """Ctrl-C in the server's terminal reaches its whole process group (the emulator's
    child too). A subscriber then sees no new fault before the close (1012, uvicorn's
    restart code: the dashboard reconnects), the server ends with its children, and the
    record says "stopped". Before: the emulator ended first, every subscriber was sent a
    LINK_DOWN, and the record said nothing."""
    from .served import free_port

    port = free_port()
    env = {**os.environ, "ARMTWIN_ADMIN_TOKEN": ADMIN, "ARMTWIN_DATA_DIR": str(tmp_path)}
    with (tmp_path / "server.log").open("w") as log:
        server = subprocess.Popen(  # a terminal's foreground process group of its own
            [sys.executable, "-m", "server.cli", "serve", "--port", str(port), "--viser-port",
             str(free_port())], env=env, stdout=log, stderr=subprocess.STDOUT,
            start_new_session=True)
    try:
        deadline = time.monotonic() + 60
        while True:
            with contextlib.suppress(httpx.HTTPError):
                if httpx.get(f"http://127.0.0.1:{port}/api/v1/health", timeout=1
                             ).status_code == 200:
                    break
            assert time.monotonic() < deadline and server.poll() is None, "no server"
            time.sleep(0.2)
        below = descendants(server.pid)
        with connect(telemetry_url(port, ADMIN)) as ws:
            ws.send(json.dumps({"subscribe": ["faults"]}))
            assert json.loads(ws.recv(5))["topic"] == "hello"
            before = {f["code"] for f in json.loads(ws.recv(5))["data"]}
            os.killpg(server.pid, signal.SIGINT)
            seen = []
            with pytest.raises(ConnectionClosed) as closed:
                while True:
                    seen.append(json.loads(ws.recv(10)))
        raised = {f["code"] for m in seen if m["topic"] == "faults" for f in m["data"]}
        assert raised <= before, (raised - before, seen)
        assert closed.value.rcvd is not None and closed.value.rcvd.code == 1012
        assert server.wait(timeout=30) == 0
        deadline = time.monotonic() + 10  # a child notices within a second or two
        while (left := below & set(processes())) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not left, [b" ".join(processes()[pid][1]) for pid in left if pid in processes()]
    finally:
        if server.poll() is None:
            os.killpg(server.pid, signal.SIGKILL)
            server.wait()
    with contextlib.closing(sqlite3.connect(tmp_path / "twin.db")) as db:
        said = [m for (m,) in db.execute("SELECT message FROM events WHERE kind = 'server' "
                                         "ORDER BY id")]
    assert said[0].startswith("started") and said[-1] == "stopped", said
