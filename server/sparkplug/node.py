"""The Sparkplug B edge node (Eclipse Sparkplug 3.0): the twin on a plant's MQTT broker.

Like the OPC UA gateway it is a client of the server's own public interfaces: the arm's
values from the telemetry's `state` topic, the cell's from REST (`/cell`, `/cell/line`,
`/mode`, `/health/assets`, every 0.5 s). On the broker (paho-mqtt, its network thread;
everything else on this process's event loop):

    spBv1.0/GROUP/NBIRTH/NODE        bdSeq, Node Control/Rebirth, Properties (Software,
                                     Dashboard), Server/Connected
    spBv1.0/GROUP/DBIRTH/NODE/arm    every arm metric (ARM_METRICS)
    spBv1.0/GROUP/DBIRTH/NODE/cell   every cell metric (CELL_METRICS)
    spBv1.0/GROUP/DDATA/NODE/DEVICE  what changed beyond its deadband, at most every 0.1 s
    spBv1.0/GROUP/NDATA/NODE         Server/Connected when it changes
    spBv1.0/GROUP/DDEATH/NODE/DEVICE while the server's telemetry is lost (its values are
                                     not live: nothing stale is sent as new)
    spBv1.0/GROUP/NDEATH/NODE        the MQTT will (bdSeq of that session), and before a
                                     disconnect of its own

seq runs 0..255 over every message after NBIRTH (which is 0); bdSeq counts the MQTT
sessions. An NCMD with Node Control/Rebirth true is answered with NBIRTH and DBIRTHs; any
other NCMD, a DCMD (the twin is commanded over REST and OPC UA, with roles and the lease)
and a payload that is not Sparkplug B are refused with a line in sparkplug.log and a count.
With a primary host, births wait for its STATE (spBv1.0/STATE/HOST, {"online": true});
when it goes offline the node says NDEATH, disconnects and connects again to wait for it.
While the broker is away nothing is sent; on its return the node is born again with the
latest values.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from ..api_client import Rest, follow
from .broker import NAMESPACE, broker_client
from .payload import (
    BOOLEAN,
    DOUBLE,
    INT32,
    INT64,
    STRING,
    Payload,
    add_metric,
    metric_value,
    now_ms,
)

LOG = logging.getLogger("armtwin.sparkplug")
#: the telemetry's rate, Hz, and the fastest DDATA, s
STATE_HZ, DATA_PERIOD_S = 10.0, 0.1
REBIRTH = "Node Control/Rebirth"


@dataclass(frozen=True)
class Metric:
    """One metric: its Sparkplug type, its deadband (a change smaller is not sent; 0: any
    change), and how it is read from its source's JSON."""

    name: str
    datatype: int
    deadband: float
    read: Callable[[dict[str, Any]], Any]


def _estop(s: dict[str, Any]) -> bool:
    return bool(s.get("estop_button")) or s.get("controller") == "ESTOP" or \
        s.get("lifecycle") == "estop"


def _asset(c: dict[str, Any], name: str) -> dict[str, Any]:
    return next(a for a in c["health"] if a["name"] == name)


def _figure(c: dict[str, Any], asset: str, metric: str) -> Any:
    return next(m for m in _asset(c, asset)["metrics"] if m["name"] == metric)["value"]


def _path(*keys: str | int) -> Callable[[dict[str, Any]], Any]:
    """A reader of the value at `keys` in a JSON document."""
    def read(document: dict[str, Any]) -> Any:
        value: Any = document
        for key in keys:
            value = value[key]
        return value
    return read


ARM_METRICS = [
    *(Metric(f"Joints/j{i + 1}/Position", DOUBLE, 0.001, _path("q", i)) for i in range(4)),
    *(Metric(f"Joints/j{i + 1}/Speed", DOUBLE, 0.01, _path("qd", i)) for i in range(4)),
    *(Metric(f"Tool/{axis}", DOUBLE, 0.0005, _path("tool", i))
      for i, axis in enumerate("XYZ")),
    Metric("Lifecycle", STRING, 0, lambda s: s["lifecycle"]),
    Metric("Stale", BOOLEAN, 0, lambda s: bool(s.get("stale"))),
    Metric("E-Stop", BOOLEAN, 0, _estop),
    Metric("Vacuum kPa", DOUBLE, 0.5, lambda s: s.get("vacuum_kpa")),
    Metric("Alarms/Active", STRING, 0, lambda s: ",".join(f["code"] for f in s["faults"])),
    Metric("Alarms/Unacknowledged", INT32, 0,
           lambda s: sum(not f["acknowledged"] for f in s["faults"])),
    Metric("Link/Connected", BOOLEAN, 0, lambda s: bool(s["link"]["connected"])),
    Metric("Link/CRC Errors", INT64, 0, lambda s: s["link"]["crc_errors"]),
    Metric("Link/RTT p99 ms", DOUBLE, 0.5, lambda s: s["link"]["rtt_ms_p99"]),
]
CELL_METRICS = [
    Metric("Run State", STRING, 0, lambda c: c["cell"]["run_state"]),
    Metric("Phase", STRING, 0, lambda c: c["cell"]["phase"]),
    Metric("Mode", STRING, 0, lambda c: c["mode"]),
    Metric("Piece In Hand", INT64, 0, lambda c: (c["cell"].get("piece") or {}).get("id", -1)),
    *(Metric(f"Counts/{kind.capitalize()}", INT64, 0, _path("cell", "metrics", "counts", kind))
      for kind in ("placed", "scrapped", "failed")),
    Metric("Picks per Minute", DOUBLE, 0.01, lambda c: c["cell"]["metrics"]["picks_per_minute"]),
    Metric("PackML/State", STRING, 0, lambda c: c["line"]["state"]),
    Metric("PackML/StateCurrent", INT32, 0, lambda c: c["line"]["state_current"]),
    Metric("PackML/UnitMode", STRING, 0, lambda c: c["line"]["unit_mode"]),
    *(Metric(f"OEE/{name}", DOUBLE, 0.001, _path("line", "shift", name.lower()))
      for name in ("Availability", "Performance", "Quality", "OEE")),
    # the condition monitor's (/health/assets): the cup's wear, its RUL (null: no trend
    # towards a limit) and the advisory's reason ("" while none)
    Metric("Health/Cup/Picks", INT64, 0, lambda c: _asset(c, "cup")["count"]),
    Metric("Health/Cup/Held kPa", DOUBLE, 0.5, lambda c: _figure(c, "cup", "held_kpa")),
    Metric("Health/Cup/Evacuation s", DOUBLE, 0.005,
           lambda c: _figure(c, "cup", "evacuation_s")),
    Metric("Health/Cup/RUL Picks", DOUBLE, 1.0, lambda c: _asset(c, "cup")["rul"]),
    Metric("Health/Cup/Advisory", STRING, 0, lambda c: _asset(c, "cup")["advise"]),
    Metric("Health/Gauge/Zero kPa", DOUBLE, 0.1, lambda c: _figure(c, "vacuum_gauge",
                                                                    "zero_kpa")),
    Metric("Health/Gauge/Advisory", STRING, 0, lambda c: _asset(c, "vacuum_gauge")["advise"]),
    Metric("Health/Pump/Hours On", DOUBLE, 0.01,
           lambda c: _asset(c, "vacuum_pump")["counters"]["hours_on"]),
    Metric("Health/Pump/Advisory", STRING, 0, lambda c: _asset(c, "vacuum_pump")["advise"]),
    Metric("Health/Belt/Hours Run", DOUBLE, 0.01,
           lambda c: _asset(c, "input_belt")["counters"]["hours_run"]),
    Metric("Health/Belt/Advisory", STRING, 0, lambda c: _asset(c, "input_belt")["advise"]),
    Metric("Health/Link/Errors per h", DOUBLE, 1.0, lambda c: _figure(c, "link",
                                                                       "errors_per_h")),
    Metric("Health/Link/Advisory", STRING, 0, lambda c: _asset(c, "link")["advise"]),
]
DEVICES = {"arm": ARM_METRICS, "cell": CELL_METRICS}


def _changed(metric: Metric, old: Any, new: Any) -> bool:
    if old is None or new is None or metric.datatype != DOUBLE:
        return bool(old != new)
    return abs(float(new) - float(old)) > metric.deadband


class EdgeNode:
    """The edge node: the server's values in, Sparkplug B out."""

    def __init__(self, url: str, group: str, node: str, api: str, feed_token: str,
                 credentials: tuple[str, str] | None = None, ca: str | None = None,
                 primary_host: str | None = None, version: str = "",
                 dashboard: str = "") -> None:
        self.client, self.host, self.port = broker_client(
            url, f"armtwin-{group}-{node}", credentials, ca)
        self.group, self.node, self.primary_host = group, node, primary_host
        self.version, self.dashboard = version, dashboard
        self.rest = Rest(api)
        self.telemetry = api.replace("http", "ws", 1).rstrip("/") + "/telemetry"
        self.feed_token = feed_token
        self.client.on_connect, self.client.on_disconnect = self._on_connect, self._on_disconnect
        self.client.on_connect_fail = self._on_connect_fail
        self.client.on_message = self._on_message
        self.loop: asyncio.AbstractEventLoop | None = None
        self.bdseq, self.seq = 0, 0
        self.connected = False  # the MQTT session is up
        self.refused = False  # the broker refused, or could not be reached at, the last try
        self.host_online = primary_host is None
        self.born = False  # NBIRTH sent in this session
        self.devices_born: set[str] = set()
        self.values: dict[str, dict[str, Any]] = {d: {} for d in DEVICES}  # latest, by device
        self.sent: dict[str, dict[str, Any]] = {d: {} for d in DEVICES}  # last published
        self.feed_up = False
        self.counters = {"refused_connections": 0, "unreachable": 0, "bad_commands": 0,
                         "rebirths": 0, "messages": 0, "feed_losses": 0}

    # -- topics and payloads ------------------------------------------------------------------

    def topic(self, kind: str, device: str | None = None) -> str:
        return f"{NAMESPACE}/{self.group}/{kind}/{self.node}" + (f"/{device}" if device else "")

    def _payload(self, seq: bool = True) -> Any:
        payload = Payload(timestamp=now_ms())
        if seq:
            payload.seq = self.seq
            self.seq = (self.seq + 1) % 256
        return payload

    def _publish(self, kind: str, payload: Any, device: str | None = None) -> None:
        self.client.publish(self.topic(kind, device), payload.SerializeToString(), qos=0)
        self.counters["messages"] += 1

    def _death(self) -> bytes:
        payload = Payload(timestamp=now_ms())
        add_metric(payload, "bdSeq", INT64, self.bdseq, now_ms())
        return bytes(payload.SerializeToString())

    # -- the broker (paho's thread hands each callback to the event loop) ----------------------

    def start(self) -> None:
        self.loop = asyncio.get_running_loop()
        self.client.will_set(self.topic("NDEATH"), self._death(), qos=1, retain=False)
        self.client.connect_async(self.host, self.port, keepalive=10)
        self.client.loop_start()

    def stop(self) -> None:
        if self.connected:
            info = self.client.publish(self.topic("NDEATH"), self._death(), qos=1)
            with contextlib.suppress(RuntimeError, ValueError):
                info.wait_for_publish(2.0)
        self.client.disconnect()
        self.client.loop_stop()

    def _soon(self, call: Callable[..., None], *args: Any) -> None:
        assert self.loop is not None
        self.loop.call_soon_threadsafe(call, *args)

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        self._soon(self._connected, reason)

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        # the next session's will, with its bdSeq (0..255), before paho connects again
        self.bdseq = (self.bdseq + 1) % 256
        client.will_set(self.topic("NDEATH"), self._death(), qos=1, retain=False)
        self._soon(self._disconnected, reason)

    def _on_connect_fail(self, client: Any, userdata: Any) -> None:
        self._soon(self._unreachable)

    def _on_message(self, client: Any, userdata: Any, message: Any) -> None:
        self._soon(self._message, message.topic, bytes(message.payload))

    def _unreachable(self) -> None:
        self.counters["unreachable"] += 1
        if not self.refused:  # (said once a streak: paho tries again, backing off)
            print(f"armtwin sparkplug: the broker {self.host}:{self.port} cannot be reached; "
                  f"trying again", flush=True)
        self.refused = True

    def _connected(self, reason: Any) -> None:
        if reason.is_failure:
            self.counters["refused_connections"] += 1
            if not self.refused:  # (said once a streak: paho tries again, backing off)
                print(f"armtwin sparkplug: the broker {self.host}:{self.port} refused the "
                      f"connection: {reason}", flush=True)
            self.refused = True
            return
        self.refused = False
        self.connected, self.born, self.devices_born = True, False, set()
        print(f"armtwin sparkplug: edge node {self.group}/{self.node} connected to "
              f"{self.host}:{self.port} (bdSeq {self.bdseq})", flush=True)
        self.client.subscribe([(self.topic("NCMD"), 1), (self.topic("DCMD", "+"), 1)])
        if self.primary_host is not None:
            self.host_online = False
            self.client.subscribe(f"{NAMESPACE}/STATE/{self.primary_host}", 1)
        else:
            self.birth()

    def _disconnected(self, reason: Any) -> None:
        if self.connected:
            print(f"armtwin sparkplug: the broker connection is lost ({reason}); "
                  f"reconnecting", flush=True)
        self.connected, self.born, self.devices_born = False, False, set()

    def _message(self, topic: str, data: bytes) -> None:
        if topic == f"{NAMESPACE}/STATE/{self.primary_host}":
            self._state(data)
            return
        try:
            payload = Payload.FromString(data)
        except Exception as error:  # (protobuf's DecodeError, or worse: never the node)
            self._bad(f"{topic}: not a Sparkplug B payload ({type(error).__name__})")
            return
        if topic != self.topic("NCMD"):
            self._bad(f"{topic}: device commands are not taken (REST and OPC UA command "
                      f"the twin, with its roles and the lease)")
            return
        rebirth = [m for m in payload.metrics if m.name == REBIRTH]
        if rebirth and metric_value(rebirth[0]) is True and len(payload.metrics) == 1:
            self.counters["rebirths"] += 1
            LOG.warning("sparkplug: rebirth asked (NCMD)")
            self.birth()
        else:
            self._bad(f"{topic}: only {REBIRTH} = true is taken, got "
                      f"{[m.name for m in payload.metrics]}")

    def _bad(self, why: str) -> None:
        self.counters["bad_commands"] += 1
        LOG.warning("sparkplug: refused %s", why)

    def _state(self, data: bytes) -> None:
        try:
            online = json.loads(data).get("online") is True
        except (ValueError, AttributeError):
            self._bad(f"the primary host's STATE {data[:60]!r}: not JSON with online")
            return
        if online and not self.host_online:
            self.host_online = True
            LOG.warning("sparkplug: the primary host %s is online", self.primary_host)
            self.birth()
        elif not online and self.host_online:
            self.host_online = False
            LOG.warning("sparkplug: the primary host %s is offline: NDEATH, and connect "
                        "again to wait for it", self.primary_host)
            self.client.publish(self.topic("NDEATH"), self._death(), qos=1)
            self.client.disconnect()  # (the will is not sent: the NDEATH was)
            assert self.loop is not None
            self.loop.call_later(1.0, self._reconnect)

    def _reconnect(self) -> None:
        """Connect again after a disconnect of its own (paho's loop ended with it)."""
        self.client.loop_stop()
        self.client.connect_async(self.host, self.port, keepalive=10)
        self.client.loop_start()

    # -- births, data, deaths ----------------------------------------------------------------

    def birth(self) -> None:
        """NBIRTH (seq 0), then a DBIRTH for each device whose values are live."""
        if not self.connected or not self.host_online:
            return
        self.seq, now = 0, now_ms()
        payload = self._payload()
        add_metric(payload, "bdSeq", INT64, self.bdseq, now)
        add_metric(payload, REBIRTH, BOOLEAN, False, now)
        add_metric(payload, "Properties/Software", STRING, f"armtwin {self.version}", now)
        add_metric(payload, "Properties/Dashboard", STRING, self.dashboard, now)
        add_metric(payload, "Server/Connected", BOOLEAN, self.feed_up, now)
        self._publish("NBIRTH", payload)
        self.born, self.devices_born = True, set()
        for device in DEVICES:
            self._device_birth(device)

    def _device_birth(self, device: str) -> None:
        values = self.values[device]
        if not self.born or not self.feed_up or len(values) < len(DEVICES[device]):
            return
        payload, now = self._payload(), now_ms()
        for metric in DEVICES[device]:
            add_metric(payload, metric.name, metric.datatype, values[metric.name], now)
        self._publish("DBIRTH", payload, device)
        self.sent[device] = dict(values)
        self.devices_born.add(device)

    def update(self, device: str, source: dict[str, Any]) -> None:
        """New values of `device` from `source` (its JSON); unreadable ones end the feed."""
        self.values[device] = {m.name: m.read(source) for m in DEVICES[device]}
        if device not in self.devices_born:
            self._device_birth(device)

    def data(self) -> None:
        """DDATA for each born device: what changed beyond its deadband."""
        now = now_ms()
        for device in sorted(self.devices_born):
            changed = [m for m in DEVICES[device] if _changed(
                m, self.sent[device].get(m.name), self.values[device].get(m.name))]
            if changed:
                payload = self._payload()
                for metric in changed:
                    value = self.values[device][metric.name]
                    add_metric(payload, metric.name, metric.datatype, value, now)
                    self.sent[device][metric.name] = value
                self._publish("DDATA", payload, device)

    def feed(self, up: bool) -> None:
        """The server's telemetry came back (up) or was lost: NDATA Server/Connected, and
        while it is lost each device's DDEATH."""
        if up == self.feed_up:
            return
        self.feed_up = up
        if not up:
            self.counters["feed_losses"] += 1
            for device in sorted(self.devices_born):
                self._publish("DDEATH", self._payload(), device)
            self.devices_born = set()
            self.values = {d: {} for d in DEVICES}
        if self.born:
            payload = self._payload()
            add_metric(payload, "Server/Connected", BOOLEAN, up, now_ms())
            self._publish("NDATA", payload)

    # -- the server's side --------------------------------------------------------------------

    async def run(self) -> None:
        """Keep the values from the server (server/api_client.py follow); never returns."""
        async def poll() -> None:
            answers = {key: await self.rest.read(path, self.feed_token)
                       for key, path in (("mode", "/mode"), ("cell", "/cell"),
                                         ("line", "/cell/line"),
                                         ("health", "/health/assets"))}
            self.update("cell", {**answers, "mode": answers["mode"]["mode"]})

        async def take(topic: str, data: Any) -> None:
            self.feed(True)
            self.update("arm", data)

        async def lost() -> None:
            self.feed(False)

        ticker = asyncio.create_task(self._tick())
        try:
            await follow(self.telemetry, self.feed_token, ("state",), STATE_HZ, poll, take,
                         lost, "sparkplug")
        finally:
            ticker.cancel()

    async def _tick(self) -> None:
        while True:
            await asyncio.sleep(DATA_PERIOD_S)
            if self.born:
                self.data()
