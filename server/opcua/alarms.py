"""The twin's faults as OPC UA Alarms & Conditions (Part 9), and the record's events as
events, all emitted by the Server object (where a PLC's or an HMI's alarm list subscribes).

Each active fault is one condition of AlarmConditionType, named by its code (ConditionName),
its ConditionId the node Alarms/<CODE>: Severity from the catalogue's (SEVERITY), ActiveState
the fault's condition (its cause still present), AckedState and ClientUserId who
acknowledged it, Retain while the twin keeps it. An event is sent when any of these change;
a fault the twin resets is sent once more, inactive, acknowledged and not retained. While the
server's telemetry is lost each retained condition is sent again with Quality
Bad_NoCommunication, and on its return every condition as the twin has it. ConditionRefresh
is asyncua's (the retained conditions, between RefreshStart and RefreshEnd events).

Each row of the record's events is a BaseEventType event (Message, SourceName the row's
source, Time when it was recorded, Severity EVENT_SEVERITY), sent once: the rows the twin
had before the gateway's first connection are not sent.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

from asyncua import Node, Server, ua
from asyncua.common import event_objects
from asyncua.server.event_generator import EventGenerator

from .space import Space, nid

#: the catalogue's severities as OPC UA's (1..1000; Part 9's bands: low, medium, high, urgent)
SEVERITY = {"info": 200, "advisory": 300, "warning": 400, "error": 700, "critical": 900}
#: the record's events' severity
EVENT_SEVERITY = 100


@dataclass
class Condition:
    """One fault's condition: its generator holds the event last sent (asyncua keeps it for
    ConditionRefresh while it is retained)."""

    code: str
    node: Node  # its ConditionId
    generator: EventGenerator
    fault_id: int = 0
    acked: bool = False
    seen: tuple[Any, ...] = ()  # what, when it changes, sends an event
    comment: str = ""  # the last Acknowledge's comment

    @property
    def event_id(self) -> bytes:
        """The EventId of the event last sent (an Acknowledge names it)."""
        value = self.generator.event.EventId
        return bytes(value.Value if isinstance(value, ua.Variant) else value or b"")


def _time(epoch: float | None) -> datetime | None:
    return datetime.fromtimestamp(epoch, UTC) if epoch else None


def _two_state(name: str, value: bool, true: str, false: str, when: float | None,
               event: Any) -> None:
    """A TwoStateVariable's fields of `event`: its text, Id, state names, transition time."""
    event.add_variable(name, ua.LocalizedText(true if value else false),
                       ua.VariantType.LocalizedText)
    event.add_property(f"{name}/Id", value, ua.VariantType.Boolean)
    event.add_property(f"{name}/TrueState", ua.LocalizedText(true), ua.VariantType.LocalizedText)
    event.add_property(f"{name}/FalseState", ua.LocalizedText(false),
                       ua.VariantType.LocalizedText)
    event.add_property(f"{name}/TransitionTime", _time(when), ua.VariantType.DateTime)


class Alarms:
    """The faults' conditions and the record's events on `server`."""

    def __init__(self, server: Server, space: Space) -> None:
        self.server = server
        self.space = space
        self.conditions: dict[str, Condition] = {}
        self.last_event: int | None = None  # the last record row sent (None: none seen yet)
        self.events: EventGenerator | None = None
        self.counters = {"alarm_events": 0, "record_events": 0}

    async def _generator(self, event: event_objects.BaseEvent) -> EventGenerator:
        generator = EventGenerator(self.server.iserver.isession)
        # the Server object's GeneratesEvent reference: once a type
        await generator.init(event, ua.ObjectIds.Server, add_generates_event=False)
        return generator

    async def _condition(self, code: str) -> Condition:
        condition = self.conditions.get(code)
        if condition is None:
            assert self.space.alarms is not None and self.space.system is not None
            ident = nid(f"Alarms.{code}", self.space.index)
            node = self.server.get_node(ident)
            try:
                await node.read_browse_name()
            except ua.UaStatusCodeError:  # (its first fault: the node stays for the next)
                node = await self.space.alarms.add_object(
                    ident, ua.QualifiedName(code, self.space.index))
            event = event_objects.AlarmCondition(sourcenode=self.space.system.nodeid)
            event.add_property("NodeId", node.nodeid, ua.VariantType.NodeId)
            generator = await self._generator(event)
            condition = self.conditions[code] = Condition(code, node, generator)
        return condition

    async def _send(self, condition: Condition, fault: dict[str, Any], quality: int,
                    retain: bool) -> None:
        event = condition.generator.event
        last = event.Severity
        event.Severity = SEVERITY.get(str(fault.get("severity")), 500)
        event.add_variable("LastSeverity", last or event.Severity, ua.VariantType.UInt16)
        event.SourceName = str(fault.get("source", ""))
        event.ConditionName = condition.code
        event.ConditionClassId = nid(ua.ObjectIds.ProcessConditionClassType, 0)
        event.ConditionClassName = ua.LocalizedText("Process")
        event.BranchId = ua.NodeId()
        event.Retain = retain
        event.add_variable("Quality", ua.StatusCode(ua.UInt32(quality)),
                           ua.VariantType.StatusCode)
        acked = bool(fault.get("acknowledged"))
        _two_state("EnabledState", True, "Enabled", "Disabled", None, event)
        _two_state("ActiveState", bool(fault.get("condition_active")), "Active", "Inactive",
                   fault.get("first_time"), event)
        _two_state("AckedState", acked, "Acknowledged", "Unacknowledged",
                   fault.get("acknowledged_time"), event)
        event.ClientUserId = str(fault.get("acknowledged_by", ""))
        event.add_variable("Comment", ua.LocalizedText(condition.comment),
                           ua.VariantType.LocalizedText)
        event.SuppressedOrShelved = False
        condition.acked = acked
        self.counters["alarm_events"] += 1
        await condition.generator.trigger(time_attr=_time(fault.get("last_time")),
                                          message=str(fault.get("message", condition.code)))

    async def faults(self, faults: list[dict[str, Any]]) -> None:
        """The twin's active faults (fault_json's shape), as its telemetry has them now."""
        present = {str(f["code"]): f for f in faults}
        for code, fault in present.items():
            condition = await self._condition(code)
            seen = (fault["id"], fault.get("acknowledged"), fault.get("condition_active"),
                    fault.get("severity"))
            if seen != condition.seen:
                condition.fault_id, condition.seen = int(fault["id"]), seen
                await self._send(condition, fault, ua.StatusCodes.Good, True)
        for code in [c for c in self.conditions if c not in present]:
            condition = self.conditions.pop(code)  # reset: its last event, not retained
            last = {"code": code, "severity": _severity_name(condition), "acknowledged": True,
                    "condition_active": False, "message": f"{code}: reset",
                    "source": condition.generator.event.SourceName,
                    "acknowledged_by": condition.generator.event.ClientUserId}
            await self._send(condition, last, ua.StatusCodes.Good, False)

    async def lost(self) -> None:
        """The telemetry is lost: each condition once more, its Quality Bad_NoCommunication
        (and every one sent again when the telemetry returns)."""
        for condition in self.conditions.values():
            if condition.seen:
                event = condition.generator.event
                fault = {"severity": _severity_name(condition), "source": event.SourceName,
                         "acknowledged": condition.acked,
                         "condition_active": getattr(event, "ActiveState/Id"),
                         "acknowledged_by": event.ClientUserId,
                         "message": f"{condition.code}: the twin's telemetry is lost"}
                condition.seen = ()
                await self._send(condition, fault, ua.StatusCodes.BadNoCommunication, True)

    def find(self, condition_id: ua.NodeId) -> Condition | None:
        """The condition whose ConditionId is `condition_id`, if it is active."""
        return next((c for c in self.conditions.values() if c.node.nodeid == condition_id),
                    None)

    async def record(self, rows: list[dict[str, Any]]) -> None:
        """Rows of the record's events (RecordRow's shape, oldest first)."""
        if self.last_event is None:  # the first connection's start: the twin's past
            self.last_event = max((int(r["id"]) for r in rows), default=0)
            return
        if self.events is None:
            self.events = await self._generator(event_objects.BaseEvent())
        for row in rows:
            if int(row["id"]) <= self.last_event:
                continue
            self.last_event = int(row["id"])
            event = self.events.event
            event.Severity = EVENT_SEVERITY
            event.SourceName = str(row.get("source", ""))
            self.counters["record_events"] += 1
            await self.events.trigger(time_attr=_time(float(row["t"])),
                                      message=f"{row.get('kind', '')}: {row.get('message', '')}")


def _severity_name(condition: Condition) -> str:
    """The catalogue's name of the severity last sent for `condition`."""
    return next((name for name, value in SEVERITY.items()
                 if value == condition.generator.event.Severity), "error")
