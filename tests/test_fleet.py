"""`armtwin fleet` against a real broker (Debian's mosquitto): a real `armtwin serve
--mqtt-url` cell and small Sparkplug B edge nodes of the test's own, read through the fleet's
API and its page in Chromium. A node is online from its birth to the death of that session;
what the host did not see born, or saw skip a seq, is not shown live and is asked for a
rebirth; the host's STATE is retained, its will the offline one."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import threading
import time

import httpx
import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion
from playwright.sync_api import expect
from websockets.exceptions import InvalidStatus
from websockets.sync.client import connect

from server.sparkplug.payload import BOOLEAN, DOUBLE, INT64, STRING, Payload, add_metric

from .broker import Broker
from .browser import chromium
from .served import free_port, serve_for_tests

ADMIN = "admin-token-for-the-fleet-tests-0001"
HOST_ID = "fleet-test"


class SimNode:
    """A Sparkplug edge node of the test's own: it sends what it is told, with the seq it is
    told, and keeps the commands it gets."""

    def __init__(self, port: int, group: str, node: str) -> None:
        self.group, self.node, self.seq = group, node, 0
        self.commands: list[str] = []
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"sim-{group}-{node}")
        self.client.username_pw_set("cell", "cell-secret")
        ready = threading.Event()
        self.client.on_subscribe = lambda *_: ready.set()
        self.client.on_connect = lambda c, *_: c.subscribe(
            f"spBv1.0/{group}/NCMD/{node}", 1)
        self.client.on_message = lambda c, u, m: self.commands.append(
            next(x.name for x in Payload.FromString(m.payload).metrics))
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()
        assert ready.wait(10)

    def send(self, kind: str, metrics: dict[str, object], device: str | None = None,
             seq: int | None = None) -> None:
        payload = Payload(timestamp=int(time.time() * 1000))
        if kind != "NDEATH":
            payload.seq = self.seq if seq is None else seq
            self.seq = (payload.seq + 1) % 256
        for name, value in metrics.items():
            kind_of = {bool: BOOLEAN, int: INT64, float: DOUBLE, str: STRING}[type(value)]
            add_metric(payload, name, kind_of, value, payload.timestamp)
        topic = f"spBv1.0/{self.group}/{kind}/{self.node}" + (f"/{device}" if device else "")
        self.client.publish(topic, payload.SerializeToString(), qos=1).wait_for_publish(5)

    def birth(self, bdseq: int, picks: float = 1.0) -> None:
        self.seq = 0
        self.send("NBIRTH", {"bdSeq": bdseq, "Server/Connected": True,
                             "Properties/Dashboard": f"http://{self.node}.plant:8080/"})
        self.send("DBIRTH", {"Run State": "running", "Picks per Minute": picks,
                             "PackML/State": "Execute"}, "cell")
        self.send("DBIRTH", {"Alarms/Active": "", "E-Stop": False}, "arm")

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


def start_fleet(folder, broker, host_id: str = HOST_ID, *extra: str, token: str | None = None
                ) -> tuple[str, subprocess.Popen]:
    """`armtwin fleet` on a free port, once its broker session is up: (base URL, process)."""
    credentials = folder / "mqtt.txt"
    credentials.write_text("host\nhost-secret\n")
    port = free_port()
    with (folder / "fleet.log").open("w") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "fleet", "--mqtt-url",
             f"mqtt://127.0.0.1:{broker.port}", "--mqtt-credentials", str(credentials),
             "--host-id", host_id, "--port", str(port), *extra], stdout=log,
            stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 30
    while True:
        try:
            if httpx.get(f"{base}/api/fleet", params={"token": token} if token else {},
                         timeout=1).json()["connected"]:
                return base, process
        except httpx.HTTPError:
            pass
        assert process.poll() is None and time.monotonic() < deadline, \
            (folder / "fleet.log").read_text()
        time.sleep(0.1)


@pytest.fixture(scope="module")
def fleet(tmp_path_factory, broker):
    folder = tmp_path_factory.mktemp("fleet")
    base, process = start_fleet(folder, broker)
    yield base, process, folder
    if process.poll() is None:
        process.terminate()
        process.wait(timeout=10)


def node_of(base: str, group: str, node: str) -> dict | None:
    nodes = httpx.get(f"{base}/api/fleet", timeout=5).json()["nodes"]
    return next((n for n in nodes if (n["group"], n["node"]) == (group, node)), None)


def until(base: str, group: str, node: str, test, timeout: float = 15.0) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        found = node_of(base, group, node)
        if found is not None and test(found):
            return found
        assert time.monotonic() < deadline, found
        time.sleep(0.05)


def test_a_real_cell_is_online_with_its_dashboard_and_offline_at_its_end(tmp_path, broker,
                                                                          fleet):
    base, _, _ = fleet
    credentials = tmp_path / "mqtt.txt"
    credentials.write_text("cell\ncell-secret\n")
    for cell, _, _ in serve_for_tests(
            tmp_path, ADMIN, "--mqtt-url", f"mqtt://127.0.0.1:{broker.port}",
            "--mqtt-credentials", str(credentials), "--sparkplug-group", "line1",
            "--sparkplug-node", "cell-a"):
        seen = until(base, "line1", "cell-a", lambda n: n["live"], timeout=30)
        assert seen["online"] and seen["stale"] == []
        assert seen["dashboard"] == f"{cell}/" and seen["software"].startswith("armtwin ")
        with httpx.Client(base_url=f"{cell}/api/v1", timeout=10,
                          headers={"Authorization": f"Bearer {ADMIN}"}) as rest:
            state = rest.get("/cell").json()
            assert seen["run_state"] == state["run_state"]
            assert seen["placed"] == state["metrics"]["counts"]["placed"]
            assert rest.post("/motion/estop").status_code == 200
        stopped = until(base, "line1", "cell-a", lambda n: n["e_stop"] is True)
        assert "ESTOP" in stopped["alarms"].split(",")
    gone = until(base, "line1", "cell-a", lambda n: not n["online"])  # its NDEATH at the end
    assert not gone["live"] and set(gone["stale"]) == {"run_state", "phase", "mode", "packml",
                                                       "picks_per_minute", "placed", "oee",
                                                       "alarms", "e_stop", "link",
                                                       "lifecycle"}


def test_only_its_own_sessions_death_ends_a_node_and_a_seq_gap_is_reborn(broker, fleet):
    base, _, _ = fleet
    sim = SimNode(broker.port, "line2", "sim-1")
    try:
        sim.birth(bdseq=3)
        until(base, "line2", "sim-1", lambda n: n["live"])
        sim.send("NDEATH", {"bdSeq": 2})  # an older session's will, delivered late
        sim.send("DDATA", {"Picks per Minute": 7.5}, "cell")
        seen = until(base, "line2", "sim-1", lambda n: n["picks_per_minute"] == 7.5)
        assert seen["online"] and seen["live"]
        sim.send("DDATA", {"Picks per Minute": 9.0}, "cell", seq=sim.seq + 3)  # lost messages
        skipped = until(base, "line2", "sim-1", lambda n: not n["live"])
        assert skipped["online"] and skipped["picks_per_minute"] == 7.5  # (not the gap's)
        deadline = time.monotonic() + 5
        while "Node Control/Rebirth" not in sim.commands:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        sim.birth(bdseq=3, picks=9.0)
        until(base, "line2", "sim-1", lambda n: n["live"] and n["picks_per_minute"] == 9.0)
        sim.send("DDEATH", {}, "cell")  # its server's telemetry lost: the cell's values stale
        dead = until(base, "line2", "sim-1", lambda n: "run_state" in n["stale"])
        assert "alarms" not in dead["stale"] and not dead["live"]
        sim.send("NDEATH", {"bdSeq": 3})
        until(base, "line2", "sim-1", lambda n: not n["online"])
    finally:
        sim.close()


def test_a_node_never_seen_born_is_asked_and_shown_stale_till_then(broker, fleet):
    base, _, _ = fleet
    sim = SimNode(broker.port, "line2", "sim-2")
    try:
        sim.seq = 17
        sim.send("DDATA", {"Picks per Minute": 3.0}, "cell")  # (born before the host came)
        deadline = time.monotonic() + 5
        while "Node Control/Rebirth" not in sim.commands:
            assert time.monotonic() < deadline
            time.sleep(0.05)
        seen = node_of(base, "line2", "sim-2")
        assert seen is not None and not seen["live"] and seen["picks_per_minute"] is None
        sim.client.publish("spBv1.0/line2/DDATA/sim-2/cell", b"\xff\xfe junk", qos=1
                           ).wait_for_publish(5)
        sim.birth(bdseq=0)
        until(base, "line2", "sim-2", lambda n: n["live"])
        counters = httpx.get(f"{base}/api/fleet").json()["counters"]
        assert counters["bad_messages"] >= 1 and counters["rebirths_asked"] >= 1
    finally:
        sim.close()


def test_the_page_shows_live_cells_and_greys_a_dead_one(broker, fleet):
    base, _, _ = fleet
    sim = SimNode(broker.port, "line4", "sim-3")
    try:
        sim.birth(bdseq=5, picks=12.25)
        for browser in chromium():
            page = browser.new_page()
            page.goto(f"{base}/")
            row = page.locator('tr[data-cell="line4/sim-3"]')
            expect(row).to_have_attribute("data-state", "live", timeout=10000)
            expect(row).to_contain_text("12.3")
            expect(row.locator("a")).to_have_attribute("href", "http://sim-3.plant:8080/")
            sim.send("NDEATH", {"bdSeq": 5})
            expect(row).to_have_attribute("data-state", "offline", timeout=5000)
            expect(row).to_contain_text("offline since")
            page.close()
    finally:
        sim.close()


def test_the_host_says_its_state_retained_and_its_will_says_offline(broker, fleet):
    _, process, _ = fleet
    states: list[dict] = []
    watcher = mqtt.Client(CallbackAPIVersion.VERSION2, client_id="state-watcher")
    watcher.username_pw_set("host", "host-secret")
    watcher.on_connect = lambda c, *_: c.subscribe(f"spBv1.0/STATE/{HOST_ID}", 1)
    watcher.on_message = lambda c, u, m: states.append(json.loads(m.payload))
    watcher.connect("127.0.0.1", broker.port)
    watcher.loop_start()
    try:
        deadline = time.monotonic() + 10
        while not states:  # retained: a client that comes later reads it at once
            assert time.monotonic() < deadline
            time.sleep(0.05)
        assert states[0]["online"] is True
        process.send_signal(signal.SIGKILL)  # (the fleet's last test: no goodbye of its own)
        process.wait(timeout=10)
        while len(states) < 2:  # the broker sends the will after the keepalive's 1.5x
            assert time.monotonic() < deadline + 20
            time.sleep(0.05)
        assert states[1] == {"online": False, "timestamp": states[0]["timestamp"]}
    finally:
        watcher.loop_stop()
        watcher.disconnect()


def test_the_fleet_stops_at_sigterm_with_pages_open_and_gone(tmp_path, broker):
    """A quiet fleet (nothing changing, so nothing sent) hears a page that left and ends at
    SIGTERM with one still open: its push loop waited on a timer alone, so a left page's
    handler lived on and the server's stop waited on it for ever."""
    base, process = start_fleet(tmp_path, broker, "fleet-stops")
    try:
        url = base.replace("http", "ws") + "/api/fleet/ws"
        with connect(url) as left:
            json.loads(left.recv(timeout=5))
        kept = connect(url)
        json.loads(kept.recv(timeout=5))
        process.terminate()
        # (ended, by the signal uvicorn raises again after its graceful stop)
        assert process.wait(timeout=10) in (0, -signal.SIGTERM)
        assert "lost" not in (tmp_path / "fleet.log").read_text()  # (its own stop is not)
        kept.close()
    finally:
        process.kill()
        process.wait(timeout=10)


def test_a_broker_not_there_yet_is_said_once_and_joined_when_it_comes(tmp_path):
    port = free_port()  # (nothing listens there yet)
    (tmp_path / "mqtt.txt").write_text("host\nhost-secret\n")
    api = free_port()
    with (tmp_path / "fleet.log").open("w") as log:
        process = subprocess.Popen(
            [sys.executable, "-m", "server.cli", "fleet", "--mqtt-url", f"mqtt://127.0.0.1:{port}",
             "--mqtt-credentials", str(tmp_path / "mqtt.txt"), "--port", str(api)],
            stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + 20
        while "cannot be reached" not in (tmp_path / "fleet.log").read_text():
            assert process.poll() is None and time.monotonic() < deadline
            time.sleep(0.1)
        time.sleep(3.5)  # (paho tries again after 1 s, then 2 s)
        said = (tmp_path / "fleet.log").read_text()
        assert said.count("cannot be reached") == 1, said  # once a streak
        fleet = httpx.get(f"http://127.0.0.1:{api}/api/fleet", timeout=5).json()
        assert not fleet["connected"] and fleet["counters"]["unreachable"] >= 2
        (tmp_path / "broker").mkdir()
        broker = Broker(tmp_path / "broker", port)
        try:
            deadline = time.monotonic() + 40  # (its next try: backing off 1, 2, 4 ... s)
            while not httpx.get(f"http://127.0.0.1:{api}/api/fleet", timeout=5).json()[
                    "connected"]:
                assert time.monotonic() < deadline, (tmp_path / "fleet.log").read_text()
                time.sleep(0.2)
        finally:
            broker.stop()
    finally:
        process.terminate()
        process.wait(timeout=10)


def test_with_a_token_the_page_its_api_and_feed_want_it(tmp_path, broker):
    """--token-file: the page, /api/fleet and its feed answer only with the token (its code
    and style are public: no fleet data in them); the page passes its own on to the feed."""
    token = "fleet-page-token-0123456789"
    (tmp_path / "token.txt").write_text(token + "\n")
    base, process = start_fleet(tmp_path, broker, "fleet-signed", "--token-file",
                                str(tmp_path / "token.txt"), token=token)
    try:
        for path in ("/", "/api/fleet", "/api/fleet?token=wrong-token-0123456789"):
            refused = httpx.get(base + path, timeout=5)
            assert refused.status_code == 401 and "token" in refused.json()["detail"], path
        assert httpx.get(f"{base}/api/fleet", headers={"Authorization": f"Bearer {token}"},
                         timeout=5).json()["connected"]
        assert httpx.get(f"{base}/fleet.js", timeout=5).status_code == 200
        url = base.replace("http", "ws") + "/api/fleet/ws"
        with pytest.raises(InvalidStatus):
            connect(url).close()
        with connect(f"{url}?token={token}") as feed:
            assert json.loads(feed.recv(timeout=5))["host"] == "fleet-signed"
        for browser in chromium():
            page = browser.new_page()
            page.goto(f"{base}/?token={token}")
            expect(page.locator("#broker")).to_have_text("connected", timeout=10_000)
            expect(page.locator("#offline")).to_be_hidden()
    finally:
        process.terminate()
        process.wait(timeout=10)


def test_bad_fleet_arguments_are_refused(broker):
    for args, said in ((["--host-id", "a/b"], "--host-id"),
                       (["--mqtt-credentials", "/nonexistent/file"], "nonexistent")):
        done = subprocess.run([sys.executable, "-m", "server.cli", "fleet", "--mqtt-url",
                               f"mqtt://127.0.0.1:{broker.port}", *args],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and said in done.stderr
    done = subprocess.run([sys.executable, "-m", "server.cli", "fleet", "--mqtt-url",
                           "http://broker"], capture_output=True, text=True, timeout=60)
    assert done.returncode == 2 and "mqtt://HOST" in done.stderr
    for args, said in ((["--host", "0.0.0.0"], "--token-file"),
                       (["--token-file", "/nonexistent/token"], "nonexistent"),
                       (["--token-file", "/dev/null"], "at least 16")):
        done = subprocess.run([sys.executable, "-m", "server.cli", "fleet", "--mqtt-url",
                               f"mqtt://127.0.0.1:{broker.port}", *args],
                              capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and said in done.stderr, (args, done.stderr)
