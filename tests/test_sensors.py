"""The cell's analog sensors as the controller reads them, with the noise a real board has
(firmware/README.md "Sensors"): the vacuum gauge's and the load cell amplifier's own, and on
the simulated chip the port's step pins switching during conversions. The firmware's
filter (a median of three, then a low pass) keeps what it reports near the truth while j1
and j2, whose pins share the port, run at their top speeds."""

from __future__ import annotations

import numpy as np
import pytest

from twin.arm.trajectory import plan_joint
from twin.emulator.sensors import Sensors, force_mv, vacuum_mv
from twin.emulator.server import EmulatorSettings
from twin.lockstep import Lockstep

from .firmware_host import firmware_elf

pytestmark = pytest.mark.lockstep  # virtual time only: make test runs two at a time


def readings(model, firmware, noise: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The STATE frames' vacuum (kPa) and force (N) while j1 and j2 sweep at their top
    speeds (the cup open to the air, touching nothing: truly 0 kPa and 0 N), and the joints'
    speeds then (rad/s)."""
    with Lockstep(model, EmulatorSettings(noise=noise), firmware=firmware) as rig:
        clock, loop = rig.clock, rig.loop
        clock.result(loop.enable(), 5)
        start = np.array(loop.snapshot().q)
        goal = start + np.array([-2.4, -1.8, 0.0, 0.0])  # j1 and j2 at top speed together
        motion = clock.result(loop.execute(plan_joint(model, start, goal, "trapezoid")), 5)
        vacuum, force, speed = [], [], []
        seen = -1
        while True:
            state = rig.link.latest()[0]
            if state.device_time_us != seen:
                seen = state.device_time_us
                vacuum.append(state.vacuum_kpa)
                force.append(state.force_n)
                speed.append(np.abs(state.velocity[:2]))
            snapshot = loop.snapshot()
            if snapshot.motion is not None and snapshot.motion.id == motion and \
                    snapshot.motion.outcome != "running":
                break
            clock.sleep(0.004)
        assert snapshot.motion.outcome == "succeeded", snapshot.motion
    return np.array(vacuum), np.array(force), np.array(speed)


@pytest.mark.parametrize("controller", ["model", "firmware"])
def test_the_readings_stay_near_the_truth_while_the_port_s_steppers_run(model, controller):
    elf = firmware_elf() if controller == "firmware" else None
    vacuum, force, speed = readings(model, elf, noise=True)
    fast = np.all(speed > 0.9 * model.limits.velocity[:2], axis=1)  # both at top speed
    assert fast.sum() > 50, fast.sum()
    # near the truth (0 kPa, 0 N) to a count (0.128 kPa, 0.049 N), with the noise; and far
    # inside what the cell's decisions need: its vacuum thresholds are 10 kPa apart (held at
    # -40, released at -30), its touch is 4 N (unfiltered, the coupling alone made errors of
    # up to 2.8 kPa and 1.2 N here: "Sensors")
    assert abs(np.median(vacuum)) < 0.15
    assert np.std(vacuum[fast]) < 0.4 and np.max(np.abs(vacuum[fast])) < 1.5
    assert np.std(force[fast]) < 0.1 and np.max(force[fast]) < 0.6  # N
    assert np.std(vacuum) > 0.0  # (the noise is there: an exact reading would be kinder)


def test_noise_off_reads_the_sensors_exactly_but_for_the_adc_s_counts(model):
    vacuum, force, _ = readings(model, firmware_elf(), noise=False)
    assert np.ptp(vacuum) == 0.0 and np.ptp(force) == 0.0


def test_the_model_s_conversions_are_the_sensors_through_ten_bits():
    exact = Sensors(noise=False, seed=0)
    assert exact.vacuum_kpa(-60.0) == pytest.approx(-60.0, abs=0.13)  # a count: 0.128 kPa
    assert exact.force_n(4.0) == pytest.approx(4.0, abs=0.05)  # a count: 0.049 N
    assert exact.force_n(-1.0) == 0.0
    assert vacuum_mv(-115.0) == pytest.approx(200.0, abs=1.0)  # the datasheet's 0.2 V
    assert vacuum_mv(0.0) == pytest.approx(4600.0) and force_mv(0.0) == 500.0
    noisy = Sensors(noise=True, seed=3)
    reads = np.array([noisy.vacuum_kpa(-60.0) for _ in range(4000)])
    # 4 mV rms over the gauge's 38.26 mV/kPa, and the counts' 0.128 kPa: ~0.11 kPa
    assert 0.08 < np.std(reads) < 0.16 and abs(np.mean(reads) + 60.0) < 0.1
    again = Sensors(noise=True, seed=3)
    assert [again.vacuum_kpa(-60.0) for _ in range(4000)] == reads.tolist()
