"""Homing, end to end in lockstep: the arm powers up away from its park pose, the firmware (on
the simulated chip) believes it parked, the twin says "not homed" and the cell refuses auto;
the homing cycle finds every switch and the twin's joints are the plant's. A watchdog reset
loses the homing again. The Python model (with encoders) runs the same cycle."""

from __future__ import annotations

import numpy as np
import pytest

from twin.cell.ledger import Ledger
from twin.cell.sequencer import Cell
from twin.cell.settings import CellSettings
from twin.emulator.server import EmulatorSettings
from twin.errors import Conflict
from twin.link.plausibility import Plausibility
from twin.link.protocol import (
    COUNTS_PER_RAD,
    ControllerState,
    FaultCode,
    Inputs,
    State,
)
from twin.lockstep import Lockstep
from twin.sync.lifecycle import Lifecycle

from .firmware_host import firmware_elf

pytestmark = pytest.mark.lockstep  # virtual time only: make test runs two at a time

#: where the arm stands at power-up against the park pose, rad (as after a power loss)
OFF_PARK = np.array([-0.4, 0.3, 0.25, -0.5])


@pytest.fixture(params=["model", "firmware"])
def controller(request):
    """The controller: None for the Python model, else the firmware's ELF."""
    return firmware_elf() if request.param == "firmware" else None


def test_an_arm_that_woke_away_from_park_is_found_by_homing(tmp_path, model, controller):
    start = model.pose("home") + OFF_PARK
    with Lockstep(model, EmulatorSettings(start=tuple(start)), firmware=controller) as rig:
        clock, loop = rig.clock, rig.loop
        assert clock.result(loop.enable(), 5) == "enabled"
        snapshot = loop.snapshot()
        assert snapshot.homed == (False,) * 4
        believed = np.array(snapshot.q)
        truth, _ = rig.emulator.plant.joint_state()
        if controller is not None:  # without encoders the firmware believes it parked
            assert np.allclose(believed, model.pose("home"), atol=1e-3)
            assert np.allclose(truth - believed, OFF_PARK, atol=2e-3)
        else:  # the model reads its encoders
            assert np.allclose(believed, truth, atol=1e-3)
        ledger = Ledger(tmp_path / "cell.db", clock)
        cell = Cell(loop, ledger, CellSettings())
        try:
            with pytest.raises(Conflict, match="not homed"):
                cell.start()  # the cell's moves would be planned on the wrong angles
        finally:
            cell.close()
            ledger.close()
        began = clock.now()
        assert clock.result(loop.home(), 40) == "enabled"
        took = clock.now() - began
        clock.sleep(0.5)
        snapshot = loop.snapshot()
        truth, _ = rig.emulator.plant.joint_state()
        assert snapshot.homed == (True,) * 4 and snapshot.lifecycle == Lifecycle.ENABLED
        # where the twin now knows the joints are is where they are: within a count and a
        # half (the switch opens at the count past the limit; the slow approach's lag)
        assert np.max(np.abs(np.array(snapshot.q) - truth)) < 1.5 / COUNTS_PER_RAD
        assert not snapshot.faults, snapshot.faults
        # and the twin took it back from its switches to the park pose
        assert np.max(np.abs(truth - model.pose("home"))) < 2e-3
        assert 5.0 < took < 20.0, took  # s of the cell's time


def test_home_is_refused_unless_enabled_and_holding(model):
    with Lockstep(model) as rig:
        clock, loop = rig.clock, rig.loop
        clock.sleep(0.3)  # IDLE, the drives off
        with pytest.raises(Conflict, match="enable"):
            clock.result(loop.home(), 5)
        assert loop.snapshot().lifecycle == Lifecycle.CONNECTED


def test_a_stop_ends_the_homing_cycle_and_homes_nothing(model):
    with Lockstep(model) as rig:
        clock, loop = rig.clock, rig.loop
        clock.result(loop.enable(), 5)
        homing = loop.home()
        loop.wait_for(lambda s: s.lifecycle == Lifecycle.HOMING, 1.0)
        clock.sleep(0.5)  # j4 on its way to its switch
        clock.result(loop.stop_motion(), 5)
        with pytest.raises(Conflict, match="homing did not complete"):
            clock.result(homing, 5)
        clock.sleep(0.5)
        snapshot = loop.snapshot()
        assert snapshot.lifecycle == Lifecycle.CONNECTED and snapshot.controller == "IDLE"
        assert snapshot.homed == (False,) * 4 and not snapshot.faults


def test_a_watchdog_reset_loses_the_homing(model):
    """After a restart the firmware believes it parked again: not homed, until homed again."""
    with Lockstep(model, firmware=firmware_elf()) as rig:
        clock, loop = rig.clock, rig.loop
        clock.result(loop.enable(), 5)
        clock.result(loop.home(), 40)
        assert loop.snapshot().homed == (True,) * 4
        rig.emulator.command(cmd="hang")
        loop.wait_for(lambda s: any(f.code == "CONTROLLER_RESTARTED" for f in s.faults), 1.0)
        clock.sleep(0.3)
        assert loop.snapshot().homed == (False,) * 4


def state(counts, homed: int, controller=ControllerState.HOMING, time_us=4000) -> State:
    return State(time_us, tuple(int(c) for c in counts), (0.0,) * 4, 0.0, 0.0, Inputs(0),
                 controller, FaultCode.NONE, 0, homed)


def test_a_count_may_jump_only_where_homing_finds_its_joint(model):
    """The plausibility check lets a joint's count jump once, in the frame whose `homed` first
    has its bit while the controller homes; the same jump anywhere else is refused, and a
    joint not homed may count from anywhere in its travel, not beyond."""
    check = Plausibility.of(model.limits)
    park = np.rint(model.pose("home") * COUNTS_PER_RAD)
    jumped = park + np.array([0, 0, 0, -0.5 * COUNTS_PER_RAD])
    before = state(park, 0)
    assert check.check(state(jumped, 0x08), before, 4000) is None
    assert "j4 moved" in check.check(state(jumped, 0x00), before, 4000)  # no bit
    assert "j4 moved" in check.check(state(jumped, 0x08, ControllerState.ENABLED), before,
                                     4000)  # not homing
    assert "j4 moved" in check.check(state(jumped, 0x08), state(park, 0x08), 4000)  # again
    span = model.limits.upper[0] - model.limits.lower[0]
    far = park + np.array([(span + 0.4) * COUNTS_PER_RAD, 0, 0, 0])  # beyond the limit
    assert check.check(state(far, 0x00), None, 0) is None  # not homed: from anywhere
    assert "outside its travel" in check.check(state(far, 0x01), None, 0)
    beyond = park + np.array([(2 * span + 1.2) * COUNTS_PER_RAD, 0, 0, 0])
    assert "outside its travel" in check.check(state(beyond, 0x00), None, 0)
