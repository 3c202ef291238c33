"""The condition monitor: it watches the twin's snapshots (every cycle), measures each grip
and the link, keeps each asset's samples in the record, and raises an advisory when an
asset's trend says it is due for maintenance (docs/health.md).

    monitor = HealthMonitor(twin, recorder, layout)   # twin: the loop or its process
    monitor.health()                                  # every asset now
    monitor.maintenance("cup", by="alice")            # the cup was changed

What it measures, per grip that held (a pick): the evacuation time (from the suction's
command to the first cycle holding, s) and the vacuum the cup holds the piece with (the
mean over the hold's last `hold_window_s`, from `hold_after_s` after the seal at the
earliest, until the suction goes off, kPa gauge, from the gauge's zero); per grip that did
not hold, a count. Per grip, the vacuum gauge's zero: what it reads with the cup vented,
before the suction comes on (a gauge that drifts would otherwise pass for a cup that
wears, or hide one). Per run of each, the vacuum pump's and the input belt's hours running
since their service, as the controller drives them (its STATE's outputs). Per cycle: the
link's errors (CRC errors, the controller's receive overruns, every frame lost or refused:
their rate per hour sampled each `link_window_s`); each joint's travel, reversals and hours
powered, and per motion its following error (RMS and peak: watched, no limit, as a
stepper's load angle barely shows a reducer's friction: docs/health.md).
The samples are the record's (the health table), so a restart goes on from them; a
maintenance starts the asset afresh and resolves its advisory. It never commands the arm:
an advisory stops nothing."""

from __future__ import annotations

import math
import threading
from collections import deque
from dataclasses import asdict
from typing import Any, Protocol

from ..clock import Clock
from ..layout import CellLayout
from ..record.faults import FaultSpec, Severity
from ..record.store import Recorder
from ..sync.lifecycle import Lifecycle
from ..sync.monitor import Outcome
from ..sync.snapshot import Snapshot
from ..sync.station import Belt
from .assets import Asset, AssetHealth, HealthSettings, Metric, MetricTrend


class Watched(Protocol):
    """What the monitor needs of the twin (the loop, its process proxy, a recorded twin)."""

    def snapshot(self) -> Snapshot | None: ...
    def on_snapshot(self, callback: Any) -> None: ...
    def raise_fault(self, spec: FaultSpec, details: dict[str, Any]) -> Any: ...
    def resolve_fault(self, code: str, how: str) -> Any: ...


HEALTH_FAULTS: dict[str, FaultSpec] = {spec.code: spec for spec in (
    FaultSpec("CUP_WORN", Severity.ADVISORY, None, "health",
              "the suction cup is due for a change: {why} (RUL ~{rul:.0f} picks{hours})",
              "maintenance done: the cup changed (the health panel)"),
    FaultSpec("GAUGE_DRIFT", Severity.ADVISORY, None, "health",
              "the vacuum gauge's zero drifts: {why} (RUL ~{rul:.0f} grips{hours}); the cup's "
              "figures are read from its zero meanwhile", "maintenance done: the gauge "
              "zeroed again (the health panel)"),
    FaultSpec("PUMP_SERVICE", Severity.ADVISORY, None, "health",
              "the vacuum pump is due for its service: {why} (RUL ~{rul:.0f} grips{hours})",
              "maintenance done: the pump serviced (the health panel)"),
    FaultSpec("BELT_SERVICE", Severity.ADVISORY, None, "health",
              "the input belt is due for its service: {why} (RUL ~{rul:.0f} runs{hours})",
              "maintenance done: the belt serviced (the health panel)"),
    FaultSpec("LINK_DEGRADED", Severity.ADVISORY, None, "health",
              "the serial link's errors rise: {why} (RUL ~{rul:.0f} windows{hours}); look at "
              "its cable, connectors and screen before it fails",
              "maintenance done: the link's cable seen to (the health panel)"),
)}
#: the asset each advisory is about (each can be said maintained)
ADVISED = {"cup": "CUP_WORN", "vacuum_gauge": "GAUGE_DRIFT", "vacuum_pump": "PUMP_SERVICE",
           "input_belt": "BELT_SERVICE", "link": "LINK_DEGRADED"}
#: the joints' assets; a move's following error counts once it ran this many cycles; a joint
#: turns when it runs faster than this the other way (rad/s); powered: the drives on
JOINTS, MOVE_CYCLES, TURNING_RAD_S = ("j1", "j2", "j3", "j4"), 5, 0.05
POWERED = (Lifecycle.ENABLED, Lifecycle.MOVING, Lifecycle.JOGGING, Lifecycle.HOMING)
#: the gauge's zero is read this long after the suction went off (s: vented to 0.2 % of a
#: held vacuum, the valve's time constant 0.08 s), from up to ZERO_READINGS cycles
VENTED_S, ZERO_READINGS = 0.5, 30


class HealthMonitor:
    """Each asset's health from the twin's snapshots (see the module's docstring)."""

    def __init__(self, twin: Watched, recorder: Recorder, layout: CellLayout,
                 settings: HealthSettings | None = None) -> None:
        self.twin = twin
        self.recorder = recorder
        self.clock: Clock = recorder.clock
        self.settings = s = settings or HealthSettings()
        cup = layout.cup
        self._lock = threading.Lock()
        self.assets = {
            "cup": Asset("cup", "picks", (
                Metric("held_kpa", "kPa", cup.worn_kpa, +1),
                Metric("evacuation_s", "s", cup.worn_evacuation_s, +1)), s,
                counters={"failed_grips": 0.0, "pump_on_s": 0.0}),
        }
        self.assets["vacuum_gauge"] = Asset("vacuum_gauge", "grips", (
            Metric("zero_kpa", "kPa", cup.gauge_zero_kpa, +1),), s)
        self.assets["vacuum_pump"] = Asset("vacuum_pump", "grips", (
            Metric("hours_on", "h", cup.pump_service_h, +1),), s,
            counters={"hours_on": 0.0, "starts": 0.0})
        # the input belt's hours running (as the controller drives it), a sample a run (its
        # time in one mode: index or flush)
        self.assets["input_belt"] = Asset("input_belt", "runs", (
            Metric("hours_run", "h", layout.input.service_h, +1),), s,
            counters={"hours_run": 0.0, "indexes": 0.0, "flushes": 0.0})
        # the link's errors (every frame lost or refused: LinkStats.errors) per hour over each
        # window of link_window_s watched
        self.assets["link"] = Asset("link", "windows", (
            Metric("errors_per_h", "/h", layout.link_errors_per_h, +1),), s,
            counters=dict.fromkeys(("hours", "crc_errors", "rx_overruns", "errors",
                                    "crc_errors_per_h", "rx_overruns_per_h", "errors_per_h"),
                                   0.0))
        for j in JOINTS:  # watched, no limits: a reducer's friction barely moves a load angle
            self.assets[j] = Asset(j, "moves", (
                Metric("following_rms", "rad", None), Metric("following_peak", "rad", None)),
                s, counters=dict.fromkeys(("travel_rad", "reversals", "hours_powered"), 0.0))
        for asset in self.assets.values():
            self._load(asset)
        self._window = (0.0, 0)  # the link's current window: s watched, errors in it
        self._last: Snapshot | None = None
        # a grip: when the suction came on, when it held, (time, kPa) readings since
        self._grip: tuple[float, float | None, list[tuple[float, float]]] | None = None
        self._off_since: float | None = None  # when the suction went off (s, the twin's)
        self._vented: deque[float] = deque(maxlen=ZERO_READINGS)  # readings at atmosphere
        self._zero = 0.0  # the gauge's last zero reading, kPa: the cup's figures from it
        self._move: tuple[int, list[float], list[float], int] | None = None  # id, sums, peaks
        self._turning = [0] * len(JOINTS)  # each joint's last direction (+1, -1; 0: none yet)
        self._advised: dict[str, int] = {}  # asset -> its count when last advised
        twin.on_snapshot(self._observe)

    # -- the API (any thread) ------------------------------------------------------------------

    def health(self) -> list[AssetHealth]:
        with self._lock:
            return [asset.health() for asset in self.assets.values()]

    def trends(self, name: str) -> tuple[MetricTrend, ...]:
        """`name`'s metrics' recent samples and trends; KeyError for an unknown asset."""
        with self._lock:
            return self.assets[name].trends()

    def maintenance(self, name: str, by: str) -> AssetHealth:
        """`name`'s maintenance is done (by `by`, now): it starts afresh, its counters at zero,
        its advisory resolved. KeyError for an unknown asset."""
        with self._lock:
            asset = self.assets[name]
            asset.maintained(self.clock.wall(), by, dict.fromkeys(asset.counters, 0.0))
            self._advised.pop(name, None)
            if name == "link":
                self._window = (0.0, 0)
            self.recorder.health(name, 0, {"maintenance": by})
            self.recorder.event("maintenance", "health", f"{name}: maintenance done by {by}",
                                asset=name, by=by)
            health = asset.health()
        if name in ADVISED:
            self.twin.resolve_fault(ADVISED[name], f"maintenance done by {by}")
        return health

    # -- watching (the publishing thread) ------------------------------------------------------

    def _observe(self) -> None:
        snapshot = self.twin.snapshot()
        last = self._last
        if snapshot is None or (last is not None and snapshot.seq <= last.seq):
            return
        self._last = snapshot
        if last is None:
            return
        with self._lock:
            self._link(last, snapshot)
            if last.suction:
                self.assets["cup"].counters["pump_on_s"] += snapshot.time - last.time
            self._outputs(last, snapshot)
            self._gauge(last, snapshot)
            self._joints(last, snapshot)
            sample = self._cup(snapshot)
            if sample is not None:
                self._add(self.assets["cup"], sample)

    def _outputs(self, last: Snapshot, s: Snapshot) -> None:
        """The pump's and the input belt's hours running and their starts, as the controller
        drives them (STATE's outputs: not what the twin asked); the pump's sample as it stops,
        the belt's as a run in one mode (index, flush) ends."""
        dt_h = (s.time - last.time) / 3600.0
        pump, belt = self.assets["vacuum_pump"], self.assets["input_belt"]
        was, now = last.outputs, s.outputs
        if was.pump:
            pump.counters["hours_on"] += dt_h
        if now.pump and not was.pump:
            pump.counters["starts"] += 1
        elif was.pump and not now.pump:  # a grip ends: the pump's sample
            self._add(pump, {"hours_on": pump.counters["hours_on"]})
        if was.belt != Belt.STOP:
            belt.counters["hours_run"] += dt_h
        if now.belt != was.belt and now.belt != Belt.STOP:
            belt.counters["indexes" if now.belt == Belt.INDEX else "flushes"] += 1
        if was.belt != Belt.STOP and now.belt != was.belt:  # a run ends: the belt's sample
            self._add(belt, {"hours_run": belt.counters["hours_run"]})

    def _gauge(self, last: Snapshot, s: Snapshot) -> None:
        """The gauge's zero: what it reads with the cup vented (from VENTED_S after the
        suction went off until it comes on again), taken as the suction comes on."""
        if not s.suction:
            self._off_since = s.time if last.suction or self._off_since is None \
                else self._off_since
            if s.time - self._off_since >= VENTED_S:
                self._vented.append(s.vacuum_kpa)
            return
        if last.suction or len(self._vented) < 5:
            return
        self._zero = sum(self._vented) / len(self._vented)
        self._vented.clear()
        self._add(self.assets["vacuum_gauge"], {"zero_kpa": abs(self._zero)})

    def _joints(self, last: Snapshot, s: Snapshot) -> None:
        """Each joint's travel, reversals and hours powered; its following error (command
        less estimate) over each motion, as the motion's sample when it ends."""
        powered = s.lifecycle in POWERED
        for i, j in enumerate(JOINTS):
            counters = self.assets[j].counters
            if powered:
                counters["hours_powered"] += (s.time - last.time) / 3600.0
                counters["travel_rad"] += abs(s.q[i] - last.q[i])
            if abs(s.qd[i]) > TURNING_RAD_S:
                way = 1 if s.qd[i] > 0 else -1
                counters["reversals"] += self._turning[i] == -way
                self._turning[i] = way
        running = s.motion if s.motion is not None and s.motion.outcome == Outcome.RUNNING \
            else None
        move = self._move
        if move is not None and (running is None or running.id != move[0]):
            self._move = None
            if move[3] >= MOVE_CYCLES:
                for i, j in enumerate(JOINTS):
                    self._add(self.assets[j], {"following_rms": math.sqrt(move[1][i] / move[3]),
                                               "following_peak": move[2][i]})
        if running is None:
            return
        if self._move is None:
            self._move = (running.id, [0.0] * len(JOINTS), [0.0] * len(JOINTS), 0)
        _, sums, peaks, cycles = self._move
        for i in range(len(JOINTS)):
            error = abs(s.q_command[i] - s.q[i])
            sums[i] += error * error
            peaks[i] = max(peaks[i], error)
        self._move = (running.id, sums, peaks, cycles + 1)

    def _cup(self, s: Snapshot) -> dict[str, float | None] | None:
        """Follow a grip; its sample when it ends (None meanwhile, and for a failed one)."""
        if self._grip is None:
            if s.suction:
                self._grip = (s.time, s.time if s.holding else None, [])
            return None
        on, held, kpa = self._grip
        if s.suction:
            if held is None and s.holding:
                self._grip = (on, s.time, kpa)
            elif held is not None and s.holding and s.time - held >= self.settings.hold_after_s:
                kpa.append((s.time, s.vacuum_kpa))
            return None
        self._grip = None
        if held is None:
            self.assets["cup"].counters["failed_grips"] += 1
            return None
        # the level it settled to: the hold's last hold_window_s (the seal's transient gone)
        steady = [v for t, v in kpa if t >= kpa[-1][0] - self.settings.hold_window_s] \
            if kpa else []
        return {"evacuation_s": held - on, "held_kpa": sum(steady) / len(steady) - self._zero
                if len(steady) >= 5 else None}

    def _link(self, last: Snapshot, s: Snapshot) -> None:
        """The link's errors, their rates over the hours it has been watched since its
        maintenance, and each window's rate (errors an hour) as its sample."""
        link = self.assets["link"]
        counters, dt = link.counters, s.time - last.time
        counters["hours"] += dt / 3600.0
        errors = counters["errors"]
        for key, before, now in (
                ("crc_errors", last.link.crc_errors, s.link.crc_errors),
                ("rx_overruns", last.link.controller_rx_overruns,
                 s.link.controller_rx_overruns),
                ("errors", last.link.errors, s.link.errors)):
            counters[key] += max(now - before, 0)  # (a new port counts from zero)
            counters[f"{key}_per_h"] = counters[key] / max(counters["hours"], 1e-9)
        watched = self._window[0] + dt
        seen = self._window[1] + int(counters["errors"] - errors)  # (this snapshot's new ones)
        if watched < self.settings.link_window_s:
            self._window = (watched, seen)
            return
        self._window = (0.0, 0)
        self._add(link, {"errors_per_h": seen * 3600.0 / watched})

    def _add(self, asset: Asset, sample: dict[str, float | None]) -> None:
        asset.add(sample, self.clock.wall())
        self.recorder.health(asset.name, asset.count, {**sample, "counters": asset.counters})
        code = ADVISED.get(asset.name)
        if code is None:
            return
        health = asset.health()
        if not health.advise:
            return
        since = self._advised.get(asset.name)
        if since is not None and asset.count - since < self.settings.repeat:
            return
        self._advised[asset.name] = asset.count
        rul = health.rul or 0.0
        hours = "" if health.rul_hours is None else f", ~{health.rul_hours:.1f} h" \
            if health.rul_hours >= 1.0 else f", ~{health.rul_hours * 60.0:.0f} min"
        self.twin.raise_fault(HEALTH_FAULTS[code], {
            "why": health.advise, "rul": rul, "hours": hours, "asset": asset.name,
            "count": asset.count, "rul_hours": health.rul_hours})

    # -- the record ----------------------------------------------------------------------------

    def _load(self, asset: Asset) -> None:
        """Go on from the record: the asset's samples since its last maintenance."""
        mark, head, tail = self.recorder.health_history(asset.name, self.settings.baseline,
                                                        self.settings.window)
        by = mark["data"].get("maintenance", "") if mark else ""
        asset.maintained(mark["t"] if mark else None, str(by), asset.counters)
        for row in head:  # the baseline's samples first, then the recent ones after them
            asset.first_from(row["data"])
        for row in tail:
            asset.recent_from(row["n"], row["data"], row["t"])
        if tail:
            asset.count = int(tail[-1]["n"])
            asset.counters.update(tail[-1]["data"].get("counters", {}))


def health_json(health: AssetHealth) -> dict[str, Any]:
    """An asset's health as JSON (its metrics a list, as a report read back has them)."""
    shape = asdict(health)
    return {**shape, "metrics": list(shape["metrics"])}
