"""Snapshots and other twin values as JSON-ready dicts (enums by name, floats finite)."""

from __future__ import annotations

import dataclasses
import enum
import math
import time
from typing import Any

from twin.record.faults import Fault
from twin.sync.snapshot import Snapshot


def plain(value: Any) -> Any:
    """dataclasses, enums, tuples and numpy scalars -> JSON types (inf/NaN -> None)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: plain(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, enum.Enum):
        return value.name.lower() if isinstance(value, enum.IntEnum) else value.value
    if isinstance(value, dict):
        return {str(k): plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    if hasattr(value, "item") and not isinstance(value, str | bytes):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def snapshot_json(snapshot: Snapshot) -> dict[str, Any]:
    """A snapshot as JSON. One clock convention in the whole API: `time` is wall-clock epoch
    seconds (as every event's `t` and every message's `time`); the control loop's own
    monotonic clock is named so: `monotonic_time` (s, for latencies on this machine)."""
    data: dict[str, Any] = plain(snapshot)
    data["monotonic_time"] = snapshot.time
    data["time"] = wall_time(snapshot.time)
    data["faults"] = [fault_json(f) for f in snapshot.faults]
    return data


def wall_time(monotonic: float) -> float:
    """A time on this machine's monotonic clock (the twin's) as wall-clock epoch seconds."""
    return time.time() - (time.monotonic() - monotonic)


def fault_json(fault: Fault) -> dict[str, Any]:
    """A fault as JSON, its times on the wall clock."""
    data: dict[str, Any] = plain(fault)
    data["first_time"], data["last_time"] = wall_time(fault.first_time), \
        wall_time(fault.last_time)
    if fault.acknowledged_time is not None:
        data["acknowledged_time"] = wall_time(fault.acknowledged_time)
    return data
