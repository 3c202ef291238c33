"""Snapshots and faults as JSON: their generated models' dumps (server/shapes.py), with the
API's one clock convention applied."""

from __future__ import annotations

import time
from typing import Any

from twin.record.faults import Fault
from twin.sync.snapshot import Snapshot

from .shapes import as_json


def snapshot_json(snapshot: Snapshot) -> dict[str, Any]:
    """A snapshot as JSON. One clock convention in the whole API: `time` is wall-clock epoch
    seconds (as every event's `t` and every message's `time`); the control loop's own
    monotonic clock is named so: `monotonic_time` (s, for latencies on this machine)."""
    data: dict[str, Any] = as_json(snapshot)
    data["monotonic_time"] = snapshot.time
    data["time"] = wall_time(snapshot.time)
    data["faults"] = [fault_json(f) for f in snapshot.faults]
    return data


def wall_time(monotonic: float) -> float:
    """A time on this machine's monotonic clock (the twin's) as wall-clock epoch seconds."""
    return time.time() - (time.monotonic() - monotonic)


def fault_json(fault: Fault) -> dict[str, Any]:
    """A fault as JSON, its times on the wall clock."""
    data: dict[str, Any] = as_json(fault)
    data["first_time"], data["last_time"] = wall_time(fault.first_time), \
        wall_time(fault.last_time)
    if fault.acknowledged_time is not None:
        data["acknowledged_time"] = wall_time(fault.acknowledged_time)
    return data
