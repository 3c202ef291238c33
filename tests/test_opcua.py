"""OPC UA against a real `armtwin serve --opcua-port` (the gateway's process, the
OPC Foundation's nodesets), read and called by asyncua's client as a PLC's would."""

from __future__ import annotations

import asyncio
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import time
from datetime import UTC, datetime

import httpx
import pytest
from asyncua import Client, Server, ua
from asyncua.crypto.cert_gen import setup_self_signed_certificate
from asyncua.crypto.security_policies import SecurityPolicyBasic256Sha256
from cryptography.x509.oid import ExtendedKeyUsageOID

from server.api_client import SILENT_S
from server.opcua.alarms import EVENT_SEVERITY, Alarms
from server.opcua.gateway import policies
from server.opcua.space import Space
from server.settings import Settings
from twin.cell.packml import Shifts
from twin.errors import InvalidInput

from .served import children, free_port, serve_for_tests, server_pid

ADMIN = "admin-token-for-the-opcua-tests-0123"
ARMTWIN = "urn:armtwin"
ROBOTICS = "http://opcfoundation.org/UA/Robotics/"
DI = "http://opcfoundation.org/UA/DI/"
logging.getLogger("asyncua").setLevel(logging.ERROR)  # (its client warns of the policy None)


def client(base: str, token: str = ADMIN) -> httpx.Client:
    return httpx.Client(base_url=f"{base}/api/v1", headers={"Authorization": f"Bearer {token}"},
                        timeout=15)


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    port = free_port()
    for base, api_port, data in serve_for_tests(tmp_path_factory.mktemp("opcua"), ADMIN,
                                                "--opcua-port", str(port)):
        url = f"opc.tcp://127.0.0.1:{port}/armtwin"
        deadline = time.monotonic() + 90  # (the nodesets' import: seconds)
        while not asyncio.run(_answers(url)):
            assert time.monotonic() < deadline, (data / "opcua.log").read_text()[-3000:]
            time.sleep(0.5)
        with client(base) as admin:
            tokens = {role: admin.post("/tokens", json={"name": f"plc-{role}", "role": role})
                      .json()["token"] for role in ("viewer", "operator")}
        yield base, url, tokens, api_port, data


async def _answers(url: str) -> bool:
    try:
        async with _session(url, "admin", ADMIN):
            return True
    except (TimeoutError, OSError, ua.UaError):
        return False


def _session(url: str, user: str | None, password: str | None) -> Client:
    session = Client(url, timeout=10)
    if user is not None:
        session.set_user(user)
    if password is not None:
        session.set_password(password)
    return session


async def _node(session: Client, ident: str):
    return session.get_node(ua.NodeId(ident, await session.get_namespace_index(ARMTWIN)))


def test_the_arm_is_a_robotics_motion_device_whose_axes_read_the_twin(served):
    base, url, tokens, _, _ = served

    async def read():
        async with _session(url, "plc-viewer", tokens["viewer"]) as session:
            rob = await session.get_namespace_index(ROBOTICS)
            di = await session.get_namespace_index(DI)
            device_set = await session.nodes.objects.get_child(f"{di}:DeviceSet")
            system = await device_set.get_child(f"{(await session.get_namespace_index(ARMTWIN))}"
                                                f":armtwin")
            system_type = await system.read_type_definition()
            assert (await session.get_node(system_type).read_browse_name()).Name == \
                "MotionDeviceSystemType"
            arm = await _node(session, "arm")
            category = await (await arm.get_child(f"{rob}:MotionDeviceCategory")).read_value()
            names = sorted([(await n.read_browse_name()).Name for n in await (
                await arm.get_child(f"{rob}:Axes")).get_children()])
            trains = sorted([(await n.read_browse_name()).Name for n in await (
                await arm.get_child(f"{rob}:PowerTrains")).get_children()])
            placeholders = [(await n.read_browse_name()).Name for n in await arm.get_children()
                            if (await n.read_browse_name()).Name.startswith("<")]
            axes, units = [], None
            for joint in ("j1", "j2", "j3", "j4"):
                position = await _node(session, f"arm.Axes.{joint}.ParameterSet.ActualPosition")
                speed = await _node(session, f"arm.Axes.{joint}.ParameterSet.ActualSpeed")
                axes.append((await position.read_data_value(), await speed.read_data_value()))
                units = await (await position.get_child("0:EngineeringUnits")).read_value()
                profile = await (await _node(session, f"arm.Axes.{joint}")).get_child(
                    f"{rob}:MotionProfile")
                assert await profile.read_value() == 1  # ROTARY
            mode = await _node(session, "safety.ParameterSet.OperationalMode")
            return category, names, trains, placeholders, axes, units, \
                await mode.read_value()

    category, names, trains, placeholders, axes, units, mode = asyncio.run(read())
    assert category == 1  # ARTICULATED_ROBOT
    assert names == ["j1", "j2", "j3", "j4"] and placeholders == []
    assert trains == ["pt_j1", "pt_j2", "pt_j3", "pt_j4"]
    assert units.DisplayName.Text == "rad" and units.UnitId == 4405297  # UNECE C81
    with client(base, tokens["viewer"]) as viewer:
        state = viewer.get("/twin/state").json()
        assert viewer.get("/mode").json()["mode"] == "manual"
    assert mode == 1  # MANUAL_REDUCED_SPEED
    now = datetime.now(UTC)
    for (position, speed), q, qd in zip(axes, state["q"], state["qd"], strict=True):
        assert position.StatusCode.is_good() and speed.StatusCode.is_good()
        assert math.isclose(position.Value.Value, q, abs_tol=1e-6)  # (the arm at rest)
        assert math.isclose(speed.Value.Value, qd, abs_tol=1e-3)
        assert abs((now - position.SourceTimestamp).total_seconds()) < 1.0  # live, >= 10 Hz


def test_values_arrive_at_the_telemetry_rate_with_source_timestamps(served):
    _, url, tokens, _, _ = served

    async def sample():
        async with _session(url, "plc-viewer", tokens["viewer"]) as session:
            node = await _node(session, "arm.Axes.j1.ParameterSet.ActualPosition")
            stamps = set()
            end = time.monotonic() + 2.0
            while time.monotonic() < end:
                stamps.add((await node.read_data_value()).SourceTimestamp)
                await asyncio.sleep(0.02)
            return stamps

    stamps = sorted(asyncio.run(sample()))
    assert len(stamps) >= 20, len(stamps)  # >= 10 Hz over 2 s
    assert (stamps[-1] - stamps[0]).total_seconds() > 1.5


def test_methods_run_as_their_caller_with_the_lease_as_over_rest(served):
    base, url, tokens, _, _ = served

    async def call(user: str, token: str, name: str, *args):
        async with _session(url, user, token) as session:
            cell = await _node(session, "Cell")
            own = await session.get_namespace_index(ARMTWIN)
            try:
                return await cell.call_method(f"{own}:{name}", *args)
            except ua.UaStatusCodeError as error:
                return type(error).__name__

    async def as_operator():
        async with _session(url, "plc-operator", tokens["operator"]) as session:
            cell = await _node(session, "Cell")
            own = await session.get_namespace_index(ARMTWIN)
            results = {}
            for name in ("StartCell", "TakeControl", "StopCell", "AcknowledgeAll",
                         "RenewControl"):
                try:
                    args = (False,) if name == "TakeControl" else ()
                    results.setdefault(name, []).append(
                        await cell.call_method(f"{own}:{name}", *args))
                except ua.UaStatusCodeError as error:
                    results.setdefault(name, []).append(type(error).__name__)
                if name == "TakeControl":
                    with client(base, tokens["viewer"]) as viewer:
                        results["holder"] = viewer.get("/lease").json()
            results["ReleaseControl"] = await cell.call_method(f"{own}:ReleaseControl")
            return results

    assert asyncio.run(call("plc-viewer", tokens["viewer"], "StartCell")) == \
        "BadUserAccessDenied"  # a viewer's REST answer: 403
    assert asyncio.run(call("plc-viewer", tokens["viewer"], "TakeControl", False)) == \
        "BadUserAccessDenied"
    results = asyncio.run(as_operator())
    assert results["StartCell"][0] == "BadInvalidState"  # no lease yet: REST's 409
    lease = results["TakeControl"][0]
    assert isinstance(lease, str) and len(lease) > 8
    assert results["holder"]["holder"] == "plc-operator", results["holder"]
    assert results["StopCell"][0] in (None, [])
    assert results["AcknowledgeAll"][0] in (None, [])
    assert results["RenewControl"][0] in (None, [])
    with client(base, tokens["viewer"]) as viewer:
        assert viewer.get("/lease").json().get("holder") is None  # released
    with client(base, ADMIN) as admin:  # each call is the operator's own, in the record
        events = admin.get("/events", params={"limit": 200}).json()
        assert any("plc-operator" in str(e) for e in events)


def test_a_lease_held_elsewhere_is_taken_only_by_an_admin_with_takeover(served):
    base, url, tokens, _, _ = served
    with client(base, tokens["operator"]) as operator:
        held = operator.post("/lease").json()["id"]  # the operator's page has it

    async def take():
        async with _session(url, "admin", ADMIN) as session:  # the admin's PLC
            cell = await _node(session, "Cell")
            own = await session.get_namespace_index(ARMTWIN)
            said = []
            for takeover in (False, "yes", True):
                try:
                    said.append(await cell.call_method(f"{own}:TakeControl", takeover))
                except ua.UaStatusCodeError as error:
                    said.append(type(error).__name__)
            await cell.call_method(f"{own}:ReleaseControl")
            return said

    refused, wrong, taken = asyncio.run(take())
    assert (refused, wrong) == ("BadInvalidState", "BadInvalidArgument")  # 409; not a Boolean
    assert isinstance(taken, str) and taken != held
    with client(base, tokens["operator"]) as operator:  # taken from the operator: gone
        assert operator.put(f"/lease/{held}").status_code in (404, 409)


def test_a_job_is_submitted_as_over_rest_and_a_bad_one_refused_storing_nothing(served):
    base, url, tokens, _, _ = served

    async def submit(*jobs: str | int):
        async with _session(url, "plc-operator", tokens["operator"]) as session:
            cell = await _node(session, "Cell")
            own = await session.get_namespace_index(ARMTWIN)
            said = []
            for job in jobs:
                try:
                    said.append(await cell.call_method(f"{own}:SubmitJob", job))
                except ua.UaStatusCodeError as error:
                    said.append(type(error).__name__)
            return said

    good = json.dumps({"id": "PLC-1", "pieces": [{"id": 501, "kind": "blank"}]})
    bad, worse = json.dumps({"id": "PLC 2", "pieces": []}), "{not json"
    stored, refused, broken, again, number = asyncio.run(submit(good, bad, worse, good, 7))
    assert json.loads(stored)["id"] == "PLC-1"
    assert json.loads(stored)["pieces"][0]["status"] == "pending"
    assert (refused, broken, again, number) == (  # 422, not JSON, 409 (a second), not a String
        "BadInvalidArgument", "BadInvalidArgument", "BadInvalidState", "BadInvalidArgument")
    with client(base, tokens["viewer"]) as viewer:
        assert viewer.get("/cell/jobs").json() == ["PLC-1"]


def test_the_operating_mode_follows_the_twin(served):
    base, url, tokens, _, _ = served
    with client(base, tokens["operator"]) as operator:
        lease = operator.post("/lease").json()["id"]
        operator.headers["X-Lease"] = lease
        assert operator.put("/mode", json={"mode": "auto"}).status_code == 200

        async def mode():
            async with _session(url, "plc-viewer", tokens["viewer"]) as session:
                node = await _node(session, "safety.ParameterSet.OperationalMode")
                cell_mode = await _node(session, "Cell.Mode")
                end = time.monotonic() + 5
                while time.monotonic() < end:
                    if await node.read_value() == 3 and await cell_mode.read_value() == "auto":
                        return True
                    await asyncio.sleep(0.1)
                return False

        try:
            assert asyncio.run(mode())  # AUTOMATIC
        finally:
            assert operator.put("/mode", json={"mode": "manual"}).status_code == 200
            operator.delete(f"/lease/{lease}")


class Collected:
    """An event subscription's handler: the events as they arrive."""

    def __init__(self) -> None:
        self.events: list = []

    def event_notification(self, event) -> None:
        self.events.append(event)


async def _until(collected: Collected, test, what: str, timeout: float = 10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        found = [e for e in collected.events if test(e)]
        if found:
            return found[-1]
        await asyncio.sleep(0.05)
    raise AssertionError(f"no event {what} in {len(collected.events)}: {collected.events[-3:]}")


def _field(event, name: str):
    return getattr(event, name, None)


def test_faults_are_alarms_acknowledged_over_opcua_as_their_caller(served):
    """An e-stop is an AlarmConditionType condition on the Server object; Acknowledge is the
    operator's own POST /faults/{id}/ack; a viewer, a stale EventId and a second Acknowledge
    are refused; ConditionRefresh sends it again; the record's events arrive as events."""
    base, url, tokens, _, _ = served
    acknowledge = ua.NodeId(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge)

    def post(path: str, token: str = ADMIN) -> httpx.Response:
        with client(base, token) as api:
            return api.post(path)

    def faults() -> list:
        with client(base) as api:
            return api.get("/faults").json()

    async def run():
        async with _session(url, "plc-operator", tokens["operator"]) as session, \
                _session(url, "plc-viewer", tokens["viewer"]) as watcher:
            alarms, record = Collected(), Collected()
            subscription = await session.create_subscription(20, alarms)
            await subscription.subscribe_events(session.nodes.server,
                                                ua.ObjectIds.AlarmConditionType, queuesize=100)
            await (await session.create_subscription(20, record)).subscribe_events(
                session.nodes.server, ua.ObjectIds.BaseEventType, queuesize=100)
            assert (await asyncio.to_thread(post, "/motion/estop")).status_code == 200
            raised = await _until(alarms, lambda e: e.ConditionName == "ESTOP" and
                                  _field(e, "ActiveState/Id"), "ESTOP active")
            result = {"raised": raised, "faults": await asyncio.to_thread(faults)}
            condition = session.get_node(raised.NodeId)
            viewed = watcher.get_node(raised.NodeId)
            event_id = ua.Variant(raised.EventId, ua.VariantType.ByteString)
            for name, node, args in (
                    ("viewer", viewed, (event_id, ua.LocalizedText("no"))),
                    ("stale", condition, (ua.Variant(b"not-its-event", ua.VariantType.ByteString),
                                          ua.LocalizedText("no")))):
                try:
                    await node.call_method(acknowledge, *args)
                    result[name] = "done"
                except ua.UaStatusCodeError as error:
                    result[name] = type(error).__name__
            result["unacked"] = await asyncio.to_thread(faults)
            await condition.call_method(acknowledge, event_id,
                                        ua.LocalizedText("line 3 checked the guard"))
            result["acked"] = await _until(alarms, lambda e: e.ConditionName == "ESTOP" and
                                           _field(e, "AckedState/Id"), "ESTOP acknowledged")
            try:
                await condition.call_method(acknowledge, ua.Variant(
                    result["acked"].EventId, ua.VariantType.ByteString), ua.LocalizedText(""))
                result["again"] = "done"
            except ua.UaStatusCodeError as error:
                result["again"] = type(error).__name__
            before = len(alarms.events)
            await session.nodes.server.call_method(
                ua.NodeId(ua.ObjectIds.ConditionType_ConditionRefresh),
                ua.Variant(subscription.subscription_id, ua.VariantType.UInt32))
            result["refreshed"] = await _until(
                alarms, lambda e: alarms.events.index(e) >= before and
                e.ConditionName == "ESTOP", "ESTOP refreshed")
            result["record"] = await _until(record, lambda e: "estop" in e.Message.Text and
                                            e.Message.Text.startswith("lifecycle"),
                                            "the e-stop's lifecycle event")
            with client(base) as api:  # as it was: reset
                lease = api.post("/lease").json()["id"]
                api.headers["X-Lease"] = lease
                api.post("/faults/ack")
                result["reset"] = api.post("/motion/reset").status_code
                api.delete(f"/lease/{lease}")
            result["gone"] = await _until(alarms, lambda e: e.ConditionName == "ESTOP" and
                                          not e.Retain, "ESTOP reset, not retained")
            return result

    result = asyncio.run(run())
    raised, estop = result["raised"], next(f for f in result["faults"] if f["code"] == "ESTOP")
    assert raised.Severity == 900 and estop["severity"] == "critical"  # the catalogue's
    assert raised.Retain and not _field(raised, "AckedState/Id")
    assert raised.Message.Text == estop["message"] and raised.SourceName == estop["source"]
    assert abs(raised.Time.timestamp() - estop["last_time"]) < 1e-3
    assert result["viewer"] == "BadUserAccessDenied" and result["stale"] == "BadEventIdUnknown"
    assert not next(f for f in result["unacked"] if f["code"] == "ESTOP")["acknowledged"]
    acked = result["acked"]
    assert acked.ClientUserId == "plc-operator" and acked.Retain
    assert acked.Comment.Text == "line 3 checked the guard"
    assert result["again"] == "BadConditionBranchAlreadyAcked"
    assert _field(result["refreshed"], "AckedState/Id") and result["refreshed"].Retain
    assert result["reset"] == 200
    assert not result["gone"].Retain and not _field(result["gone"], "ActiveState/Id")
    with client(base) as api:
        assert api.get("/twin/state").json()["lifecycle"] != "estop"


def test_the_cell_as_a_line_machine_reads_the_same_over_rest_and_opcua(served):
    """PackML's state and the shift's figures: GET /cell/line and the Cell's nodes agree,
    an e-stop is Aborted until acknowledged, then Stopped; a figure not defined yet is null
    over REST and Bad_WaitingForInitialData over OPC UA."""
    base, url, tokens, _, _ = served
    names = ("PackMLState", "PackMLStateCurrent", "UnitMode", "ShiftStart", "Availability",
             "Performance")

    def line() -> dict:
        with client(base, tokens["viewer"]) as viewer:
            answer = viewer.get("/cell/line")
            assert answer.status_code == 200, answer.text
            return answer.json()

    async def agree(state: str) -> tuple[dict, dict]:
        async with _session(url, "plc-viewer", tokens["viewer"]) as session:
            deadline = time.monotonic() + 10
            while True:
                rest = await asyncio.to_thread(line)
                read = {n: await (await _node(session, f"Cell.{n}")).read_data_value(False)
                        for n in names}
                if rest["state"] == state and read["PackMLState"].Value.Value == state:
                    return rest, read
                assert time.monotonic() < deadline, (state, rest["state"], read)
                await asyncio.sleep(0.2)

    with client(base) as api:
        if api.get("/twin/state").json()["lifecycle"] == "estop":
            api.post("/faults/ack")
    rest, read = asyncio.run(agree(line()["state"]))
    assert rest["state"] in ("Stopped", "Idle")  # (the cell is not started in this module)
    assert read["PackMLStateCurrent"].Value.Value == rest["state_current"] == \
        {"Stopped": 2, "Idle": 4}[rest["state"]]
    assert rest["unit_mode"] == read["UnitMode"].Value.Value == "Manual"
    assert rest["unit_mode_current"] == 3
    shift = rest["shift"]
    assert shift["start"] == Shifts().start_of(time.time())
    assert read["ShiftStart"].Value.Value.timestamp() == shift["start"]
    assert shift["planned_s"] > 0 and shift["availability"] == 0.0  # no Execute yet
    assert read["Availability"].Value.Value == 0.0 and read["Availability"].StatusCode.is_good()
    assert shift["performance"] is None and shift["oee"] is None
    assert read["Performance"].StatusCode.value == ua.StatusCodes.BadWaitingForInitialData
    with client(base, tokens["operator"]) as operator:
        assert operator.post("/motion/estop").status_code == 200
    rest, read = asyncio.run(agree("Aborted"))
    assert rest["state_current"] == read["PackMLStateCurrent"].Value.Value == 9
    with client(base, tokens["operator"]) as operator:
        operator.post("/faults/ack")
    asyncio.run(agree("Stopped"))  # cleared, waiting for its reset
    with client(base) as api:  # as it was: reset
        lease = api.post("/lease").json()["id"]
        api.headers["X-Lease"] = lease
        assert api.post("/motion/reset").status_code == 200
        api.delete(f"/lease/{lease}")
    assert line()["shift"]["state_s"]["Aborted"] > 0


def test_anonymous_and_wrong_users_are_refused_and_nothing_is_writable(served):
    base, url, tokens, _, _ = served

    async def refused(user, password) -> bool:
        try:
            async with _session(url, user, password):
                return False
        except ua.UaStatusCodeError:
            return True

    assert asyncio.run(refused(None, None))  # anonymous
    assert asyncio.run(refused("plc-viewer", "not-a-token"))
    assert asyncio.run(refused("someone-else", tokens["viewer"]))  # the name must match
    assert asyncio.run(refused("plc-viewer", tokens["operator"]))

    async def write():
        async with _session(url, "plc-operator", tokens["operator"]) as session:
            node = await _node(session, "arm.Axes.j2.ParameterSet.ActualPosition")
            before = await node.read_value()
            try:
                await node.write_value(before + 1.0)
                said = "written"
            except ua.UaStatusCodeError as error:
                said = type(error).__name__
            return said, before, await node.read_value()

    said, before, after = asyncio.run(write())
    assert said == "BadUserAccessDenied"
    assert abs(after - before) < 1e-3  # (the arm at rest; never the written value)
    with client(base, tokens["viewer"]) as viewer:
        q = viewer.get("/twin/state").json()["q"][1]
    assert abs(q - before) < 1e-3


def test_basic256sha256_takes_only_the_client_certificates_an_admin_trusted(served, tmp_path):
    _, url, tokens, _, data = served
    key, certificate = tmp_path / "plc_key.pem", tmp_path / "plc_cert.der"
    asyncio.run(setup_self_signed_certificate(
        key, certificate, "urn:plc:line-3", "plc-line-3", [ExtendedKeyUsageOID.CLIENT_AUTH],
        {"commonName": "plc-line-3"}))
    server_certificate = data / "opcua" / "server_cert.der"
    assert server_certificate.stat().st_mode & 0o777 == 0o600
    assert (data / "opcua" / "server_key.pem").stat().st_mode & 0o777 == 0o600

    async def read() -> str:
        session = _session(url, "plc-viewer", tokens["viewer"])
        session.application_uri = "urn:plc:line-3"
        await session.set_security(SecurityPolicyBasic256Sha256, str(certificate), str(key),
                                   server_certificate=str(server_certificate),
                                   mode=ua.MessageSecurityMode.SignAndEncrypt)
        try:
            async with session:
                node = await _node(session, "arm.Axes.j1.ParameterSet.ActualPosition")
                return "read" if (await node.read_data_value()).StatusCode.is_good() else "bad"
        except (ua.UaError, OSError, TimeoutError) as error:
            return type(error).__name__

    def armtwin(*args: str) -> subprocess.CompletedProcess:
        return subprocess.run([sys.executable, "-m", "server.cli", "opcua", *args,
                               "--data-dir", str(data)], capture_output=True, text=True,
                              timeout=60)

    assert asyncio.run(read()) == "BadCertificateUntrusted"
    trusted = armtwin("trust", str(certificate))
    assert trusted.returncode == 0, trusted.stderr
    digest = trusted.stdout.strip()
    assert len(digest) == 64 and digest in armtwin("list").stdout
    assert asyncio.run(read()) == "read"  # encrypted, signed, as its user
    assert armtwin("untrust", digest).returncode == 0
    assert asyncio.run(read()) == "BadCertificateUntrusted"
    refused = armtwin("trust", str(key))  # a key is no certificate: refused, nothing trusted
    assert refused.returncode == 2 and "not a certificate" in refused.stderr
    assert armtwin("list").stdout == ""
    assert "untrusted client certificate" in (data / "opcua.log").read_text()


def test_policy_none_is_offered_on_loopback_only():
    none = ua.SecurityPolicyType.NoSecurity
    assert none in policies("127.0.0.1")
    assert none not in policies("0.0.0.0") and none not in policies("192.168.0.10")
    assert ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt in policies("0.0.0.0")


def test_conditions_say_a_lost_feed_come_back_whole_and_record_rows_are_sent_once():
    """Alarms on a real asyncua server, read by its client: a lost feed sends each condition
    once with Quality Bad_NoCommunication, its return every one again; a reset one is sent
    not retained; the record's rows from before the first connection are not sent, later
    ones once each."""
    port = free_port()
    fault = {"id": 7, "code": "LINK_ERRORS", "severity": "warning", "source": "link",
             "message": "3 bad frames", "acknowledged": False, "condition_active": True,
             "first_time": 1.8e9, "last_time": 1.8e9 + 5, "acknowledged_by": ""}

    async def run():
        server = Server()
        await server.init()
        server.set_endpoint(f"opc.tcp://127.0.0.1:{port}/alarms")
        own = await server.register_namespace(ARMTWIN)
        space = Space(index=own, system=await server.nodes.objects.add_object(
            ua.NodeId("system", own), "armtwin"))
        space.alarms = await server.nodes.objects.add_folder(ua.NodeId("Alarms", own), "Alarms")
        alarms = Alarms(server, space)
        async with server, Client(f"opc.tcp://127.0.0.1:{port}/alarms", timeout=10) as session:
            seen, record = Collected(), Collected()
            await (await session.create_subscription(10, seen)).subscribe_events(
                session.nodes.server, ua.ObjectIds.AlarmConditionType, queuesize=100)
            await (await session.create_subscription(10, record)).subscribe_events(
                session.nodes.server, ua.ObjectIds.BaseEventType, queuesize=100)
            await alarms.faults([fault])
            await alarms.faults([fault])  # unchanged: nothing sent
            await alarms.lost()
            await alarms.lost()  # still lost: nothing more
            await alarms.faults([fault])
            await alarms.faults([])
            rows = [{"id": i, "t": 1.8e9 + i, "kind": "lifecycle", "source": "sync",
                     "message": f"row {i}"} for i in (1, 2)]
            await alarms.record(rows)  # the first connection's start: the past
            await alarms.record([*rows, {**rows[1], "id": 3, "message": "row 3"}])
            await alarms.record([{**rows[1], "id": 3, "message": "row 3"}])  # again: not sent
            await _until(seen, lambda e: not e.Retain, "the reset")
            await _until(record, lambda e: e.Message.Text.endswith("row 3"), "row 3")
            await asyncio.sleep(0.3)
            return seen.events, [e for e in record.events if e.Severity == EVENT_SEVERITY]

    conditions, rows = asyncio.run(run())
    quality = [(e.Quality.value, e.Retain, e.Severity) for e in conditions]
    good, bad = ua.StatusCodes.Good, ua.StatusCodes.BadNoCommunication
    assert quality == [(good, True, 400), (bad, True, 400), (good, True, 400),
                       (good, False, 400)], quality
    assert conditions[0].Message.Text == "3 bad frames" and conditions[0].SourceName == "link"
    assert conditions[0].Time.timestamp() == 1.8e9 + 5
    assert {e.NodeId for e in conditions} == {ua.NodeId("Alarms.LINK_ERRORS",
                                                        conditions[0].NodeId.NamespaceIndex)}
    assert len({e.EventId for e in conditions}) == 4  # each its own
    assert [e.Message.Text for e in rows] == ["lifecycle: row 3"]
    assert rows[0].Time.timestamp() == 1.8e9 + 2 and rows[0].SourceName == "sync"


def test_a_server_that_stops_answering_reads_bad_no_communication(served):
    """A server that stops answering (a hang; here SIGSTOP): within the telemetry's longest
    silence the live values read Bad_NoCommunication (not 20-40 s of stale Good, the
    socket's keepalive), and Good again, the latest, once it answers."""
    base, url, tokens, api_port, _ = served
    pid = server_pid(api_port)

    async def until(good: bool, timeout: float):
        async with _session(url, "plc-viewer", tokens["viewer"]) as session:
            node = await _node(session, "arm.Axes.j2.ParameterSet.ActualPosition")
            deadline = time.monotonic() + timeout
            while True:
                value = await node.read_data_value(raise_on_bad_status=False)
                if value.StatusCode.is_good() == good:
                    return value
                assert time.monotonic() < deadline, value
                await asyncio.sleep(0.1)

    asyncio.run(until(True, 10))
    os.kill(pid, signal.SIGSTOP)
    try:
        bad = asyncio.run(until(False, SILENT_S + 9))
    finally:
        os.kill(pid, signal.SIGCONT)
    assert bad.StatusCode.value == ua.StatusCodes.BadNoCommunication
    good = asyncio.run(until(True, 30))
    with client(base, tokens["viewer"]) as viewer:
        q = viewer.get("/twin/state").json()["q"]
    assert math.isclose(good.Value.Value, q[1], abs_tol=1e-6)


def events(base: str) -> list[str]:
    with client(base) as admin:
        return [e["message"] for e in admin.get("/events", params={"limit": 500}).json()]


def test_the_gateway_says_it_serves_and_ends_with_the_server(served, tmp_path):
    base, url, _, _, _ = served
    assert f"armtwin opcua: {url} ready" in events(base)
    port = free_port()
    for _, api_port, _ in serve_for_tests(tmp_path, ADMIN, "--opcua-port", str(port)):
        pid = server_pid(api_port)
        gateway = [child for child in children(pid) if _is_gateway(child)]
        assert len(gateway) == 1
    deadline = time.monotonic() + 15
    while _alive(gateway[0]):
        assert time.monotonic() < deadline, "the gateway outlived the server"
        time.sleep(0.1)


@pytest.mark.background  # (the gateway at nice 10 starts slowly while the machine is busy)
def test_a_gateway_that_cannot_serve_is_said_in_the_record_and_the_server_runs_on(tmp_path):
    with socket.socket() as taken:  # another program has the port
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        for base, _, data in serve_for_tests(tmp_path, ADMIN, "--opcua-port", str(port)):
            deadline = time.monotonic() + 90
            while not any("the gateway ended" in e for e in events(base)):
                assert time.monotonic() < deadline, (data / "opcua.log").read_text()[-2000:]
                time.sleep(0.5)
            assert "address already in use" in (data / "opcua.log").read_text().lower()
            with client(base) as admin:
                assert admin.get("/health").status_code == 200


def _is_gateway(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as f:
            return b"server.opcua" in f.read()
    except OSError:
        return False


def _alive(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def test_an_opcua_port_that_cannot_be_is_refused_before_anything_starts():
    with pytest.raises(InvalidInput, match="opcua_port"):
        Settings.load(["--opcua-port", "70000"], environ={})



def test_the_cup_s_health_reads_the_same_over_rest_and_opcua(served):
    """The condition monitor's cup (GET /health/assets) in the Cell's nodes: its picks and
    its advisory; a figure not measured yet (no pick in this module) is null over REST and
    Bad_WaitingForInitialData over OPC UA."""
    base, url, tokens, _, _ = served
    with client(base, tokens["viewer"]) as viewer:
        assets = {a["name"]: a for a in viewer.get("/health/assets").json()}
    cup, pump, link = assets["cup"], assets["vacuum_pump"], assets["link"]
    belt = assets["input_belt"]
    held = next(m for m in cup["metrics"] if m["name"] == "held_kpa")

    async def read() -> dict:
        async with _session(url, "plc-viewer", tokens["viewer"]) as session:
            deadline = time.monotonic() + 10
            while True:
                values = {n: await (await _node(session, f"Cell.{n}")).read_data_value(False)
                          for n in ("CupPicks", "CupHeldVacuum", "CupRUL", "CupAdvisory",
                                    "GaugeZero", "GaugeAdvisory", "PumpHours", "PumpAdvisory",
                                    "BeltHours", "BeltAdvisory", "LinkErrorRate",
                                    "LinkAdvisory")}
                if values["CupPicks"].StatusCode.is_good():
                    return values
                assert time.monotonic() < deadline, values
                await asyncio.sleep(0.2)

    values = asyncio.run(read())
    assert values["CupPicks"].Value.Value == cup["count"] == 0
    assert values["CupAdvisory"].Value.Value == cup["advise"] == ""
    assert held["value"] is None and cup["rul"] is None
    assert values["GaugeAdvisory"].Value.Value == ""
    assert values["PumpHours"].Value.Value == pump["counters"]["hours_on"] == 0.0
    assert values["PumpAdvisory"].Value.Value == pump["advise"] == ""
    assert values["BeltHours"].Value.Value == belt["counters"]["hours_run"] == 0.0
    assert values["BeltAdvisory"].Value.Value == belt["advise"] == ""
    assert values["LinkAdvisory"].Value.Value == link["advise"] == ""
    assert link["metrics"][0]["value"] is None  # (no window of 10 min watched yet)
    for name in ("CupHeldVacuum", "CupRUL", "GaugeZero", "LinkErrorRate"):
        assert values[name].StatusCode.value == ua.StatusCodes.BadWaitingForInitialData
