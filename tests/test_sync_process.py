"""The control loop in its own process: the same API across pipes, errors arrive whole,
the e-stop skips the request queue, and a dead process fails its callers."""

from __future__ import annotations

import numpy as np
import pytest

from twin.arm.line import plan_line
from twin.arm.trajectory import plan_joint
from twin.emulator.process import EmulatorProcess
from twin.errors import Conflict, InvalidInput, LinkDown, TrajectoryRefused
from twin.layout import load_layout
from twin.sync.lifecycle import Lifecycle
from twin.sync.process import ProcessConfig, SyncProcess
from twin.sync.settings import SyncSettings


@pytest.fixture
def twin(tmp_path, model):
    emulator = EmulatorProcess(tmp_path)
    process = SyncProcess(ProcessConfig(model, str(emulator.link), 1_000_000, SyncSettings(),
                                        load_layout(), tmp_path / "twin.db"))
    process.start()
    process.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED, 30)
    yield emulator, process
    process.stop()
    emulator.close()


def test_enable_move_and_errors_across_the_process(twin, model):
    _, process = twin
    assert process.enable().result(10) == "enabled"
    q = np.array(process.snapshot().q)
    goal = q + np.array([0.3, -0.1, 0.1, 0.0])
    motion = process.execute(plan_joint(model, q, goal, "jerk")).result(5)  # ruckig re-plans
    status = process.wait_motion(motion, 10)
    assert status.outcome == "succeeded" and status.profile == "jerk"
    assert np.max(np.abs(np.array(process.snapshot().q) - goal)) < 0.003
    with pytest.raises(Conflict) as info:  # raised in the child, with its attributes
        process.execute(plan_joint(model, q, q + np.array([0.1, 0, 0, 0]))).result(5)
    assert info.value.state == "enabled"
    with pytest.raises(InvalidInput, match="jog mode"):
        process.jog("spin", [0, 0, 0, 0]).result(5)
    with pytest.raises(TrajectoryRefused):  # checked in this process before it is sent
        process.execute(plan_line(model, (0, 0.9, 0.1), (0, 0.9, -0.03), -np.pi / 2,
                                  "constant", 1.3))


def test_estop_goes_straight_through(twin):
    _, process = twin
    process.enable().result(10)
    process.estop("test")
    snapshot = process.wait_for(lambda s: s.lifecycle == Lifecycle.ESTOP, 2)
    assert any(f.code == "ESTOP" and "test" in f.message for f in snapshot.faults)
    process.acknowledge().result(5)
    assert process.reset().result(10) == "connected"


def test_a_dead_process_fails_its_callers(twin):
    _, process = twin
    process._process.kill()
    process._process.join()
    with pytest.raises(LinkDown):
        process.enable().result(5)


def test_a_child_that_ran_plans_ends_with_nothing_left_alive(tmp_path, model, capfd):
    """The child's loop and the plans it ran are freed before its interpreter ends (they
    were frozen out of the collector, and its e-stop thread held the loop: every ruckig
    trajectory it had run was named in a "nanobind: leaked" line on each Ctrl-C). An e-stop
    asked after the stop reaches nothing, quietly."""
    emulator = EmulatorProcess(tmp_path)
    process = SyncProcess(ProcessConfig(model, str(emulator.link), 1_000_000, SyncSettings(),
                                        load_layout(), None))
    try:
        process.start()
        process.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED, 30)
        assert process.enable().result(10) == "enabled"
        q = np.array(process.snapshot().q)
        for goal in (q + np.array([0.2, -0.1, 0.1, 0.0]), q):
            motion = process.execute(plan_joint(model, np.array(process.snapshot().q), goal,
                                                "jerk")).result(5)
            assert process.wait_motion(motion, 10).outcome == "succeeded"
    finally:
        process.stop()
        emulator.close()
    process.estop("after the stop")
    assert process._process.exitcode == 0
    said = capfd.readouterr().err
    assert "armtwin control loop" in said  # (the child's stderr is seen here)
    assert "nanobind" not in said, said[-2000:]
