"""The executor's brake and jog on their own, cycle by cycle on a stated time (no loop, no
link): what the lifecycle says while the arm is still measured moving, and a press whose
deadman ended it."""

from __future__ import annotations

import numpy as np
import pytest

from twin.errors import Conflict
from twin.sync.estimator import Estimate
from twin.sync.executor import Executor
from twin.sync.jog import DEADMAN, make_jog
from twin.sync.lifecycle import Lifecycle, LifecycleTracker
from twin.sync.settings import SyncSettings

DT = 0.01  # s, the loop's period at 100 Hz


@pytest.fixture
def executor(model):
    lifecycle = LifecycleTracker(None)
    executor = Executor(model, SyncSettings(), lifecycle, None)
    executor.hold_at(model.pose("home"))
    lifecycle.set(Lifecycle.ENABLED, "test")
    return executor


def measured(executor: Executor, qd: float) -> None:
    """The arm measured where it is commanded, j2 at qd rad/s (it lags its command)."""
    executor.estimate = Estimate(executor.q_cmd.copy(), np.array([0.0, qd, 0.0, 0.0]), 0.0,
                                 0.0)


def jog_then_let_go(executor: Executor, model, hold: str) -> float:
    """A j2 jog at 0.5 rad/s renewed for 0.5 s, then not renewed: cycles until its command
    is at rest, the arm measured still moving at 0.3 rad/s. Returns the time then (s)."""
    now = 0.0
    while now < 0.5:
        executor.start_jog(make_jog(model, "joint", [0, 0.5, 0, 0], 0.0, now, hold))
        measured(executor, 0.5)
        executor.step(now, DT, DT, 0.0)
        now += DT
    while executor.jog is not None or np.any(executor.qd_cmd):
        measured(executor, 0.3)
        executor.step(now, DT, DT, 0.0)
        now += DT
        assert now < 2.0
    return now


def test_a_jog_let_go_stays_jogging_until_the_arm_is_measured_at_rest(executor, model):
    """The command at rest is not the arm at rest: the lifecycle (the banner's READY, the
    dashboard's Stop) says jogging while a joint is measured moving, and enabled from the
    cycle it is measured at rest, holding where the command stopped."""
    now = jog_then_let_go(executor, model, "press-1")
    for _ in range(10):
        measured(executor, 0.3)
        executor.step(now, DT, DT, 0.0)
        now += DT
        assert executor.lifecycle.now == Lifecycle.JOGGING
    stopped = executor.q_cmd.copy()
    measured(executor, 0.01)  # under start_velocity_tolerance: at rest (a stepper hunts)
    executor.step(now, DT, DT, 0.0)
    assert executor.lifecycle.now == Lifecycle.ENABLED
    assert executor.hold == pytest.approx(stopped, abs=0.0)


def test_an_arm_still_moving_after_the_brake_settle_is_left_to_the_standstill_watch(executor,
                                                                                   model):
    """A brake does not wait for ever: brake_settle s after its command came to rest the
    arm holds (enabled), and the supervisor's standstill watch judges a joint that strays."""
    now = jog_then_let_go(executor, model, "press-1")
    rested = now - DT  # the cycle whose command came to rest
    while executor.lifecycle.now == Lifecycle.JOGGING:
        measured(executor, 0.3)
        executor.step(now, DT, DT, 0.0)
        now += DT
        assert now < 2.0
    assert now - DT - rested == pytest.approx(executor.settings.brake_settle, abs=1e-9)


def test_a_press_its_deadman_ended_is_not_restarted_by_a_late_renewal(executor, model):
    """A renewal that comes after the deadman ended its press is refused (the arm would stop
    and go again: the flicker a busy machine made), before and after the arm stopped; a new
    press jogs; a jog that names no press renews as before."""
    now = jog_then_let_go(executor, model, "press-1")
    assert executor.expired_hold == "press-1"
    with pytest.raises(Conflict, match=f"more than {DEADMAN} s apart") as refused:
        executor.start_jog(make_jog(model, "joint", [0, 0.5, 0, 0], 0.0, now, "press-1"))
    assert refused.value.state == "expired"
    assert executor.jog is None
    measured(executor, 0.0)
    executor.step(now, DT, DT, 0.0)
    assert executor.lifecycle.now == Lifecycle.ENABLED
    with pytest.raises(Conflict):
        executor.start_jog(make_jog(model, "joint", [0, 0.5, 0, 0], 0.0, now, "press-1"))
    executor.start_jog(make_jog(model, "joint", [0, 0.5, 0, 0], 0.0, now, "press-2"))
    assert executor.lifecycle.now == Lifecycle.JOGGING
    executor.jog = None
    executor.start_jog(make_jog(model, "joint", [0, 0.5, 0, 0], 0.0, now, ""))
    assert executor.jog is not None
