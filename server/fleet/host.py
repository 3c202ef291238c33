"""The fleet's Sparkplug B host application (Eclipse Sparkplug 3.0): every edge node on the
broker, from its births, data and deaths, as the fleet page shows them.

A node is online from its NBIRTH to its NDEATH (the one whose bdSeq is its birth's: a will
of an older session is not its death); a device from its DBIRTH to its DDEATH. What the host
did not see born (it started later, a seq skipped, its own broker session is new) is not
shown as live: it asks that node for a rebirth (NCMD Node Control/Rebirth, at most every
REBIRTH_EVERY_S a node) and shows its values as stale until the birth comes. The host says
its own STATE (spBv1.0/STATE/ID, {"online": ..., "timestamp": ...}, retained; its will the
offline one with the same timestamp), so nodes that name it their primary host wait for it.

paho's network thread calls in; `snapshot()` is read from any thread (one lock).
"""

from __future__ import annotations

import contextlib
import json
import logging
import threading
from dataclasses import dataclass, field
from typing import Any

from ..sparkplug.broker import NAMESPACE, broker_client
from ..sparkplug.payload import BOOLEAN, Payload, add_metric, metric_value, now_ms

LOG = logging.getLogger("armtwin.fleet")
#: the least time between two rebirth requests to one node, s
REBIRTH_EVERY_S = 5.0
#: what the page shows of a node: (its key in the snapshot, device, metric)
SHOWN = (("run_state", "cell", "Run State"), ("phase", "cell", "Phase"),
         ("mode", "cell", "Mode"), ("packml", "cell", "PackML/State"),
         ("picks_per_minute", "cell", "Picks per Minute"), ("placed", "cell", "Counts/Placed"),
         ("oee", "cell", "OEE/OEE"), ("alarms", "arm", "Alarms/Active"),
         ("e_stop", "arm", "E-Stop"), ("link", "arm", "Link/Connected"),
         ("lifecycle", "arm", "Lifecycle"))


@dataclass
class Node:
    """One edge node as the host knows it."""

    group: str
    node: str
    online: bool = False
    born: bool = False  # its birth seen in this host's broker session
    bdseq: int | None = None
    seq: int | None = None  # the last seq seen
    since_ms: int = 0  # when it went online or offline
    updated_ms: int = 0  # its last message
    properties: dict[str, Any] = field(default_factory=dict)  # NBIRTH/NDATA metrics
    devices: dict[str, dict[str, Any]] = field(default_factory=dict)
    devices_live: set[str] = field(default_factory=set)
    asked_ms: int = 0  # the last rebirth request

    def view(self) -> dict[str, Any]:
        """What the page shows: live only when online, born, its server connected and the
        value's device alive; every other value is there but marked stale."""
        live = self.online and self.born and self.properties.get("Server/Connected") is True
        shown: dict[str, Any] = {}
        stale: list[str] = []
        for key, device, metric in SHOWN:
            shown[key] = self.devices.get(device, {}).get(metric)
            if not (live and device in self.devices_live):
                stale.append(key)
        return {"group": self.group, "node": self.node, "online": self.online,
                "live": live and not stale, "stale": stale, "since_ms": self.since_ms,
                "updated_ms": self.updated_ms, "bdseq": self.bdseq,
                "software": self.properties.get("Properties/Software"),
                "dashboard": self.properties.get("Properties/Dashboard"), **shown}


class FleetHost:
    """The host application on the broker at `url`, with id `host_id`, watching `group`
    (every group when None)."""

    def __init__(self, url: str, host_id: str, group: str | None = None,
                 credentials: tuple[str, str] | None = None, ca: str | None = None) -> None:
        self.client, self.broker, self.port = broker_client(url, f"armtwin-fleet-{host_id}",
                                                            credentials, ca)
        self.host_id, self.group = host_id, group
        self.state_topic = f"{NAMESPACE}/STATE/{host_id}"
        self.lock = threading.Lock()
        self.nodes: dict[tuple[str, str], Node] = {}
        self.connected = False
        self.version = 0  # one more at every change the page should see
        self.counters = {"messages": 0, "bad_messages": 0, "seq_gaps": 0, "rebirths_asked": 0,
                         "stale_deaths": 0, "sessions": 0, "unreachable": 0}
        self.unreachable = False  # the last try could not reach the broker (said once)
        self.stopping = False
        self._stamp = now_ms()
        self._will()
        self.client.on_connect, self.client.on_disconnect = self._on_connect, self._on_disconnect
        self.client.on_connect_fail = self._on_connect_fail
        self.client.on_message = self._on_message

    def _state(self, online: bool) -> bytes:
        return json.dumps({"online": online, "timestamp": self._stamp}).encode()

    def _will(self) -> None:
        self.client.will_set(self.state_topic, self._state(False), qos=1, retain=True)

    def start(self) -> None:
        self.client.connect_async(self.broker, self.port, keepalive=10)
        self.client.loop_start()

    def stop(self) -> None:
        self.stopping = True  # (its own disconnect is not a lost connection)
        if self.connected:
            info = self.client.publish(self.state_topic, self._state(False), qos=1, retain=True)
            with contextlib.suppress(RuntimeError, ValueError):
                info.wait_for_publish(2.0)
        self.client.disconnect()
        self.client.loop_stop()

    def snapshot(self) -> dict[str, Any]:
        """The fleet as the page shows it (JSON), nodes by group and id."""
        with self.lock:
            nodes = [n.view() for _, n in sorted(self.nodes.items())]
            return {"host": self.host_id, "connected": self.connected, "version": self.version,
                    "online": sum(n["online"] for n in nodes), "nodes": nodes,
                    "counters": dict(self.counters)}

    # -- the broker --------------------------------------------------------------------------

    def _on_connect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                    properties: Any) -> None:
        if reason.is_failure:
            LOG.warning("fleet: the broker %s:%s refused the connection: %s", self.broker,
                        self.port, reason)
            return
        self.unreachable = False
        group = self.group or "+"
        client.subscribe([(f"{NAMESPACE}/{group}/+/+", 1), (f"{NAMESPACE}/{group}/+/+/+", 1)])
        client.publish(self.state_topic, self._state(True), qos=1, retain=True)
        with self.lock:
            self.connected = True
            self.counters["sessions"] += 1
            for node in self.nodes.values():  # what it saw before is not known to be current
                node.born, node.devices_live = False, set()
                self._ask_rebirth(node, force=True)
            self.version += 1
        LOG.warning("fleet: host %s on %s:%s", self.host_id, self.broker, self.port)

    def _on_connect_fail(self, client: Any, userdata: Any) -> None:
        with self.lock:
            self.counters["unreachable"] += 1
        if not self.unreachable:  # (once a streak: paho tries again, backing off)
            LOG.warning("fleet: the broker %s:%s cannot be reached; trying again",
                        self.broker, self.port)
        self.unreachable = True

    def _on_disconnect(self, client: Any, userdata: Any, flags: Any, reason: Any,
                       properties: Any) -> None:
        self._stamp = now_ms()  # the next session's STATE, its will with the same timestamp
        self._will()
        with self.lock:
            if self.connected and not self.stopping:
                LOG.warning("fleet: the broker connection is lost (%s)", reason)
            self.connected = False
            for node in self.nodes.values():  # nothing it shows is known live any more
                node.born, node.devices_live = False, set()
            self.version += 1

    def _on_message(self, client: Any, userdata: Any, message: Any) -> None:
        parts = message.topic.split("/")
        if len(parts) not in (4, 5) or parts[2] not in (
                "NBIRTH", "NDEATH", "NDATA", "DBIRTH", "DDEATH", "DDATA"):
            return  # (commands, others' STATE)
        try:
            payload = Payload.FromString(message.payload)
        except Exception:  # (protobuf's DecodeError, or worse: never the host)
            with self.lock:
                self.counters["bad_messages"] += 1
            LOG.warning("fleet: %s: not a Sparkplug B payload", message.topic)
            return
        with self.lock:
            self.counters["messages"] += 1
            self._take(parts[1], parts[2], parts[3], parts[4] if len(parts) == 5 else None,
                       payload)
            self.version += 1

    # -- the state machine (under the lock) ---------------------------------------------------

    def _take(self, group: str, kind: str, name: str, device: str | None,
              payload: Any) -> None:
        node = self.nodes.setdefault((group, name), Node(group, name))
        values = {m.name: metric_value(m) for m in payload.metrics if m.name}
        now = now_ms()
        if kind == "NDEATH":
            if node.bdseq is not None and values.get("bdSeq") != node.bdseq:
                self.counters["stale_deaths"] += 1  # an older session's will
                return
            node.online, node.born, node.devices_live, node.since_ms = False, False, set(), now
            return
        node.updated_ms = now
        if kind == "NBIRTH":
            node.online, node.born, node.since_ms = True, True, now
            node.bdseq, node.seq = values.get("bdSeq"), payload.seq
            node.properties, node.devices, node.devices_live = values, {}, set()
            return
        if not node.born:  # data of a session it did not see born
            self._ask_rebirth(node)
            return
        if node.seq is not None and payload.seq != (node.seq + 1) % 256:
            self.counters["seq_gaps"] += 1
            LOG.warning("fleet: %s/%s: seq %s after %s: rebirth", group, name, payload.seq,
                        node.seq)
            node.born, node.devices_live = False, set()
            self._ask_rebirth(node, force=True)
            return
        node.seq = payload.seq
        if kind == "NDATA":
            node.properties.update(values)
        elif kind == "DBIRTH" and device is not None:
            node.devices[device] = values
            node.devices_live.add(device)
        elif kind == "DDATA" and device is not None and device in node.devices_live:
            node.devices[device].update(values)
        elif kind == "DDEATH" and device is not None:
            node.devices_live.discard(device)

    def _ask_rebirth(self, node: Node, force: bool = False) -> None:
        now = now_ms()
        if not force and now - node.asked_ms < REBIRTH_EVERY_S * 1000:
            return
        node.asked_ms = now
        self.counters["rebirths_asked"] += 1
        payload = Payload(timestamp=now)
        add_metric(payload, "Node Control/Rebirth", BOOLEAN, True, now)
        self.client.publish(f"{NAMESPACE}/{node.group}/NCMD/{node.node}",
                            payload.SerializeToString(), qos=0)
