"""The synchroniser's parts on their own: device clock, estimator, monitor, jog."""

from __future__ import annotations

import numpy as np
import pytest

from twin.arm.kinematics import jacobian_position
from twin.arm.trajectory import plan_joint
from twin.errors import InvalidInput
from twin.sync.estimator import WRAP, DeviceClock, Estimator
from twin.sync.jog import CARTESIAN_SPEED, DEADMAN, jog_velocity, make_jog
from twin.sync.monitor import MotionMonitor, Tolerances


def test_device_clock_unwraps_and_maps_to_host_time():
    clock = DeviceClock()
    assert clock.host_time(WRAP - 1000, 50.000) == pytest.approx(50.000)
    # 2 ms later on the device, after the u32 wrap, received with 1 ms more delay
    assert clock.host_time(1000, 50.003) == pytest.approx(50.002)
    assert clock.host_time(2000, 50.0031) == pytest.approx(50.003)  # the offset holds
    clock.host_time(500, 60.0)  # the device restarted (backwards, not a wrap)
    assert clock.host_time(1500, 60.001) == pytest.approx(60.001)


@pytest.mark.parametrize("rate", [0.995, 1.0, 1.005])  # a ceramic resonator: +-0.5 %
def test_device_clock_follows_a_device_clock_that_runs_slow_or_fast(rate):
    """100 s of frames every 10 ms from a device whose clock runs at `rate` of the host's,
    each delayed 0.5-3 ms on the way: the stamped instant on the host clock stays within
    the window's drift (2 s at 0.5 %: 10 ms) and the smallest delay. With the minimum over
    all time, a slow clock's frames looked up to 0.5 s older than they were."""
    rng = np.random.default_rng(7)
    clock = DeviceClock()
    worst = 0.0
    for i in range(10_000):
        stamped = 100.0 + i * 0.01  # host s
        device_us = round(i * 0.01 * rate * 1e6)
        received = stamped + rng.uniform(0.0005, 0.003)
        error = clock.host_time(device_us, received) - stamped
        if i > 300:  # past the first window
            worst = max(worst, abs(error))
    assert worst < 0.0105


def test_estimator_compensates_latency_with_measured_velocity():
    estimator = Estimator(gain=1.0)
    assert estimator.update(0.0, np.zeros(4), None) is None
    q, qd = np.zeros(4), np.array([1.0, 0.0, 0.0, 0.0])
    first = estimator.update(10.0, np.zeros(4), (q, qd, 1_000_000, 10.0))
    assert first.q[0] == pytest.approx(0.0)
    # measured at device 1.010 s, received 4 ms late, read at 10.016: 6 ms old
    second = estimator.update(10.016, qd, (q + 0.01, qd, 1_010_000, 10.014))
    assert second.latency == pytest.approx(0.004, abs=1e-9)
    assert second.age == pytest.approx(0.006, abs=1e-9)
    assert second.q[0] == pytest.approx(0.01 + 0.006, abs=1e-9)
    predicted = estimator.update(10.026, qd, None)  # no new frame: prediction only
    assert predicted.q[0] == pytest.approx(0.026, abs=1e-9)


def test_monitor_aborts_on_path_error_and_judges_the_goal(model):
    plan = plan_joint(model, model.pose("home"), [0.5, 1.0, -1.4, -1.0], "quintic", 2.0)
    monitor = MotionMonitor(plan, Tolerances(), model.joint_names)
    q_mid = plan.evaluate(np.array([1.0]))[0][0]
    assert monitor.check(1.0, q_mid, np.zeros(4)).status == "running"
    off = q_mid + np.array([0.0, 0.0, 0.06, 0.0])
    verdict = monitor.check(1.0, off, np.zeros(4))
    assert verdict.status == "aborted" and verdict.fault == "FOLLOWING_ERROR"
    assert verdict.details["joint"] == "j3" and verdict.details["error"] == pytest.approx(0.06)
    goal = plan.evaluate(np.array([2.0]))[0][0]
    assert monitor.check(2.1, goal, np.zeros(4)).status == "succeeded"
    assert monitor.check(2.1, goal, np.full(4, 0.1)).status == "running"  # not stopped yet
    late = monitor.check(2.6, goal + 0.01, np.zeros(4))
    assert late.status == "aborted" and late.fault == "GOAL_TOLERANCE"


def test_jog_deadman_cap_and_limits(model):
    q = model.pose("home")
    jog = make_jog(model, "cartesian", [1.0, 0.0, 0.0], 0.0, now=0.0)
    qd, reason = jog_velocity(model, jog, q, now=0.1)
    v = jacobian_position(model, q) @ qd
    assert np.linalg.norm(v) == pytest.approx(CARTESIAN_SPEED, rel=1e-6)
    assert "250 mm/s" in reason
    assert jog_velocity(model, jog, q, now=DEADMAN + 0.01) == (pytest.approx(np.zeros(4)),
                                                              "deadman expired")
    at_limit = q.copy()
    at_limit[1] = model.limits.upper[1] - 0.01
    joint = make_jog(model, "joint", [0.1, 0.5, 0.0, 0.0], 0.0, now=0.0)
    qd, reason = jog_velocity(model, joint, at_limit, now=0.0)
    assert qd[1] == 0.0 and qd[0] == 0.1 and reason == "j2 at its upper limit"
    slow, reason = jog_velocity(model, make_jog(model, "cartesian", [0.1, 0, 0], 0.0, 0.0),
                                np.array([0.0, 0.3, 0.001, 0.0]), now=0.0)
    assert reason == "slowed near a singularity" and np.all(np.abs(slow) < 0.5)


@pytest.mark.parametrize("args", [("joint", [0.1, 0.1, 0.1]), ("cartesian", [0.1] * 4),
                                  ("spin", [0.1] * 4), ("joint", [0.0, 9.0, 0.0, 0.0]),
                                  ("joint", [0.0, float("nan"), 0.0, 0.0])])
def test_bad_jogs_are_errors(model, args):
    with pytest.raises(InvalidInput):
        make_jog(model, *args, 0.0, now=0.0)
