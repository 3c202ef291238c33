"""Sparkplug B against a real broker (Debian's mosquitto, with a password file) and a real
`armtwin serve --mqtt-url`: births, report by exception, seq and bdSeq, rebirth, refused
commands, a broker restart, refused credentials and the primary host's STATE, read by a
paho-mqtt client as a plant's host application would."""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from pathlib import Path

import httpx
import paho.mqtt.client as mqtt
import pytest
from paho.mqtt.enums import CallbackAPIVersion

from server.api_client import SILENT_S
from server.sparkplug.node import ARM_METRICS, CELL_METRICS
from server.sparkplug.payload import BOOLEAN, Payload, add_metric, metric_value

from .broker import Broker
from .served import children, free_port, serve_for_tests, server_pid

ADMIN = "admin-token-for-the-sparkplug-tests-01"
GROUP, NODE = "line3", "cell-7"


class Host:
    """A host application's view: every message under the group, decoded, as it arrives."""

    def __init__(self, port: int, node: str = NODE) -> None:
        self.node = node
        self.messages: list[tuple[float, str, object]] = []
        self.lock = threading.Lock()
        self.client = mqtt.Client(CallbackAPIVersion.VERSION2, client_id=f"test-host-{node}")
        self.client.username_pw_set("host", "host-secret")
        self.client.on_message = self._message
        self.ready = threading.Event()
        self.client.on_subscribe = lambda *_: self.ready.set()
        self.client.on_connect = lambda c, *_: c.subscribe(f"spBv1.0/{GROUP}/#", 1)
        self.client.reconnect_delay_set(0.2, 1)  # (after a broker restart: paho reconnects)
        self.client.connect("127.0.0.1", port)
        self.client.loop_start()
        assert self.ready.wait(10)

    def _message(self, client, userdata, message) -> None:
        kind = message.topic.split("/")[2]
        if kind in ("STATE", "NCMD", "DCMD"):  # (its own, some not Sparkplug on purpose)
            return
        decoded = Payload.FromString(message.payload)
        with self.lock:
            self.messages.append((time.monotonic(), message.topic, decoded))

    def since(self, mark: int, topic: str | None = None) -> list:
        with self.lock:
            return [m for m in self.messages[mark:] if topic is None or m[1] == topic]

    def mark(self) -> int:
        with self.lock:
            return len(self.messages)

    def wait(self, mark: int, topic: str, test=lambda p: True, timeout: float = 15.0):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            found = [p for _, t, p in self.since(mark) if t == topic and test(p)]
            if found:
                return found[0]
            time.sleep(0.05)
        raise AssertionError(f"no {topic} in {timeout} s: "
                             f"{[t for _, t, _ in self.since(mark)][-10:]}")

    def command(self, payload: bytes, device: str | None = None) -> None:
        topic = f"spBv1.0/{GROUP}/{'DCMD' if device else 'NCMD'}/{self.node}" + (
            f"/{device}" if device else "")
        self.client.publish(topic, payload, qos=1).wait_for_publish(5)

    def close(self) -> None:
        self.client.loop_stop()
        self.client.disconnect()


def topic(kind: str, device: str | None = None, node: str = NODE) -> str:
    return f"spBv1.0/{GROUP}/{kind}/{node}" + (f"/{device}" if device else "")


def metrics(payload) -> dict:
    return {m.name: metric_value(m) for m in payload.metrics}


def rebirth() -> bytes:
    payload = Payload(timestamp=int(time.time() * 1000))
    add_metric(payload, "Node Control/Rebirth", BOOLEAN, True, payload.timestamp)
    return payload.SerializeToString()


@pytest.fixture(scope="module")
def cell(tmp_path_factory, broker):
    folder = tmp_path_factory.mktemp("sparkplug")
    credentials = folder / "mqtt.txt"
    credentials.write_text("cell\ncell-secret\n")
    host = Host(broker.port)
    for base, _, data in serve_for_tests(
            folder, ADMIN, "--mqtt-url", f"mqtt://127.0.0.1:{broker.port}",
            "--mqtt-credentials", str(credentials), "--sparkplug-group", GROUP,
            "--sparkplug-node", NODE):
        yield base, host, data
    host.close()


def api(base: str) -> httpx.Client:
    return httpx.Client(base_url=f"{base}/api/v1", headers={"Authorization": f"Bearer {ADMIN}"},
                        timeout=15)


def test_births_carry_every_metric_and_data_comes_by_exception_in_sequence(cell):
    base, host, _ = cell
    deadline = time.monotonic() + 30
    while True:  # once the node reads the server (its first birth may come before that)
        mark = host.mark()
        host.command(rebirth())  # (births are not retained: a host that comes later asks)
        born = host.wait(mark, topic("NBIRTH"))
        if metrics(born)["Server/Connected"]:
            break
        assert time.monotonic() < deadline
        time.sleep(0.5)
    arm = host.wait(mark, topic("DBIRTH", "arm"))
    line = host.wait(mark, topic("DBIRTH", "cell"))
    node = metrics(born)
    assert born.seq == 0 and node["Node Control/Rebirth"] is False
    assert node["Server/Connected"] is True and isinstance(node["bdSeq"], int)
    assert node["Properties/Software"].startswith("armtwin ")
    values = metrics(arm)
    assert set(values) == {m.name for m in ARM_METRICS}
    assert set(metrics(line)) == {m.name for m in CELL_METRICS}
    with api(base) as rest:
        state = rest.get("/twin/state").json()
        cell_state = rest.get("/cell").json()
        line_state = rest.get("/cell/line").json()
    for i in range(4):  # the arm at rest: its births' values are the twin's
        assert abs(values[f"Joints/j{i + 1}/Position"] - state["q"][i]) < 1e-3
    assert values["Lifecycle"] == state["lifecycle"] and values["E-Stop"] is False
    assert metrics(line)["Counts/Placed"] == cell_state["metrics"]["counts"]["placed"]
    assert metrics(line)["PackML/State"] == line_state["state"]
    with api(base) as rest:
        assets = {a["name"]: a for a in rest.get("/health/assets").json()}
    cup, pump, link = assets["cup"], assets["vacuum_pump"], assets["link"]
    assert metrics(line)["Health/Cup/Picks"] == cup["count"]
    assert metrics(line)["Health/Cup/Advisory"] == cup["advise"] == ""
    assert metrics(line)["Health/Pump/Hours On"] == pump["counters"]["hours_on"]
    assert metrics(line)["Health/Pump/Advisory"] == pump["advise"] == ""
    belt = assets["input_belt"]
    assert metrics(line)["Health/Belt/Hours Run"] == belt["counters"]["hours_run"]
    assert metrics(line)["Health/Belt/Advisory"] == belt["advise"] == ""
    assert metrics(line)["Health/Link/Advisory"] == link["advise"] == ""
    mark = host.mark()
    with api(base) as rest:
        assert rest.post("/motion/estop").status_code == 200
    stopped = host.wait(mark, topic("DDATA", "arm"), lambda p: metrics(p).get("E-Stop"))
    changed = metrics(stopped)
    assert changed["Alarms/Active"].split(",").count("ESTOP") == 1
    assert "Joints/j1/Position" not in changed  # by exception: the arm did not move
    aborted = host.wait(mark, topic("DDATA", "cell"),
                        lambda p: metrics(p).get("PackML/State") == "Aborted")
    assert metrics(aborted)["PackML/StateCurrent"] == 9
    with api(base) as rest:  # as it was: reset
        lease = rest.post("/lease").json()["id"]
        rest.headers["X-Lease"] = lease
        rest.post("/faults/ack")
        assert rest.post("/motion/reset").status_code == 200
        rest.delete(f"/lease/{lease}")
    host.wait(mark, topic("DDATA", "arm"), lambda p: metrics(p).get("E-Stop") is False)
    # seq: every message of the node after its NBIRTH, one more each, mod 256
    seqs = [p.seq for _, t, p in host.since(0) if t.startswith(f"spBv1.0/{GROUP}/")
            and t.split("/")[3] == NODE and "NDEATH" not in t and "CMD" not in t]
    start = max(i for i, s in enumerate(seqs) if s == 0)  # the last birth
    assert all((b - a) % 256 == 1 for a, b in zip(seqs[start:], seqs[start + 1:],
                                                   strict=False)), seqs[start:]


def test_bad_commands_are_refused_and_the_node_runs_on(cell):
    _, host, data = cell
    mark = host.mark()
    host.command(b"\xff\xfe not protobuf at all")
    other = Payload(timestamp=1)
    add_metric(other, "Joints/j1/Position", BOOLEAN, True, 1)
    host.command(other.SerializeToString())  # an NCMD that is not a rebirth
    host.command(rebirth(), device="arm")  # device commands are not taken
    host.command(rebirth())
    host.wait(mark, topic("NBIRTH"))  # still there, and answering
    log = ""
    deadline = time.monotonic() + 5
    while log.count("sparkplug: refused") < 3 and time.monotonic() < deadline:
        log = (data / "sparkplug.log").read_text()
        time.sleep(0.1)
    assert "not a Sparkplug B payload" in log and "only Node Control/Rebirth" in log
    assert "device commands are not taken" in log
    assert not [t for _, t, _ in host.since(mark) if "DEATH" in t]


def test_a_broker_restart_is_a_new_session_born_again_with_the_latest_values(cell, broker):
    base, host, _ = cell
    mark = host.mark()
    host.command(rebirth())
    before = metrics(host.wait(mark, topic("NBIRTH")))["bdSeq"]
    broker.stop()
    host.ready.clear()
    restarted = time.monotonic()
    broker.start()
    assert host.ready.wait(20)  # the host is back (and subscribed): births it missed it asks for
    deadline = time.monotonic() + 40
    while True:
        mark = host.mark()
        host.command(rebirth())
        try:
            born = host.wait(mark, topic("NBIRTH"), timeout=2)
            break
        except AssertionError:  # the node not connected again yet (paho backs off: 1, 2 s ...)
            assert time.monotonic() < deadline
    after = metrics(born)["bdSeq"]
    assert after == (before + 1) % 256
    arm = metrics(host.wait(mark, topic("DBIRTH", "arm")))
    with api(base) as rest:
        state = rest.get("/twin/state").json()
    assert abs(arm["Joints/j2/Position"] - state["q"][1]) < 1e-3  # the latest, not stale
    assert time.monotonic() - restarted < 40


def test_a_server_that_stops_answering_is_not_shown_live(cell):
    """A server that stops answering (a hang; here SIGSTOP) is a lost feed within the
    telemetry's longest silence (SILENT_S), not after the socket's keepalive (20-40 s of stale
    values shown as live): each device's DDEATH and Server/Connected false; nothing as DDATA
    until the server answers again and the devices are born again with the latest values."""
    base, host, _ = cell
    pid = server_pid(int(base.rsplit(":", 1)[1]))
    mark = host.mark()
    host.command(rebirth())  # (both devices born before the server stops)
    host.wait(mark, topic("DBIRTH", "cell"))
    mark = host.mark()
    os.kill(pid, signal.SIGSTOP)
    try:
        host.wait(mark, topic("DDEATH", "arm"), timeout=SILENT_S + 9)
        host.wait(mark, topic("DDEATH", "cell"), timeout=5)
        host.wait(mark, topic("NDATA"), lambda p: metrics(p).get("Server/Connected") is False, 5)
    finally:
        os.kill(pid, signal.SIGCONT)
    born = metrics(host.wait(mark, topic("DBIRTH", "arm"), timeout=30))
    with api(base) as rest:
        state = rest.get("/twin/state").json()
    assert abs(born["Joints/j2/Position"] - state["q"][1]) < 1e-3
    sent = [t for _, t, _ in host.since(mark)]
    death, birth = sent.index(topic("DDEATH", "arm")), sent.index(topic("DBIRTH", "arm"))
    assert death < birth and topic("DDATA", "arm") not in sent[death:birth], sent
    host.wait(mark, topic("NDATA"), lambda p: metrics(p).get("Server/Connected") is True, 10)


def test_a_gateway_that_dies_is_said_and_started_again(cell):
    """The edge node's process killed (a crash, the OOM killer): the broker sends its will,
    the record says so, and the server starts it again, born anew with the latest values."""
    base, host, _ = cell
    server = server_pid(int(base.rsplit(":", 1)[1]))
    (node,) = [pid for pid in children(server)
               if b"server.sparkplug" in Path(f"/proc/{pid}/cmdline").read_bytes()]
    mark = host.mark()
    host.command(rebirth())  # (born, its will set, before it dies)
    host.wait(mark, topic("DBIRTH", "cell"))
    mark = host.mark()
    os.kill(node, signal.SIGKILL)
    host.wait(mark, topic("NDEATH"))
    host.wait(mark, topic("NBIRTH"), timeout=30)
    arm = metrics(host.wait(mark, topic("DBIRTH", "arm")))
    with api(base) as rest:
        state = rest.get("/twin/state").json()
    assert abs(arm["Joints/j2/Position"] - state["q"][1]) < 1e-3
    ended = [e for e in said(base) if "the gateway ended (-9)" in e]
    assert ended and "started again in 1 s" in ended[-1], said(base)


def said(base: str) -> list[str]:
    """What the edge node said in the record (its events)."""
    with api(base) as rest:
        return [e["message"] for e in rest.get("/events", params={"limit": 200}).json()
                if e["kind"] == "sparkplug"]


def test_a_broker_not_there_yet_is_said_once_and_joined_when_it_comes(tmp_path):
    port = free_port()  # (nothing listens there yet)
    credentials = tmp_path / "mqtt.txt"
    credentials.write_text("cell\ncell-secret\n")
    for base, _, _ in serve_for_tests(
            tmp_path, ADMIN, "--mqtt-url", f"mqtt://127.0.0.1:{port}", "--mqtt-credentials",
            str(credentials), "--sparkplug-group", GROUP, "--sparkplug-node", "cell-6"):
        deadline = time.monotonic() + 20
        while not any("cannot be reached" in e for e in said(base)):
            assert time.monotonic() < deadline, said(base)
            time.sleep(0.2)
        time.sleep(3.5)  # (paho tries again after 1 s, then 2 s)
        assert sum("cannot be reached" in e for e in said(base)) == 1  # once a streak
        (tmp_path / "broker").mkdir()
        broker = Broker(tmp_path / "broker", port)
        host = Host(broker.port, node="cell-6")
        try:
            deadline = time.monotonic() + 40
            while True:  # (the node's next try: paho backs off 1, 2, 4 ... s)
                mark = host.mark()
                host.command(rebirth())
                try:
                    host.wait(mark, topic("DBIRTH", "arm", node="cell-6"), timeout=2)
                    break
                except AssertionError:
                    assert time.monotonic() < deadline, \
                        (broker.folder / "mosquitto.log").read_text()
            assert any("edge node line3/cell-6 connected" in e for e in said(base)), said(base)
        finally:
            host.close()
            broker.stop()


def test_refused_credentials_are_said_and_retried(tmp_path, broker):
    credentials = tmp_path / "mqtt.txt"
    credentials.write_text("cell\nnot-the-password\n")
    for base, _, _ in serve_for_tests(
            tmp_path, ADMIN, "--mqtt-url", f"mqtt://127.0.0.1:{broker.port}",
            "--mqtt-credentials", str(credentials), "--sparkplug-node", "cell-8"):
        deadline = time.monotonic() + 20
        while True:
            events = said(base)
            if any("refused the connection" in e for e in events):
                break
            assert time.monotonic() < deadline, events
            time.sleep(0.2)
        assert sum("refused" in e for e in events) == 1  # once a streak, not every retry
        assert "not authorized" in " ".join(events).lower()


def test_births_wait_for_the_primary_host_and_its_offline_ends_the_session(tmp_path, broker):
    credentials = tmp_path / "mqtt.txt"
    credentials.write_text("cell\ncell-secret\n")
    node = "cell-9"  # (not the module's node, which is still connected)
    host = Host(broker.port, node)
    state = "spBv1.0/STATE/scada"

    def say(online: bool) -> None:
        host.client.publish(state, json.dumps({"online": online, "timestamp": 1}), qos=1,
                            retain=True).wait_for_publish(5)

    say(False)
    try:
        for _, _, _ in serve_for_tests(
                tmp_path, ADMIN, "--mqtt-url", f"mqtt://127.0.0.1:{broker.port}",
                "--mqtt-credentials", str(credentials), "--sparkplug-group", GROUP,
                "--sparkplug-node", node, "--sparkplug-primary-host", "scada"):
            mark = host.mark()
            time.sleep(3.0)  # connected, and waiting: no birth while the host is offline
            assert not host.since(mark, topic("NBIRTH", node=node))
            say(True)
            born = metrics(host.wait(mark, topic("NBIRTH", node=node)))
            mark = host.mark()
            say(False)
            death = metrics(host.wait(mark, topic("NDEATH", node=node)))
            assert death["bdSeq"] == born["bdSeq"]
            mark = host.mark()
            say(True)  # it connects again and is born when the host is back
            assert metrics(host.wait(mark, topic("NBIRTH", node=node)))["bdSeq"] != born["bdSeq"]
    finally:
        host.client.publish(state, b"", retain=True).wait_for_publish(5)  # (cleared)
        host.close()


def test_a_bad_mqtt_setting_is_refused_before_anything_starts(tmp_path):
    from server.settings import Settings
    from twin.errors import InvalidInput

    for flags, named in ((["--mqtt-url", "http://broker"], "mqtt_url"),
                         (["--mqtt-url", "mqtt://"], "mqtt_url"),
                         (["--sparkplug-node", "cell/1"], "sparkplug_node"),
                         (["--sparkplug-group", "a+b"], "sparkplug_group"),
                         (["--mqtt-credentials", str(tmp_path / "none")], "mqtt_credentials")):
        with pytest.raises(InvalidInput, match=named):
            Settings.load(flags, environ={})
    assert Settings.load(["--mqtt-url", "mqtts://broker.plant:8883"], environ={}).mqtt_url
