"""The controller's firmware model on its own: states, watchdog, e-stop, PID stepping."""

from __future__ import annotations

import numpy as np
import pytest

from twin.emulator.controller import BOOT_US, BRAKE_RELEASE_US, Controller
from twin.link.protocol import (
    COUNTS_PER_RAD,
    AckResult,
    Configure,
    ControllerState,
    Enable,
    EStop,
    FaultCode,
    Heartbeat,
    Inputs,
    Reset,
    Setpoint,
)

DT_US = 1000  # 1 kHz


class Bench:
    """A controller driving ideal steppers: the encoders read what the step generators did."""

    def __init__(self) -> None:
        self.now = 0
        self.counts = np.zeros(4)
        self.c = Controller(self.now)
        self.inputs = Inputs(0)
        self.seq = 0

    def run(self, ms: int) -> None:
        for _ in range(ms):
            self.now += DT_US
            self.counts = np.array(self.c.tick(self.now, self.counts, self.inputs))

    def send(self, message) -> AckResult:
        self.seq += 1
        return self.c.handle(message, self.seq, self.now).result

    @property
    def q(self) -> np.ndarray:
        return self.counts / COUNTS_PER_RAD


def enabled() -> Bench:
    bench = Bench()
    bench.run(BOOT_US // DT_US + 1)
    assert bench.c.state == ControllerState.IDLE
    assert bench.send(Enable(True)) == AckResult.OK
    bench.run(BRAKE_RELEASE_US // DT_US)  # the drives powered, the brakes releasing
    assert bench.c.state == ControllerState.ENABLED and bench.c.drives and not bench.c.brake
    return bench


def test_boot_then_idle_and_setpoints_need_enable():
    bench = Bench()
    assert bench.c.state == ControllerState.BOOT
    assert bench.send(Enable(True)) == AckResult.REJECTED
    bench.run(BOOT_US // DT_US + 1)
    assert bench.c.state == ControllerState.IDLE
    assert bench.send(Setpoint(0, (0.1, 0, 0, 0), (0, 0, 0, 0))) == AckResult.REJECTED
    assert bench.c.last_setpoint == 0


def test_tracks_a_ramp_with_feedforward_within_limits():
    bench = enabled()
    rate = 0.5  # rad/s on j1, well under its 2 rad/s limit
    errors = []
    for k in range(1, 1001):
        target = rate * k * 1e-3
        bench.send(Setpoint(k, (target, 0, 0, 0), (rate, 0, 0, 0)))
        bench.run(1)
        if k > 300:  # after the acceleration transient
            errors.append(abs(bench.q[0] - target))
    assert max(errors) < 2e-3
    assert np.all(np.abs(bench.c.velocity) <= bench.c.settings.max_velocity + 1e-12)


def test_steps_respect_velocity_and_acceleration_limits():
    bench = enabled()
    bench.send(Setpoint(1, (2.0, 0, 0, 0), (0, 0, 0, 0)))  # a far jump: saturate
    velocities = []
    for _ in range(600):
        bench.send(Heartbeat(0))
        bench.run(1)
        velocities.append(bench.c.velocity[0])
    v = np.array(velocities)
    assert v.max() == pytest.approx(2.2)  # j1's drive clamp: its 2 rad/s limit x 1.1
    assert np.max(np.abs(np.diff(v))) <= 5.5 * 1e-3 + 1e-12  # 5.5 rad/s^2 at 1 kHz


def test_watchdog_stops_the_joints_and_latches_comms_timeout():
    bench = enabled()
    bench.send(Setpoint(1, (2.5, 0, 0, 0), (2.0, 0, 0, 0)))
    bench.run(150)
    assert bench.c.state == ControllerState.ENABLED  # 150 ms < 200 ms
    assert bench.c.velocity[0] > 0.5
    bench.run(60)
    assert bench.c.state == ControllerState.FAULT and bench.c.fault == FaultCode.COMMS_TIMEOUT
    moving = bench.c.velocity[0]
    bench.run(int(moving / 5.5 * 1000) - 5)  # decelerating at the 5.5 rad/s^2 clamp
    assert 0.0 < bench.c.velocity[0] < 0.05
    bench.run(7)
    assert bench.c.velocity[0] == 0.0
    assert bench.send(Setpoint(9, (0, 0, 0, 0), (0, 0, 0, 0))) == AckResult.REJECTED
    assert bench.send(Reset()) == AckResult.OK and bench.c.state == ControllerState.IDLE


def test_estop_stops_at_once_and_latches():
    bench = enabled()
    bench.send(Setpoint(1, (2.5, 0, 0, 0), (2.0, 0, 0, 0)))
    bench.run(100)
    assert bench.send(EStop()) == AckResult.OK
    held = bench.counts.copy()
    bench.run(10)
    assert bench.c.state == ControllerState.ESTOP
    assert np.array_equal(bench.counts, held)
    assert bench.send(Enable(True)) == AckResult.REJECTED
    assert bench.send(Reset()) == AckResult.OK and bench.c.state == ControllerState.IDLE


def test_estop_button_blocks_reset_while_pressed():
    bench = enabled()
    bench.inputs = Inputs.ESTOP_BUTTON
    bench.run(1)
    assert bench.c.state == ControllerState.ESTOP and bench.c.fault == FaultCode.ESTOP_BUTTON
    assert bench.send(Reset()) == AckResult.REJECTED
    bench.inputs = Inputs(0)
    bench.run(1)
    assert bench.send(Reset()) == AckResult.OK


def test_out_of_limit_setpoint_is_invalid_and_faults():
    bench = enabled()
    assert bench.send(Setpoint(1, (0, 3.0, 0, 0), (0, 0, 0, 0))) == AckResult.INVALID
    assert bench.c.fault == FaultCode.BAD_SETPOINT


def test_invalid_configuration_changes_nothing():
    bench = Bench()
    before = bench.c.settings
    bad = Configure((25.0,) * 4, (0.0,) * 4, (0.0,) * 4, (0.0,) * 4, (5.0,) * 4, (-1.0,) * 4,
                    (1.0,) * 4, 250, 200)
    assert bench.send(bad) == AckResult.INVALID and bench.c.settings is before
    good = Configure((10.0,) * 4, (0.0,) * 4, (0.0,) * 4, (1.0,) * 4, (2.0,) * 4, (-1.0,) * 4,
                     (1.0,) * 4, 500, 100)
    assert bench.send(good) == AckResult.OK
    assert bench.c.settings.feedback_hz == 500 and bench.c.settings.watchdog_ms == 100
    assert list(bench.c.settings.kp) == [10.0] * 4  # the new gains, not the defaults
