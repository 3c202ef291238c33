"""The OPC UA gateway: a process of its own beside `armtwin serve` (never in the loop's or
the server's: a flooding client slows only this process, at a lower CPU priority).

It is a client of the server's own public interfaces, so nothing is trusted twice: the arm's
values from the WebSocket telemetry (the "state" topic at STATE_HZ, with its time as each
value's source timestamp), the cell's and the mode's from REST, polled; every method is the
REST call an integrator would make, with the calling user's own token, so roles, the control
lease and validation are the server's. Users are armtwin's tokens: user name the token's
name, password the token (tokens.db, read here); anonymous sessions are refused. Security:
Basic256Sha256 (Sign, SignAndEncrypt) with the gateway's own certificate and the clients'
an admin trusted (pki.py); policy None beside them only when it listens on loopback.

While the server's telemetry is lost, every live value reads Bad_NoCommunication (never a
stale value as a live one); a snapshot the twin itself says is stale reads
Uncertain_NoCommunicationLastUsableValue.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import os
import sys
from collections.abc import Callable
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

from asyncua import Server, ua
from asyncua.common.utils import ServiceError

from ..api_client import Rest, fed_until_parent_gone, follow
from ..auth import TokenStore
from .alarms import EVENT_SEVERITY, Alarms
from .pki import APPLICATION_URI, ensure_server_certificate, fingerprint, trusted
from .rest import STATUS
from .space import Space, build, nid
from .users import CALLER, CallerRules, TokenUser, TokenUsers
from .values import Values, status_code

LOG = logging.getLogger("armtwin.opcua")
#: the hosts on which security policy None is offered beside Basic256Sha256
LOOPBACK = ("127.0.0.1", "localhost", "::1")
#: the arm's values' rate from the telemetry, Hz (40010 asks >= 10)
STATE_HZ = 20.0


def policies(host: str) -> list[ua.SecurityPolicyType]:
    """The security policies offered on `host`: Basic256Sha256 (SignAndEncrypt, Sign)
    everywhere, None beside them only on loopback (nothing leaves the machine)."""
    offered = [ua.SecurityPolicyType.Basic256Sha256_SignAndEncrypt,
               ua.SecurityPolicyType.Basic256Sha256_Sign]
    if host in LOOPBACK:
        offered.append(ua.SecurityPolicyType.NoSecurity)
    return offered


class Gateway:
    """The OPC UA server and the feeds that keep its values."""

    def __init__(self, api: str, feed_token: str, tokens: TokenStore,
                 identity: dict[str, str], data: Path) -> None:
        self.rest = Rest(api)
        self.telemetry = api.replace("http", "ws", 1).rstrip("/") + "/telemetry"
        self.feed_token = feed_token
        self.mode = ""  # the twin's mode, as the feed last read it
        self.users = TokenUsers(tokens)
        self.identity = identity
        self.data = data
        self.server = Server(user_manager=self.users)
        self.space = Space()
        self.alarms = Alarms(self.server, self.space)
        self.values = Values(self.server, self.space, self.alarms)
        self.leases: dict[str, str] = {}  # token -> the lease it holds
        self.counters = {"method_calls": 0, "method_errors": 0, "feed_losses": 0,
                         "untrusted_certificates": 0}

    async def start(self, host: str, port: int) -> None:
        server = self.server
        # ConditionRefresh (asyncua's, off by default), its start and end events at this
        # severity
        server.iserver.bind_condition_methods = EVENT_SEVERITY
        await server.init()
        server.set_endpoint(f"opc.tcp://{host}:{port}/armtwin")
        server.set_server_name("armtwin")
        await server.set_application_uri(APPLICATION_URI)
        key, certificate = await ensure_server_certificate(self.data)
        await server.load_certificate(str(certificate))
        await server.load_private_key(str(key))
        server.set_security_policy(policies(host), permission_ruleset=CallerRules())
        server.set_identity_tokens([ua.UserNameIdentityToken])  # anonymous refused
        server.set_certificate_validator(self._validate)
        self.space = await build(server, self.identity)
        self.alarms = Alarms(server, self.space)
        self.values = Values(server, self.space, self.alarms)
        await self._methods()
        server.link_method(server.get_node(nid(ua.ObjectIds.AcknowledgeableConditionType_Acknowledge,
                                               0)), self._acknowledge)
        await self.values.lost()
        await server.start()

    async def _validate(self, certificate: Any, application: Any) -> None:
        """A client's certificate (Basic256Sha256): one an admin trusted, within its dates."""
        digest = fingerprint(certificate)
        now = datetime.now(UTC)
        if digest not in trusted(self.data):
            self.counters["untrusted_certificates"] += 1
            LOG.warning("opcua: refused an untrusted client certificate %s (%s): `armtwin "
                        "opcua trust FILE` trusts it", digest, certificate.subject.rfc4514_string())
            raise ServiceError(ua.StatusCodes.BadCertificateUntrusted)
        if not certificate.not_valid_before_utc <= now <= certificate.not_valid_after_utc:
            LOG.warning("opcua: refused client certificate %s: outside its dates", digest)
            raise ServiceError(ua.StatusCodes.BadCertificateTimeInvalid)

    # -- the methods: each the REST call, as its caller -----------------------------------------

    async def _methods(self) -> None:
        cell = self.space.cell_object
        assert cell is not None
        own = self.space.index
        lease_out = [ua.Argument(Name="lease", DataType=nid(ua.ObjectIds.String, 0),
                                 ValueRank=-1, Description=ua.LocalizedText("the lease's id"))]
        takeover = [ua.Argument(Name="takeover", DataType=nid(ua.ObjectIds.Boolean, 0),
                                ValueRank=-1,
                                Description=ua.LocalizedText("take it from its holder"))]
        plain: dict[str, tuple[str, str]] = {
            "StartCell": ("POST", "/cell/start"), "PauseCell": ("POST", "/cell/pause"),
            "StopCell": ("POST", "/cell/stop"), "AcknowledgeAll": ("POST", "/faults/ack")}
        for name, (method, path) in plain.items():
            await cell.add_method(nid(f"Cell.{name}", own), ua.QualifiedName(name, own),
                                  self._forward(name, method, path), [], [])
        await cell.add_method(nid("Cell.TakeControl", own),
                              ua.QualifiedName("TakeControl", own), self._take, takeover,
                              lease_out)
        job_in = [ua.Argument(Name="job", DataType=nid(ua.ObjectIds.String, 0), ValueRank=-1,
                              Description=ua.LocalizedText(
                                  "the job as JSON: POST /cell/jobs' body"))]
        job_out = [ua.Argument(Name="job", DataType=nid(ua.ObjectIds.String, 0), ValueRank=-1,
                               Description=ua.LocalizedText("the job as stored, JSON"))]
        await cell.add_method(nid("Cell.SubmitJob", own), ua.QualifiedName("SubmitJob", own),
                              self._submit, job_in, job_out)
        await cell.add_method(nid("Cell.RenewControl", own),
                              ua.QualifiedName("RenewControl", own), self._renew, [], [])
        await cell.add_method(nid("Cell.ReleaseControl", own),
                              ua.QualifiedName("ReleaseControl", own), self._release, [], [])

    def _caller(self) -> TokenUser:
        user = CALLER.get()
        if user is None:  # (asyncua checks every call's permission first)
            raise ua.UaStatusCodeError(ua.StatusCodes.BadUserAccessDenied)
        return user

    def _result(self, name: str, status: int, answer: Any) -> ua.StatusCode | None:
        """None for a 2xx answer; else its status code, said in the log with its detail."""
        self.counters["method_calls"] += 1
        if 200 <= status < 300:
            return None
        self.counters["method_errors"] += 1
        detail = answer.get("detail", "") if isinstance(answer, dict) else ""
        LOG.warning("opcua: %s refused: %s %s", name, status, detail)
        return status_code(STATUS.get(status, ua.StatusCodes.BadInternalError))

    def _refused(self, name: str, code: int, why: str) -> ua.StatusCode:
        """A call refused here, before any REST call: `code`, said in the log."""
        self.counters["method_calls"] += 1
        self.counters["method_errors"] += 1
        LOG.warning("opcua: %s refused: %s", name, why)
        return status_code(code)

    def _bad_argument(self, name: str, why: str) -> ua.StatusCode:
        return self._refused(name, ua.StatusCodes.BadInvalidArgument, why)

    def _forward(self, name: str, method: str, path: str) -> Callable[..., Any]:
        async def call(parent: ua.NodeId) -> ua.StatusCode | list[Any]:
            user = self._caller()
            lease = self.leases.get(user.token)
            status, answer = await self.rest.call(method, path, user.token,
                                                  headers={"X-Lease": lease} if lease else None)
            return self._result(name, status, answer) or []
        return call

    async def _take(self, parent: ua.NodeId, takeover: ua.Variant) -> ua.StatusCode | list[Any]:
        user = self._caller()
        if not isinstance(takeover.Value, bool):
            return self._bad_argument("TakeControl", "takeover must be a Boolean")
        status, answer = await self.rest.call(
            "POST", f"/lease?takeover={'true' if takeover.Value else 'false'}", user.token)
        refused = self._result("TakeControl", status, answer)
        if refused is not None:
            return refused
        self.leases[user.token] = answer["id"]
        return [ua.Variant(answer["id"], ua.VariantType.String)]

    async def _submit(self, parent: ua.NodeId, job: ua.Variant) -> ua.StatusCode | list[Any]:
        user = self._caller()
        try:
            body = json.loads(job.Value) if isinstance(job.Value, str) else None
        except ValueError as error:
            return self._bad_argument("SubmitJob", f"its job is not JSON ({error})")
        if not isinstance(body, dict):
            return self._bad_argument("SubmitJob", "its job must be a JSON object (a String)")
        status, answer = await self.rest.call("POST", "/cell/jobs", user.token, body)
        refused = self._result("SubmitJob", status, answer)
        if refused is not None:
            return refused
        return [ua.Variant(json.dumps(answer), ua.VariantType.String)]

    async def _acknowledge(self, parent: ua.NodeId, event_id: ua.Variant,
                           comment: ua.Variant) -> ua.StatusCode | list[Any]:
        """Part 9's Acknowledge of a fault's condition: POST /faults/{id}/ack as the caller."""
        user = self._caller()
        condition = self.alarms.find(parent)
        if condition is None:
            return self._refused("Acknowledge", ua.StatusCodes.BadNodeIdUnknown,
                                 f"{parent.to_string()} is no active fault's condition")
        if not isinstance(event_id.Value, bytes) or event_id.Value != condition.event_id:
            return self._refused("Acknowledge", ua.StatusCodes.BadEventIdUnknown,
                                 f"{condition.code}: not its latest event")
        if condition.acked:
            return self._refused("Acknowledge", ua.StatusCodes.BadConditionBranchAlreadyAcked,
                                 f"{condition.code} is acknowledged already")
        text = comment.Value.Text if isinstance(comment.Value, ua.LocalizedText) else ""
        lease = self.leases.get(user.token)
        # the comment first: the acknowledged fault's event may come before the REST answer
        earlier, condition.comment = condition.comment, text or ""
        status, answer = await self.rest.call("POST", f"/faults/{condition.fault_id}/ack",
                                              user.token,
                                              headers={"X-Lease": lease} if lease else None)
        refused = self._result("Acknowledge", status, answer)
        if refused is not None:
            condition.comment = earlier
            return refused
        LOG.warning("opcua: %s acknowledged %s (fault %d)%s", user.name, condition.code,
                    condition.fault_id, f": {text}" if text else "")
        return []

    async def _renew(self, parent: ua.NodeId) -> ua.StatusCode | list[Any]:
        user = self._caller()
        lease = self.leases.get(user.token, "none")
        status, answer = await self.rest.call("PUT", f"/lease/{lease}", user.token)
        return self._result("RenewControl", status, answer) or []

    async def _release(self, parent: ua.NodeId) -> ua.StatusCode | list[Any]:
        user = self._caller()
        lease = self.leases.pop(user.token, "none")
        status, answer = await self.rest.call("DELETE", f"/lease/{lease}", user.token)
        return self._result("ReleaseControl", status, answer) or []

    async def feed(self) -> None:
        """Keep the values from the server (server/api_client.py follow); never returns."""
        async def poll() -> None:
            self.mode = (await self.rest.read("/mode", self.feed_token))["mode"]
            await self.values.cell(await self.rest.read("/cell", self.feed_token), self.mode)
            await self.values.line(await self.rest.read("/cell/line", self.feed_token))
            await self.values.health(await self.rest.read("/health/assets", self.feed_token))

        async def take(topic: str, data: Any) -> None:
            if topic == "state":
                await self.values.state(data, self.mode or None)
            else:
                await self.alarms.record(data)

        async def lost() -> None:
            self.counters["feed_losses"] += 1
            await self.values.lost()

        await follow(self.telemetry, self.feed_token, ("state", "events"), STATE_HZ, poll,
                     take, lost, "opcua")


async def serve(args: argparse.Namespace, feed_token: str) -> None:
    tokens = TokenStore(args.tokens)
    identity = {"manufacturer": args.manufacturer, "model": args.model, "serial": args.serial,
                "controller": args.controller, "firmware": args.firmware}
    gateway = Gateway(args.api, feed_token, tokens, identity, args.tokens.parent)
    await gateway.start(args.host, args.port)
    print(f"armtwin opcua: opc.tcp://{args.host}:{args.port}/armtwin ready", flush=True)
    try:
        await fed_until_parent_gone(gateway.feed())  # (the gateway ends with the server)
    finally:
        await gateway.server.stop()
        tokens.close()


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(prog="python -m server.opcua",
                                     description="armtwin's OPC UA gateway (started by "
                                                 "`armtwin serve --opcua-port`)")
    parser.add_argument("--api", required=True, help="the server's REST base, .../api/v1")
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, required=True)
    parser.add_argument("--tokens", type=Path, required=True, help="the server's tokens.db")
    for name in ("manufacturer", "model", "serial", "controller", "firmware"):
        parser.add_argument(f"--{name}", default="")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(message)s")
    for noisy in ("asyncua",):  # the nodesets' import warns of every reference it mends
        logging.getLogger(noisy).setLevel(logging.ERROR)
    feed_token = sys.stdin.readline().strip()  # the first line: the gateway's own token
    os.nice(10)  # after the server and the loop, always
    asyncio.run(serve(args, feed_token))
