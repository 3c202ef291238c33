"""The joints' limits on the controller, the Python model and the firmware on the simulated
chip alike, in lockstep on a virtual clock over the in-process wire: a limit switch stops
the steps at once and latches LIMIT_SWITCH (the board's switches sit at the joints' limits),
the joint can then be driven off its switch and never further, and no command carries the
step generators past a soft limit."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from twin.clock import VirtualClock
from twin.emulator.plant import END_STOP_MARGIN
from twin.emulator.server import Emulator, EmulatorSettings
from twin.emulator.stepper import PITCH
from twin.link.protocol import (
    COUNTS_PER_RAD,
    AckResult,
    Configure,
    ControllerState,
    Enable,
    FaultCode,
    Heartbeat,
    Inputs,
    Reset,
    Setpoint,
)
from twin.link.transport import SerialLink
from twin.link.wire import Wire

from .firmware_host import firmware_elf

pytestmark = pytest.mark.lockstep  # virtual time only: make test runs two at a time

BAUDRATE = 1_000_000


@dataclass
class Rig:
    clock: VirtualClock
    link: SerialLink
    emulator: Emulator

    def truth(self) -> np.ndarray:
        """The plant's joint angles now, rad."""
        return self.emulator.plant.joint_state()[0].copy()

    def steps(self) -> np.ndarray:
        """Where the drivers were told the joints are, rad."""
        return self.emulator.steps.copy()

    def enable(self) -> np.ndarray:
        assert self.link.wait_ack(self.link.send(Enable(True)), 1.0).result == AckResult.OK
        state = self.link.wait_state(lambda s: s.state == ControllerState.ENABLED, 1.0)
        return np.array(state.position)


@contextlib.contextmanager
def rig(firmware) -> Iterator[Rig]:
    """The emulator (the model, or the firmware's ELF) and a bare link on one clock."""
    clock = VirtualClock()
    wire = Wire(clock, BAUDRATE)
    made: list[Emulator] = []

    def device() -> None:
        settings = EmulatorSettings()
        if firmware is None:
            made.append(Emulator(settings, clock, wire.device))
        else:
            from twin.emulator.firmware import FirmwareEmulator

            made.append(FirmwareEmulator(settings, firmware, clock, wire.device))
        made[0].run()

    thread = clock.thread(device, "emulator")
    thread.start()
    link = SerialLink("wire://emulator", BAUDRATE, clock=clock, opener=wire.host)
    link.start()
    try:
        link.wait_connected(5.0)
        link.wait_state(lambda s: s.state == ControllerState.IDLE, 5.0)
        yield Rig(clock, link, made[0])
    finally:
        link.close()
        if made:
            made[0].stop()
        clock.join(thread, 5.0)


@pytest.fixture(params=["model", "firmware"])
def controller(request):
    """None for the Python controller model, else the firmware's ELF."""
    return firmware_elf() if request.param == "firmware" else None


def widened(model, joint: int, by: float) -> Configure:
    """The default settings with `joint`'s upper soft limit `by` rad beyond the URDF's (an
    integrator's mistake: only the switch is left to stop it)."""
    lim = model.limits
    upper = [float(v) for v in lim.upper]
    upper[joint] += by
    return Configure(kp=(25.0,) * 4, ki=(0.0,) * 4, kd=(0.0,) * 4,
                     max_velocity=tuple(float(v) * 1.1 for v in lim.velocity),
                     max_acceleration=tuple(float(v) * 1.1 for v in lim.acceleration),
                     lower=tuple(float(v) for v in lim.lower), upper=tuple(upper),
                     feedback_hz=250, watchdog_ms=200)


def ramp(r: Rig, joint: int, start: np.ndarray, speed: float, until) -> list[np.ndarray]:
    """Drive `joint` up from `start` at `speed` rad/s (reached at 4 rad/s^2), setpoints at
    100 Hz, until `until(state)`; the plant's angles and the steps (rad) every 1 ms."""
    accel, t, truth = 4.0, 0.0, []
    while not until(r.link.latest()[0]):
        assert t < 5.0, r.link.latest()[0]
        ramped = min(t, speed / accel)
        q, qd = start.copy(), np.zeros(4)
        q[joint] += 0.5 * accel * ramped ** 2 + speed * (t - ramped)
        qd[joint] = accel * ramped
        r.link.send(Setpoint(int(t * 1e6), tuple(q), tuple(qd)))
        for _ in range(10):
            r.clock.sleep(0.001)
            truth.append((r.truth(), r.steps()))
        t += 0.01
    return truth


def watch(r: Rig, seconds: float) -> list[np.ndarray]:
    """The plant's angles and the steps (rad) every 1 ms for `seconds`, heartbeats going."""
    truth = []
    for k in range(int(seconds * 1000)):
        if k % 20 == 0:
            r.link.send(Heartbeat(k))
        r.clock.sleep(0.001)
        truth.append((r.truth(), r.steps()))
    return truth


def test_a_limit_switch_stops_the_steps_at_once_and_latches(model, controller):
    """j1 at its top speed (2 rad/s) onto its switch at the URDF's upper limit, with the soft
    limit configured 1 rad beyond it: the steps stop at the switch and the controller latches
    FAULT LIMIT_SWITCH, the drives holding. The firmware's step interrupt reads the switches
    before it steps, so no step follows the 1 ms period in which j1 reached its switch (but
    one in flight); the model stops at its next 1 ms period. The arm's own momentum then carries
    j1 on, short of its end stop: its rotor runs past its stopped field and slips, tooth by
    tooth, each half pulled back and half pulled on (38 mrad on the model, 84 on the firmware;
    20 mrad when the plant's motors followed their steps with their whole effort at any
    speed, a stepper's field stops a rotor no such way). (Before: a
    controlled stop at the acceleration limit: the steps ran 0.44 rad past the switch at
    2 rad/s, into the end stop.)"""
    switch = float(model.limits.upper[0])
    with rig(controller) as r:
        assert r.link.wait_ack(r.link.send(widened(model, 0, 1.0)), 1.0).result == AckResult.OK
        moving = ramp(r, 0, r.enable(), 2.0, lambda s: s.state != ControllerState.ENABLED)
        after = watch(r, 0.3)
        state = r.link.latest()[0]
        assert (state.state, state.fault) == (ControllerState.FAULT, FaultCode.LIMIT_SWITCH)
        trace = moving + after
        crossed = next(k for k, (q, _) in enumerate(trace) if q[0] > switch)
        # steps after the 1 ms period in which the joint reached its switch
        late = max(s[0] for _, s in trace) - trace[crossed][1][0]
        coast = max(q[0] for q, _ in trace) - switch
        assert late <= (1.0 / COUNTS_PER_RAD if controller else 2.5e-3), late
        assert 0.0 < coast < END_STOP_MARGIN, coast
        assert abs(after[-1][0][0] - after[-100][0][0]) < 1e-3  # stopped and held there


def test_the_joint_is_driven_off_its_switch_and_never_further(model, controller):
    """After the stop: RESET, ENABLE with the switch still open (it does not trip again);
    a setpoint further out moves nothing outward, one back inside carries j1 off the
    switch, and the controller stays ENABLED: where it is told on the model, which reads its
    encoders; whole tooth pitches off on the firmware, which counts its steps and cannot know
    those its rotor slipped in the stop (as the real board: the stop unhomed it)."""
    switch = float(model.limits.upper[0])
    with rig(controller) as r:
        assert r.link.wait_ack(r.link.send(widened(model, 0, 1.0)), 1.0).result == AckResult.OK
        r.enable()
        ramp(r, 0, np.array(r.link.latest()[0].position), 2.0,
             lambda s: s.state != ControllerState.ENABLED)
        watch(r, 0.2)
        assert r.link.wait_ack(r.link.send(Reset()), 1.0).result == AckResult.OK
        q = r.enable()
        on_switch = r.truth()[0]
        outward = q.copy()
        outward[0] = switch + 0.2  # within the widened soft limit, beyond the switch
        for _ in range(30):
            r.link.send(Setpoint(0, tuple(outward), (0.0,) * 4))
            watch(r, 0.01)
        assert r.truth()[0] <= on_switch + 1.0 / COUNTS_PER_RAD
        inside = q.copy()
        for k in range(100):  # back at 0.5 rad/s for 0.2 s, then held there
            inside[0] = q[0] - 0.5 * 0.01 * min(k, 20)
            r.link.send(Setpoint(0, tuple(inside), (-0.5 if k < 20 else 0.0, 0.0, 0.0, 0.0)))
            watch(r, 0.01)
        state = r.link.latest()[0]
        assert (state.state, state.fault) == (ControllerState.ENABLED, FaultCode.NONE)
        assert not state.inputs & Inputs.LIMIT_J1
        off = r.truth()[0] - inside[0]
        slipped = round(off / PITCH) if controller else 0
        assert abs(off - slipped * PITCH) < 2e-3, off
        assert not state.homed & 1


def test_no_command_steps_a_joint_past_its_soft_limit(model, controller):
    """A last setpoint 50 mrad inside j1's upper limit with +2 rad/s towards it, then only
    heartbeats: the setpoint's extrapolation is clamped at the limit, and the step
    generators stop at the last whole count inside it, however fast they come (0 counts
    past). (Before: the position loop overshot the clamped target at the acceleration limit;
    it had ~0.36 rad of braking to do.)"""
    upper = float(model.limits.upper[0])
    with rig(controller) as r:
        q = r.enable()
        moving = ramp(r, 0, q, 2.0, lambda s: s.position[0] > upper - 0.05)
        after = watch(r, 0.5)
        assert r.link.latest()[0].position[0] * COUNTS_PER_RAD <= np.floor(
            upper * COUNTS_PER_RAD) + 1e-6
        assert max(q[0] for q, _ in moving + after) < upper + 1e-3
