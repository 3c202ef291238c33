"""The gateway's live values: the telemetry's snapshots, the cell's state and its PackML
and OEE figures written into the address space with their source timestamps and statuses
(Bad_NoCommunication while the feed is lost, Uncertain while the twin says it is stale)."""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any, cast

from asyncua import Server, ua

from .alarms import Alarms
from .space import AUTOMATIC, CELL_VARIABLES, DEFAULTS, MANUAL_REDUCED_SPEED, Space


def _when(epoch: float | None) -> ua.DateTime:
    """A source timestamp: the telemetry's time (epoch s), or now."""
    return cast(ua.DateTime, datetime.fromtimestamp(epoch, UTC) if epoch else datetime.now(UTC))


def status_code(code: int) -> ua.StatusCode:
    """An OPC UA status code from its number."""
    return ua.StatusCode(ua.UInt32(code))


class Values:
    """What the feeds read, written into `space`'s nodes (and the faults into `alarms`)."""

    def __init__(self, server: Server, space: Space, alarms: Alarms) -> None:
        self.server, self.space, self.alarms = server, space, alarms

    async def _write(self, node: Any, value: Any, variant: ua.VariantType,
                     status: int = ua.StatusCodes.Good, when: float | None = None) -> None:
        await self.server.write_attribute_value(node.nodeid, ua.DataValue(
            ua.Variant(value, variant), StatusCode=status_code(status),
            SourceTimestamp=_when(when), ServerTimestamp=_when(None)))

    async def lost(self) -> None:
        """Every live value: Bad_NoCommunication (at start, and while the feed is lost)."""
        bad = ua.StatusCodes.BadNoCommunication
        for node in (*self.space.positions, *self.space.speeds):
            await self._write(node, 0.0, ua.VariantType.Double, bad)
        for name, node in self.space.safety.items():
            await self._write(node, *((MANUAL_REDUCED_SPEED, ua.VariantType.Int32)
                                      if name == "OperationalMode"
                                      else (False, ua.VariantType.Boolean)), bad)
        for name, node in self.space.cell.items():  # (the last value kept, if it had one)
            variant = CELL_VARIABLES[name][0]
            last = (await node.read_data_value(raise_on_bad_status=False)).Value
            await self._write(node, DEFAULTS[variant] if last is None or last.Value is None
                              else last.Value, variant, bad)
        await self.alarms.lost()

    async def state(self, data: dict[str, Any], mode: str | None) -> None:
        """One telemetry snapshot (snapshot_json's shape) into the arm's nodes."""
        status = ua.StatusCodes.UncertainNoCommunicationLastUsableValue if data.get("stale") \
            else ua.StatusCodes.Good
        when = data.get("time")
        for node, value in zip(self.space.positions, data["q"], strict=True):
            await self._write(node, float(value), ua.VariantType.Double, status, when)
        for node, value in zip(self.space.speeds, data["qd"], strict=True):
            await self._write(node, float(value), ua.VariantType.Double, status, when)
        safety = self.space.safety
        estop = bool(data.get("estop_button")) or data.get("controller") == "ESTOP" or \
            data.get("lifecycle") == "estop"
        await self._write(safety["EmergencyStop"], estop, ua.VariantType.Boolean, status, when)
        await self._write(safety["ProtectiveStop"], data.get("lifecycle") == "fault",
                          ua.VariantType.Boolean, status, when)
        if mode is not None:
            await self._write(safety["OperationalMode"],
                              AUTOMATIC if mode == "auto" else MANUAL_REDUCED_SPEED,
                              ua.VariantType.Int32, ua.StatusCodes.Good, when)
        cell = self.space.cell
        await self._write(cell["Lifecycle"], str(data.get("lifecycle", "")),
                          ua.VariantType.String, status, when)
        await self._write(cell["ActiveFaults"], ",".join(f["code"] for f in data["faults"]),
                          ua.VariantType.String, status, when)
        await self.alarms.faults(data["faults"])

    async def cell(self, data: dict[str, Any], mode: str) -> None:
        """GET /cell's answer into the cell's nodes."""
        cell, when = self.space.cell, data.get("time")
        counts = data["metrics"]["counts"]
        piece = data.get("piece")
        prompt = data.get("prompt")
        values: dict[str, tuple[Any, ua.VariantType]] = {
            "RunState": (data["run_state"], ua.VariantType.String),
            "Phase": (data["phase"], ua.VariantType.String),
            "PieceInHand": (int(piece["id"]) if isinstance(piece, dict) and "id" in piece
                            else -1, ua.VariantType.Int64),
            "Placed": (int(counts["placed"]), ua.VariantType.Int64),
            "Scrapped": (int(counts["scrapped"]), ua.VariantType.Int64),
            "Failed": (int(counts["failed"]), ua.VariantType.Int64),
            "PicksPerMinute": (float(data["metrics"]["picks_per_minute"] or 0.0),
                               ua.VariantType.Double),
            "Mode": (mode, ua.VariantType.String),
            "Prompt": (prompt.get("code", "") if isinstance(prompt, dict) else str(prompt or ""),
                       ua.VariantType.String)}
        for name, (value, variant) in values.items():
            await self._write(cell[name], value, variant, ua.StatusCodes.Good, when)

    async def line(self, data: dict[str, Any]) -> None:
        """GET /cell/line's answer into the cell's PackML and OEE nodes (a figure not defined
        yet, no Execute time or no piece handled, reads Bad_WaitingForInitialData)."""
        cell, shift = self.space.cell, data["shift"]
        good, waiting = ua.StatusCodes.Good, ua.StatusCodes.BadWaitingForInitialData
        await self._write(cell["PackMLState"], data["state"], ua.VariantType.String)
        await self._write(cell["PackMLStateCurrent"], int(data["state_current"]),
                          ua.VariantType.Int32)
        await self._write(cell["UnitMode"], data["unit_mode"], ua.VariantType.String)
        await self._write(cell["ShiftStart"], _when(shift["start"]), ua.VariantType.DateTime)
        for name, key in (("Availability", "availability"), ("Performance", "performance"),
                          ("Quality", "quality"), ("OEE", "oee")):
            value = shift[key]
            await self._write(cell[name], float(value or 0.0), ua.VariantType.Double,
                              good if value is not None else waiting)

    async def health(self, assets: list[dict[str, Any]]) -> None:
        """GET /health/assets' answer into the cup's, the gauge's, the pump's, the belt's and
        the link's nodes (a figure not measured yet reads Bad_WaitingForInitialData)."""
        cell = self.space.cell
        named = {a["name"]: a for a in assets}
        cup = named["cup"]
        figures = {m["name"]: m["value"] for m in cup["metrics"]}
        good, waiting = ua.StatusCodes.Good, ua.StatusCodes.BadWaitingForInitialData
        await self._write(cell["CupPicks"], int(cup["count"]), ua.VariantType.Int64)
        await self._write(cell["PumpHours"], float(named["vacuum_pump"]["counters"]["hours_on"]),
                          ua.VariantType.Double)
        await self._write(cell["BeltHours"], float(named["input_belt"]["counters"]["hours_run"]),
                          ua.VariantType.Double)
        for name, value in (("CupHeldVacuum", figures.get("held_kpa")),
                            ("CupEvacuationTime", figures.get("evacuation_s")),
                            ("CupRUL", cup["rul"]),
                            ("GaugeZero", named["vacuum_gauge"]["metrics"][0]["value"]),
                            ("LinkErrorRate", named["link"]["metrics"][0]["value"])):
            await self._write(cell[name], float(value or 0.0), ua.VariantType.Double,
                              good if value is not None else waiting)
        for asset, node in (("cup", "CupAdvisory"), ("vacuum_gauge", "GaugeAdvisory"),
                            ("vacuum_pump", "PumpAdvisory"), ("input_belt", "BeltAdvisory"),
                            ("link", "LinkAdvisory")):
            await self._write(cell[node], named[asset]["advise"], ua.VariantType.String)
