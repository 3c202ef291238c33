"""The plant's drives as steppers (twin/emulator/stepper.py): a rotor lags its step by its load
angle, its torque falls with speed, an overloaded rotor slips whole tooth pitches, and the
reducers' friction (which a fault can raise) takes its share of the torque."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pybullet
import pytest

from twin.emulator.control import Faults, answer
from twin.emulator.plant import END_STOP_MARGIN, Plant
from twin.emulator.stepper import PITCH, STICTION_RAD_S
from twin.link.protocol import COUNTS_PER_RAD


@pytest.fixture
def plant():
    world = Plant()
    yield world
    world.close()


def load_angle(torque: float, holding: float) -> float:
    """The load angle of a hybrid stepper with 50 teeth through a 20:1 reducer, written out
    from its torque curve T = T_h sin(50 * 20 * lag), rad at the joint."""
    return math.asin(torque / holding) / (50 * 20)


def test_a_tooth_pitch_is_four_full_steps_of_the_encoders_counts():
    assert PITCH == pytest.approx(2 * math.pi / (50 * 20), rel=1e-12)
    assert PITCH * COUNTS_PER_RAD == pytest.approx(16.0, rel=1e-12)


def test_a_held_arm_sits_behind_its_steps_by_the_load_angle_of_its_weight(plant, model):
    q = np.array(model.pose("home"))
    plant.set_joints(q)
    for _ in range(1500):
        plant.step(q, braked=False)
    at, speed = plant.joint_state()
    assert np.max(np.abs(speed)) < 1e-4
    # the torque holding the arm's weight there, from pybullet's inverse dynamics
    gravity = pybullet.calculateInverseDynamics(plant.arm, list(at), [0.0] * 4, [0.0] * 4,
                                                physicsClientId=plant.client)
    lags = [load_angle(t, d.holding_nm) for t, d in zip(gravity, plant.drives, strict=True)]
    assert abs(lags[1]) > 5e-5  # j2 carries the arm: a tenth of a milliradian
    assert q - at == pytest.approx(lags, abs=2e-6)


def steady_j1(plant: Plant, model, speed: float) -> tuple[float, float]:
    """j1 turned at `speed` rad/s (clear of the cell) after a ramp: its lag behind its steps
    (rad) and its speed, 0.8 s on."""
    q0 = np.array(model.pose("home"))
    plant.set_joints(q0)
    ramp = abs(speed) / 5.0
    angle = 0.0
    for k in range(800):
        t = (k + 1) * 1e-3
        angle = speed * (t - ramp / 2) if t > ramp else speed * t * t / (2 * ramp)
        plant.step(q0 + np.array([angle, 0.0, 0.0, 0.0]), braked=False)
    q, qd = plant.joint_state()
    return q0[0] + angle - q[0], qd[0]


def test_friction_takes_its_share_of_a_torque_that_falls_with_speed(plant, model):
    """At a steady -1.1 rad/s the rotor lags by the load angle of the reducer's friction
    against the pull-out torque at that speed (half the holding torque at the URDF's
    velocity limit); a friction 30 % higher, by its own load angle."""
    drive = plant.drives[0]
    lag, speed = steady_j1(plant, model, -1.1)
    assert speed == pytest.approx(-1.1, abs=1e-3)
    pullout = drive.holding_nm / (1 + 1.1 / 2.0)  # j1's URDF velocity limit: 2.0 rad/s
    friction = -(drive.coulomb_nm * math.tanh(1.1 / STICTION_RAD_S) + drive.viscous_nm_s * 1.1)
    # (within 10 %: pybullet damps the links too, and the counts come whole)
    assert lag == pytest.approx(load_angle(friction, pullout), rel=0.1)
    drive.factor = 1.3
    worn, _ = steady_j1(plant, model, -1.1)
    assert worn == pytest.approx(load_angle(1.3 * friction, pullout), rel=0.1)
    # what the encoder would see of it: a fiftieth of a count
    assert 0.005 < (worn - lag) * COUNTS_PER_RAD * -1 < 0.05


def test_an_overloaded_rotor_slips_whole_pitches_and_its_steps_stay_lost(plant, model):
    """j2 driven on past its end stop: the stop holds the joint, the rotor falls behind past
    half a tooth pitch and slips, pitch by pitch; driven back, the joint stands short of its
    steps by the whole pitches it lost."""
    q = np.array(model.pose("home"))
    plant.set_joints(q)
    upper = model.limits.upper[1] + END_STOP_MARGIN
    start = q[1]
    for _ in range(5):
        plant.step(q, braked=False)
    lost = plant.drives[1].lost
    target = q.copy()
    path = np.concatenate([np.linspace(start, upper + 0.05, 2000), np.full(300, upper + 0.05),
                           np.linspace(upper + 0.05, start, 2000), np.full(500, start)])
    for value in path:
        target[1] = value
        plant.step(target, braked=False)
    pitches = (plant.drives[1].lost - lost) / PITCH
    assert pitches == pytest.approx(round(pitches), abs=1e-9) and round(pitches) >= 4
    at, _ = plant.joint_state()
    assert start - at[1] == pytest.approx(round(pitches) * PITCH, abs=3e-4)


def test_the_friction_is_set_on_the_control_channel_and_bad_factors_change_nothing(plant):
    emulator = SimpleNamespace(faults=Faults(), plant=plant)
    assert answer(emulator, json.dumps({"cmd": "faults", "friction": [1, 1.3, 1, 1]})) == \
        {"ok": True}
    assert [d.factor for d in plant.drives] == [1.0, 1.3, 1.0, 1.0]
    for bad in ([1, 2], [1, -1, 1, 1], [1, math.inf, 1, 1], "high", 3):
        reply = answer(emulator, json.dumps({"cmd": "faults", "friction": bad, "leak": True}))
        assert reply["ok"] is False and "friction" in reply["error"], reply
    assert [d.factor for d in plant.drives] == [1.0, 1.3, 1.0, 1.0]
    assert not emulator.faults.leak
