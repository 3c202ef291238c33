"""The firmware's step generator on the simulated ATmega2560 (chip time, cycle-accurate), timed
at the STEP pins: each joint alone at a steady speed, from a crawl to its top speed, steps at
even intervals (a joint's own hardware compare per step, on one timeline of segments), where
the old generator's 16 kHz grid and its per-period goals gave intervals from half to 2.5
times the ideal (998-4,935 us at 509 steps/s, with the four joints moving)."""

from __future__ import annotations

import numpy as np
import pytest

from twin.description import load_model
from twin.emulator.chip import Chip
from twin.link.framing import encode_frame
from twin.link.protocol import COUNTS_PER_RAD, Enable, Setpoint, encode

from .firmware_host import firmware_elf

#: setpoints at 100 Hz, as the twin streams them, us
SETPOINT_US = 10_000


def frame(message, seq: int) -> bytes:
    kind, payload = encode(message)
    return encode_frame(kind, seq, payload)


def steady_intervals(elf, speeds: np.ndarray, settle: float = 0.4,
                     seconds: float = 0.3) -> list[tuple[int, float, float]]:
    """The joints from the home pose, each up to its speed in `speeds` (rad/s, 0: still) at
    half its acceleration limit and then steady, setpoints with their feed-forward at 100 Hz:
    per joint its steps and the shortest and the longest interval between two of them (us),
    over `seconds` of the steady part after `settle` s."""
    model = load_model()
    accel = 0.5 * model.limits.acceleration
    ramp = np.abs(speeds) / accel
    chip = Chip(elf)
    try:
        chip.set_inputs(0)
        chip.set_sensors(0.0, 0.0)
        chip.run_to(200_000)
        chip.write(frame(Enable(True), 1))
        chip.run_to(260_000)  # ENABLED once the brakes are free
        start = model.pose("home")
        seq, t_us, measuring = 2, 0.0, False
        measure_from = float(ramp.max()) + settle
        while t_us * 1e-6 < measure_from + seconds:
            t = t_us * 1e-6
            moved = 0.5 * accel * np.minimum(t, ramp) ** 2 + np.abs(speeds) * np.maximum(
                t - ramp, 0.0)
            q = start + np.sign(speeds) * moved
            v = np.sign(speeds) * np.minimum(accel * t, np.abs(speeds))
            chip.write(frame(Setpoint(int(260_000 + t_us), tuple(q), tuple(v)), seq))
            seq += 1
            t_us += SETPOINT_US
            chip.run_to(260_000 + t_us)
            if not measuring and t_us * 1e-6 >= measure_from:
                chip.reset_probes()
                measuring = True
            chip.read()
        return [(steps, shortest, longest)
                for steps, _, shortest, longest in chip.step_intervals()]
    finally:
        chip.close()


@pytest.mark.parametrize("joint", range(4))
def test_steps_are_even_from_a_crawl_to_the_top_speed(joint):
    """At 5 %, 30 % and 100 % of the joint's URDF speed every interval between two steps is
    within 2 % of the ideal (1 / the step rate) and 15 us: the UART's two interrupts, which a
    step interrupt's compare may have to wait for (~170 cycles, 11 us); and the step count is
    the speed's."""
    elf = firmware_elf()
    top = load_model().limits.velocity[joint]
    sign = -1.0 if joint == 1 else 1.0  # away from the joint's near limit at home
    for fraction in (0.05, 0.3, 1.0):
        speed = sign * fraction * top
        ideal = 1e6 / (abs(speed) * COUNTS_PER_RAD)
        speeds = np.zeros(4)
        speeds[joint] = speed
        steps, shortest, longest = steady_intervals(elf, speeds)[joint]
        assert steps == pytest.approx(0.3 * abs(speed) * COUNTS_PER_RAD, abs=2), (fraction, steps)
        slack = 0.02 * ideal + 15.0
        assert ideal - slack <= shortest <= longest <= ideal + slack, \
            (joint, fraction, ideal, shortest, longest)
