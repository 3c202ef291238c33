"""Condition monitoring (twin/health/): the robust trend, an asset's remaining useful life, and
a cup wearing on the emulated cell in virtual time, raising its advisory before it fails."""

from __future__ import annotations

import itertools
import json
import random
import sqlite3
import statistics
from dataclasses import replace

import numpy as np
import pytest

from twin.clock import VirtualClock
from twin.emulator.vacuum import VacuumModel
from twin.errors import InvalidInput
from twin.health.assets import Asset, HealthSettings, Metric
from twin.health.monitor import HEALTH_FAULTS, HealthMonitor
from twin.health.trend import crossing, theil_sen
from twin.layout import load_layout
from twin.lockstep import Lockstep
from twin.record.faults import Severity
from twin.record.store import Recorder
from twin.scenario import run
from twin.sync.lifecycle import Lifecycle


def reference_theil_sen(x: list[float], y: list[float]) -> tuple[float, float]:
    """Sen's estimator as written: the median of the pairwise slopes, in plain Python."""
    slopes = [(y[j] - y[i]) / (x[j] - x[i])
              for i, j in itertools.combinations(range(len(x)), 2) if x[j] != x[i]]
    slope = statistics.median(slopes)
    return slope, statistics.median(v - slope * u for u, v in zip(x, y, strict=True))


def test_the_trend_is_sen_s_estimator_and_shrugs_off_wild_samples():
    rng = random.Random(4)
    x = [float(i) for i in range(60)] + [float(rng.randrange(60)) for _ in range(20)]
    y = [0.3 * u - 2.0 + rng.gauss(0.0, 0.05) for u in x]
    for k in rng.sample(range(len(y)), 15):  # 19 % wild
        y[k] += rng.choice((-1.0, 1.0)) * rng.uniform(5.0, 50.0)
    slope, intercept = theil_sen(np.array(x), np.array(y))
    expected = reference_theil_sen(x, y)
    assert slope == pytest.approx(expected[0], abs=1e-12)
    assert intercept == pytest.approx(expected[1], abs=1e-12)
    assert slope == pytest.approx(0.3, abs=0.01)  # least squares is thrown far off by them
    assert abs(np.polyfit(x, y, 1)[0] - 0.3) > 3 * abs(slope - 0.3)


@pytest.mark.parametrize(("x", "y", "says"), [
    ([1.0, 2.0], [1.0], "one length"), ([1.0, 1.0], [1.0, 2.0], "two distinct"),
    ([1.0, float("nan")], [1.0, 2.0], "finite"), ([[1.0, 2.0]], [[1.0, 2.0]], "1-D")])
def test_a_trend_of_bad_samples_is_refused(x, y, says):
    with pytest.raises(InvalidInput, match=says):
        theil_sen(np.array(x), np.array(y))


def test_a_line_meets_its_limit_only_heading_that_way():
    assert crossing(0.5, -70.0, -50.0, +1) == pytest.approx(40.0)
    assert crossing(-0.5, -70.0, -50.0, +1) is None  # getting better
    assert crossing(0.0, -70.0, -50.0, +1) is None
    assert crossing(-2.0, 100.0, 20.0, -1) == pytest.approx(40.0)


def asset(**settings: int) -> Asset:
    return Asset("cup", "picks", (Metric("held_kpa", "kPa", -50.0, +1),),
                 HealthSettings(**settings))


def test_a_wearing_asset_s_rul_is_where_its_trend_meets_the_limit():
    cup = asset(baseline=10, trust=20, window=50, horizon=30)
    rng = random.Random(1)
    for n in range(1, 121):  # -75 kPa new, 0.2 kPa a pick weaker: -50 at pick 125
        cup.add({"held_kpa": -75.0 + 0.2 * n + rng.gauss(0.0, 0.1)}, 6.0 * n)
        health = cup.health()
        if n < 20:
            assert health.rul is None  # too few samples to trust a trend
    assert health.metrics[0].baseline == pytest.approx(-75.0 + 0.2 * 5.5, abs=0.1)
    assert health.metrics[0].slope == pytest.approx(0.2, abs=0.005)
    assert health.rul == pytest.approx(5.0, abs=1.5)
    assert health.rul_hours == pytest.approx(health.rul * 6.0 / 3600.0)
    assert "heads for its limit" in health.advise
    cup.add({"held_kpa": -49.0}, 726.0)
    cup.add({"held_kpa": -49.0}, 732.0)
    cup.add({"held_kpa": -49.0}, 738.0)
    assert cup.health().rul == 0.0 and "past its limit" in cup.health().advise


def test_a_trend_at_its_limit_is_not_said_to_be_a_value_past_it():
    """A rate that jumped in its last samples: its line is past the limit, the median of its
    last samples (what it reads) is not."""
    link = Asset("link", "windows", (Metric("errors_per_h", "/h", 3600.0, +1),),
                 HealthSettings(baseline=3, trust=5, window=12))
    for n, rate in enumerate((0.0, 0.0, 0.0, 0.0, 3000.0, 5400.0), 1):
        link.add({"errors_per_h": rate}, 4.0 * n)
    health = link.health()
    assert health.metrics[0].value == 0.0 and health.rul == 0.0
    assert health.advise == "errors_per_h 0 /h: its trend is at its limit 3600"


def test_a_steady_asset_with_noise_is_never_advised():
    cup = asset(baseline=10, trust=20, window=200, horizon=300)
    rng = random.Random(2)
    for n in range(1, 2001):
        cup.add({"held_kpa": -72.0 + rng.gauss(0.0, 0.3)}, float(n))
        assert not cup.health().advise, n


@pytest.mark.parametrize("bad", [{"baseline": 1}, {"trust": 500}, {"horizon": 0},
                                 {"hold_after_s": -1.0}, {"hold_window_s": 0.0}])
def test_bad_health_settings_are_refused(bad):
    with pytest.raises(ValueError, match="out of range"):
        HealthSettings(**bad)


WEARING = """
[run]
seed = 5
pieces = 12
max_time = 600.0
[line]
scrap = 0.3
holed = 0.0
unknown = 0.0
[health]
baseline = 3
trust = 5
window = 12
horizon = 6
repeat = 2
[[fault]]
at = 0.0
cmd = "faults"
wear_per_grip = 0.05
tear_at = 0.55
rate_kpa_per_h = 100.0
offset_kpa = 0.5
"""


@pytest.mark.lockstep
def test_a_wearing_cup_is_advised_before_its_seal_tears_and_the_monitor_reads_its_wear(
        tmp_path):
    """A cup that wears to a torn seal in a dozen picks, read through a vacuum gauge whose
    zero drifts (0.5 kPa off, 100 kPa/h more): both advised, the cup's figures read from the
    gauge's zero as the cup truly wore."""
    path = tmp_path / "wear.toml"
    path.write_text(WEARING)
    report = run(path, tmp_path / "out")
    with sqlite3.connect(tmp_path / "out" / "twin.db") as db:
        rows = db.execute("SELECT n, data FROM health WHERE asset = 'cup' ORDER BY id").fetchall()
        zeros = db.execute("SELECT t, data FROM health WHERE asset = 'vacuum_gauge' "
                           "ORDER BY id").fetchall()
        faults = db.execute("SELECT code, action, data FROM faults ORDER BY id").fetchall()
    # each pick's held vacuum, measured through the gauge, the wire and the twin, is the
    # worn cup's (twin/emulator/vacuum.py): -75 kPa over 1 + the wear it had then
    vacuum = VacuumModel()
    held = [(n, json.loads(data)["held_kpa"]) for n, data in rows]
    assert [n for n, _ in held] == list(range(1, len(held) + 1)) and len(held) >= 10
    for n, kpa in held:
        assert kpa == pytest.approx(vacuum.sealed_kpa / (1.0 + 0.05 * n), abs=0.2), n
    # the seal tears at the 11th seal (wear 0.55): the 12th pick fails; the advisory came
    # picks before, with the picks left that the trend gave
    failed = next(k for k, (code, _, _) in enumerate(faults) if code == "PICK_FAILED")
    advised = [k for k, (code, action, _) in enumerate(faults)
               if code == "CUP_WORN" and action in ("raised", "repeated")]
    assert advised and advised[0] < failed
    first = json.loads(faults[advised[0]][2])  # (the same file, the same run: deterministic)
    assert first["count"] <= 7 and 0.0 < first["rul"] <= 6 and "heads for" in first["why"]
    cup = next(h for h in report["health"] if h["name"] == "cup")
    held_now = cup["metrics"][0]  # (the median of the last picks may not be past it yet)
    assert held_now["rul"] == 0.0 and ("past its limit" if held_now["value"] >= -50.0
                                       else "its trend is at its limit") in cup["advise"]
    assert cup["counters"]["failed_grips"] >= 1
    assert report["faults"]["CUP_WORN"] == 1  # raised once, repeated as its estimate moved
    # the gauge's zero, read vented before each grip: its offset then (0.5 kPa at the run's
    # start, 100 kPa/h more), within the gauge's noise
    drift = [(t, json.loads(data)["zero_kpa"]) for t, data in zeros]
    assert len(drift) >= len(held)
    rates = [(b - a) / (u - s) * 3600.0 for (s, a), (u, b) in itertools.pairwise(drift)]
    assert statistics.median(rates) == pytest.approx(100.0, rel=0.15)
    assert 0.5 < drift[0][1] < 0.8 and drift[-1][1] > 2.0
    assert report["faults"]["GAUGE_DRIFT"] == 1
    gauge = next(h for h in report["health"] if h["name"] == "vacuum_gauge")
    assert "past its limit" in gauge["advise"] or "heads for" in gauge["advise"]


def advice(rul: float) -> dict[str, object]:
    return {"why": f"held_kpa heads for its limit within ~{rul:.0f} picks", "rul": rul,
            "hours": "", "asset": "cup", "count": 100, "rul_hours": None}


@pytest.mark.lockstep
def test_an_advisory_stops_nothing_never_blocks_a_reset_and_says_its_latest_estimate(model):
    with Lockstep(model) as rig:
        loop, clock = rig.loop, rig.clock
        clock.result(loop.enable(), 5)
        spec = HEALTH_FAULTS["CUP_WORN"]
        clock.result(loop.raise_fault(spec, advice(120.0)), 5)
        clock.result(loop.raise_fault(spec, advice(80.0)), 5)
        snapshot = loop.wait_for(lambda s: any(f.count == 2 for f in s.faults), 1)
        (advisory,) = snapshot.faults
        assert advisory.severity == Severity.ADVISORY and advisory.stop_category is None
        assert "RUL ~80 picks" in advisory.message and advisory.details["rul"] == 80.0
        assert snapshot.lifecycle == Lifecycle.ENABLED  # it stopped nothing
        loop.estop()
        stopped = loop.wait_for(lambda s: s.lifecycle == Lifecycle.ESTOP, 1)
        estop = next(f for f in stopped.faults if f.code == "ESTOP")
        clock.result(loop.acknowledge(estop.id, "fitter"), 5)  # the e-stop's alone
        assert clock.result(loop.reset(), 10) == "connected"
        (kept,) = loop.snapshot().faults  # the advisory stays, unacknowledged, until done
        assert (kept.code, kept.acknowledged) == ("CUP_WORN", False)
        assert clock.result(loop.resolve_fault("CUP_WORN", "maintenance done by fitter"), 5)
        assert loop.wait_for(lambda s: not s.faults, 1).faults == ()


@pytest.mark.lockstep
def test_a_pump_near_its_service_and_a_link_whose_errors_rise_are_advised_in_time(
        model, tmp_path):
    """The pump's hours running, summed grip by grip (1 s on, 0.5 s off), advised within the
    horizon of a service set at 30 s; the link's errors per window (3 s) as a line that
    corrupts more frames every grip worsens, advised before its rate reaches the limit; a
    maintenance starts it afresh and resolves its advisory."""
    layout = load_layout()
    layout = replace(layout, cup=replace(layout.cup, pump_service_h=30.0 / 3600.0),
                     link_errors_per_h=7200.0)
    settings = HealthSettings(baseline=3, trust=5, window=12, horizon=6, repeat=50,
                              link_window_s=3.0)
    clock = VirtualClock()
    recorder = Recorder(tmp_path / "twin.db", clock=clock)
    with Lockstep(model, recorder=recorder, clock=clock) as rig:
        monitor = HealthMonitor(rig.loop, recorder, layout, settings)
        clock.sleep(0.1)  # (watching before the first grip)
        for grip in range(28):
            clock.result(rig.loop.suction(True), 5)
            clock.sleep(1.0)
            clock.result(rig.loop.suction(False), 5)
            clock.sleep(0.5)
            rig.emulator.command(cmd="faults", corrupt=0.0002 * (grip + 1))
        assert recorder.flush()
        faults = recorder.since("faults", 0)
        health = {h.name: h for h in monitor.health()}
        trend = {t.name: t for t in monitor.trends("link")}
        done = monitor.maintenance("link", by="fitter")
        clock.sleep(0.2)
        after = rig.loop.snapshot().faults
    pump = health["vacuum_pump"]
    assert (pump.count, pump.counters["starts"]) == (28, 28.0)
    # each grip ran the pump 1 s, within a loop cycle (10 ms): the service at grip 30
    assert pump.counters["hours_on"] * 3600.0 == pytest.approx(28.0, abs=28 * 0.01)
    advised = [f for f in faults if f["code"] == "PUMP_SERVICE"]
    assert advised, [f["code"] for f in faults]
    first = advised[0]["data"]
    assert first["count"] == 24 and first["count"] + first["rul"] == pytest.approx(30.0,
                                                                                  abs=0.5)
    assert "hours_on" in first["why"] and "heads for" in first["why"]
    # the link: each window's rate is its errors over its length, rising with the corruption
    link = health["link"]
    rates = trend["errors_per_h"].value
    assert link.count >= len(rates) == 12 and trend["errors_per_h"].slope > 0.0
    assert statistics.median(rates[-4:]) > 7200.0 > statistics.median(rates[:4])
    with sqlite3.connect(tmp_path / "twin.db") as db:
        samples = [json.loads(data) for (data,) in db.execute(
            "SELECT data FROM health WHERE asset = 'link' AND n > 0 ORDER BY id")]
    # every error the link counted (LinkStats.errors) is in one window's rate (a window ends
    # on the first snapshot 3 s on: 3 s and up to a cycle, 10 ms)
    assert sum(d["errors_per_h"] for d in samples) * 3.0 / 3600.0 == pytest.approx(
        samples[-1]["counters"]["errors"], rel=0.004) and samples[-1]["counters"]["errors"] > 20
    degraded = [f["data"] for f in faults if f["code"] == "LINK_DEGRADED"]
    assert degraded, rates
    assert degraded[0]["rul"] > 0.0 and "heads for" in degraded[0]["why"]  # foreseen
    assert (done.count, done.counters["errors"]) == (0, 0.0)
    assert "LINK_DEGRADED" not in [f.code for f in after]


@pytest.mark.lockstep
def test_the_input_belt_s_hours_are_what_the_controller_drives_and_advised_in_time(
        model, tmp_path):
    """The input belt's hours running, from STATE's outputs (indexing and flushing alike), a
    sample as each run in one mode ends: serviced at 36 s of running, run 2 s indexing then
    1 s flushing a round (1.5 s a run), it is advised before it is due with an RUL that
    meets its 24th run; an e-stop stops its hours with the belt; its maintenance starts it
    afresh and resolves the advisory."""
    layout = load_layout()
    layout = replace(layout, input=replace(layout.input, service_h=36.0 / 3600.0))
    settings = HealthSettings(baseline=3, trust=5, window=12, horizon=6, repeat=50)
    clock = VirtualClock()
    recorder = Recorder(tmp_path / "twin.db", clock=clock)
    with Lockstep(model, recorder=recorder, clock=clock) as rig:
        loop = rig.loop
        monitor = HealthMonitor(loop, recorder, layout, settings)
        clock.sleep(0.1)
        for _ in range(10):
            clock.result(loop.conveyor("index"), 5)
            clock.sleep(2.0)
            clock.result(loop.conveyor("flush"), 5)
            clock.sleep(1.0)
        clock.result(loop.conveyor("index"), 5)
        clock.sleep(0.5)
        loop.estop()  # the controller stops the belt: its hours stop with it
        loop.wait_for(lambda s: s.lifecycle == Lifecycle.ESTOP, 1)
        clock.sleep(2.0)
        assert recorder.flush()
        faults = recorder.since("faults", 0)
        (belt,) = [h for h in monitor.health() if h.name == "input_belt"]
        done = monitor.maintenance("input_belt", by="fitter")
        clock.sleep(0.2)
        after = loop.snapshot().faults
    # 30.5 s running (the belt's mode as STATE says it, within a cycle a change, 10 ms)
    assert belt.counters["hours_run"] * 3600.0 == pytest.approx(30.5, abs=21 * 0.01)
    assert (belt.counters["indexes"], belt.counters["flushes"], belt.count) == (11, 10, 21)
    advised = [f["data"] for f in faults if f["code"] == "BELT_SERVICE"]
    assert advised, [f["code"] for f in faults]
    first = advised[0]
    assert first["count"] < 24 and first["count"] + first["rul"] == pytest.approx(24.0, abs=1.0)
    assert (done.count, done.counters["hours_run"]) == (0, 0.0)
    assert "BELT_SERVICE" not in [f.code for f in after]
