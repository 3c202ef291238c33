"""Straight-line task trajectories: the seed's descent, exact rates, refusals with samples."""

from __future__ import annotations

import math

import numpy as np
import pytest

from twin.arm.line import plan_line
from twin.errors import InvalidInput, TrajectoryRefused

DOWN = -math.pi / 2


def test_seed_line_is_z_equals_0_3_minus_0_1_t(model):
    plan = plan_line(model, [0, 0.9, 0.3], [0, 0.9, 0], DOWN, "constant", 3.0, dt=0.1)
    s = plan.sample(0.1)
    assert len(s.t) == 31
    assert np.allclose(s.t, np.arange(31) * 0.1)
    assert np.allclose(s.tool[:, 0], 0.0, atol=1e-14)
    assert np.allclose(s.tool[:, 1], 0.9, atol=1e-14)
    assert np.allclose(s.tool[:, 2], 0.3 - 0.1 * s.t, atol=1e-14)
    assert np.allclose(s.pitch, DOWN, atol=1e-14)
    # one branch throughout: the elbow stays up, the base does not turn
    assert np.all(s.q[:, 2] < 0) and np.allclose(s.q[:, 0], math.pi / 2)


@pytest.mark.parametrize("timing", ["constant", "quintic", "trapezoid"])
def test_line_rates_are_exact_derivatives(model, timing):
    plan = plan_line(model, [0.5, 0.2, 0.3], [0.3, 0.6, -0.1], DOWN, timing, 2.0)
    t = np.linspace(0.05, 1.95, 9)
    h = 1e-5
    _, qd, qdd = plan.evaluate(t)
    qp, qdp, _ = plan.evaluate(t + h)
    qm, qdm, _ = plan.evaluate(t - h)
    assert np.allclose((qp - qm) / (2 * h), qd, atol=1e-8)
    assert np.allclose((qdp - qdm) / (2 * h), qdd, atol=1e-6)
    s = plan.sample(0.01)
    on_line = np.cross(s.tool - [0.5, 0.2, 0.3], np.array([-0.2, 0.4, -0.4]))
    assert np.abs(on_line).max() < 1e-14


@pytest.mark.parametrize("timing", ["constant", "quintic", "trapezoid"])
def test_minimum_time_line_stays_within_limits(model, timing):
    plan = plan_line(model, [0, 0.9, 0.3], [0, 0.9, 0], DOWN, timing, dt=0.001)
    s = plan.sample(0.001)
    ratio = max(np.max(np.abs(s.qd) / model.limits.velocity),
                np.max(np.abs(s.qdd) / model.limits.acceleration))
    assert 0.99 < ratio <= 1.0


def test_too_fast_is_refused_with_sample_and_joint(model):
    with pytest.raises(TrajectoryRefused) as info:
        plan_line(model, [0, 0.9, 0.3], [0, 0.9, 0], DOWN, "quintic", 0.2)
    assert info.value.reason in ("velocity_limit", "acceleration_limit")
    assert info.value.sample is not None and " j" in str(info.value)


def test_leaving_the_workspace_is_refused_at_the_first_bad_sample(model):
    with pytest.raises(TrajectoryRefused) as info:
        plan_line(model, [0, 0.9, 0.3], [0, 1.9, 0.3], DOWN, "constant", 10.0)
    assert info.value.reason == "unreachable"
    # the cup-down wrist annulus ends at y = 0.1 + sqrt(1 - 0.4^2) = 1.0165 m
    y = 0.9 + info.value.time / 10.0
    assert y == pytest.approx(0.1 + math.sqrt(1 - 0.4**2), abs=0.011)


def test_crossing_the_base_axis_is_refused(model):
    with pytest.raises(TrajectoryRefused) as info:
        plan_line(model, [0.4, 0.0, 0.5], [-0.4, 0.0, 0.5], 0.0, "quintic", 10.0)
    assert info.value.reason in ("singularity", "joint_limit")
    assert 0 < info.value.sample


def test_bad_line_input_is_a_clear_error(model):
    with pytest.raises(InvalidInput):
        plan_line(model, [0, 0.9, 0.3], [0, 0.9, 0.3])
    with pytest.raises(InvalidInput):
        plan_line(model, [0, 0.9], [0, 0.9, 0.3])
    with pytest.raises(InvalidInput):
        plan_line(model, [0, 0.9, 0.3], [0, 0.9, 0.0], timing="zigzag")
    with pytest.raises(InvalidInput):
        plan_line(model, [0, 0.9, 0.3], [0, 0.9, 0.0], duration=-3.0)
