"""The twin and the emulated controller in lockstep on one virtual clock (twin/lockstep.py),
over an in-process wire as fast as the real line and no faster (twin/link/wire.py): the
seed's motions on the loop and the plant, the same run twice bit for bit, and the wire's
own timing."""

from __future__ import annotations

import numpy as np
import pytest
import serial

from twin.arm.ik import ik_closed_form
from twin.arm.kinematics import tool_point
from twin.arm.line import plan_line
from twin.arm.seed import SEED_P1, SEED_P2, SEED_P3, SEED_PITCH
from twin.arm.trajectory import plan_joint
from twin.clock import VirtualClock
from twin.link.protocol import COUNTS_PER_RAD, BeltMode, Kind
from twin.link.wire import Wire
from twin.lockstep import CHECK_QUERY_S, Lockstep
from twin.sim.shadow import MOVING, SELF_PAIRS
from twin.sync.lifecycle import Lifecycle
from twin.sync.settings import SyncSettings

from .firmware_host import firmware_elf

pytestmark = pytest.mark.lockstep  # virtual time only: make test runs two at a time


def test_the_wire_carries_a_byte_every_ten_bit_times_and_usb_packets_to_the_host():
    clock = VirtualClock()
    wire = Wire(clock, baudrate=1_000_000)  # 10 us a byte
    host = wire.host()
    host.write(b"x" * 100)
    assert wire.device.read() == b""  # nothing is there before its last bit
    clock.sleep(250e-6)
    assert wire.device.read() == b"x" * 25  # the controller's UART: byte by byte
    clock.sleep(1e-3)
    assert wire.device.read() == b"x" * 75
    wire.device.write(b"0123456789")
    host.timeout = 1.0
    assert host.read(1) == b"0"  # one packet, there with its last byte
    assert clock.now() == pytest.approx(1.25e-3 + 100e-6)
    assert host.in_waiting == 9 and host.read(9) == b"123456789"
    wire.device.write(bytes(range(200)))
    clock.sleep(700e-6)
    assert host.in_waiting == 64  # the first packet's last byte came at 640 us
    assert host.read(10) == bytes(range(10)) and host.in_waiting == 54
    assert host.read(55) == bytes(range(10, 65))  # waits for the second packet, at 1280 us
    assert clock.now() == pytest.approx(1.35e-3 + 1.28e-3)
    assert host.read(1000) == bytes(range(65, 200))  # the timeout's end: all there is
    assert clock.now() == pytest.approx(1.35e-3 + 1.28e-3 + 1.0)


def test_the_wire_loses_what_a_host_that_does_not_read_cannot_buffer():
    clock = VirtualClock()
    wire = Wire(clock, buffer=64)
    host = wire.host()
    assert wire.device.write(b"a" * 60)
    assert not wire.device.write(b"b" * 10)  # it would overflow: lost, as through a pty
    clock.sleep(1e-3)
    assert host.read(100) == b"a" * 60
    assert wire.device.write(b"b" * 10)


def test_an_unplugged_wire_fails_the_host_until_it_is_plugged_in_and_reopened():
    clock = VirtualClock()
    wire = Wire(clock)
    host = wire.host()
    wire.device.close()
    with pytest.raises(serial.SerialException):
        host.read(1)
    with pytest.raises(serial.SerialException):
        wire.host()
    assert not wire.device.write(b"lost")
    wire.device.open()
    again = wire.host()
    assert wire.device.write(b"back")
    clock.sleep(1e-3)
    assert again.read(10) == b"back"


def seed_run(model, firmware=None) -> tuple[bytes, bytes, list[tuple[float, ...]], float]:
    """The seed's three motions in lockstep (on the Python controller model, or on the
    `firmware` ELF on the simulated chip): the plant's final joint state (bytes), the twin's
    estimate (bytes), the twin's tool point at each motion's end, the time taken."""
    with Lockstep(model, firmware=firmware) as rig:
        clock, loop = rig.clock, rig.loop
        assert clock.result(loop.enable(), 5) == "enabled"
        start = np.array(loop.snapshot().q)
        q1 = ik_closed_form(model, SEED_P1, SEED_PITCH, near=start).joints
        q2 = ik_closed_form(model, SEED_P2, SEED_PITCH, near=q1).joints
        ends = []
        for plan in (plan_joint(model, start, q1),
                     plan_joint(model, q1, q2, "quintic", 5.0),
                     plan_line(model, SEED_P2, SEED_P3, SEED_PITCH, "constant", 3.0, near=q2)):
            status = loop.wait_motion(clock.result(loop.execute(plan), 5), plan.duration + 5)
            assert status.outcome == "succeeded", (status, loop.snapshot().faults)
            ends.append(loop.snapshot().tool)
        clock.sleep(0.1)
        q, qd = rig.emulator.plant.joint_state()
        truth = np.concatenate([q, qd]).tobytes()
        estimate = np.array(loop.snapshot().q + loop.snapshot().qd).tobytes()
        assert rig.emulator.counters["late_ticks"] == 0  # virtual time is never late
        assert loop.snapshot().lifecycle == Lifecycle.ENABLED
        if firmware is not None:  # every step the firmware counted reached its driver (it
            # once merged two pulses on a pin when its step interrupt nested in itself: j3
            # made 3 steps fewer than the firmware reported)
            reported = np.array(rig.link.latest()[0].counts)
            driven = np.rint(rig.emulator.steps * COUNTS_PER_RAD)
            assert np.array_equal(reported, driven), (reported, driven)
        return truth, estimate, ends, clock.now()


@pytest.fixture(params=["model", "firmware"])
def controller(request):
    """The controller: None for the Python model, else the firmware's ELF."""
    return firmware_elf() if request.param == "firmware" else None


def test_the_seed_s_motions_run_in_lockstep_and_reach_their_targets(model, controller):
    truth, _, ends, took = seed_run(model, controller)
    assert np.linalg.norm(np.array(ends[1]) - SEED_P2) < 1e-3
    assert np.linalg.norm(np.array(ends[2]) - SEED_P3) < 1e-3
    q = np.frombuffer(truth)[:4]
    assert np.linalg.norm(tool_point(model, q, check_limits=False) - SEED_P3) < 1e-3
    assert took > 8.0  # the plans' own durations, in virtual time


def test_the_same_settings_give_the_same_run_bit_for_bit(model, controller):
    assert seed_run(model, controller) == seed_run(model, controller)


def test_every_frame_the_controller_sends_reaches_the_link(model):
    with Lockstep(model) as rig:
        emulator, link = rig.emulator, rig.link.stats()  # (the snapshot's are a cycle old)
        sent, states, received = (emulator.counters["tx_frames"], emulator.outbox.seq[Kind.STATE],
                                  link.frames_rx)
        rig.clock.sleep(1.0)
        link = rig.link.stats()
        assert emulator.outbox.seq[Kind.STATE] - states == 250  # the feedback rate, exactly
        # all of them (and the acks), but for at most one still on the line
        assert 0 <= (emulator.counters["tx_frames"] - sent) - (link.frames_rx - received) <= 1
        assert link.crc_errors == link.malformed == link.dropped == 0



def test_a_plans_check_takes_the_hosts_time_in_lockstep_as_it_does_live(model):
    """The plan check's distance queries cost the caller CHECK_QUERY_S each of virtual
    time (live, the check takes the host's CPU while the arm waits): 29 a sample here, a
    sample every 10 ms of the plan; with the charge off, none."""
    for charge in (CHECK_QUERY_S, 0.0):
        with Lockstep(model, sync=SyncSettings(check_query_s=charge)) as rig:
            clock, loop = rig.clock, rig.loop
            clock.result(loop.enable(), 5)
            start = np.array(loop.snapshot().q)
            plan = plan_joint(model, start, start + np.array([0.3, -0.1, 0.1, 0.0]))
            samples = len(plan.sample(0.01).t)
            queries = samples * (len(MOVING) * len(rig.layout.fixed_boxes()) + len(SELF_PAIRS))
            before = clock.now()
            motion = clock.result(loop.execute(plan), 5)
            took = clock.now() - before
            assert loop.wait_motion(motion, plan.duration + 5).outcome == "succeeded"
        assert took >= queries * charge  # (the loop's next cycle accepts it: up to 10 ms)
        assert took < queries * charge + 0.0101, (took, queries)
    assert samples > 30 and queries * CHECK_QUERY_S > 0.02


def test_a_hung_firmware_is_reset_by_its_watchdog_and_the_twin_raises_the_restart(model):
    """The firmware's main loop hangs while the twin holds the arm ENABLED (the emulator's
    "hang" fault): the chip's watchdog resets it within its 256 ms, the drives lose power,
    and the twin takes the new clock as a controller restart: CONTROLLER_RESTARTED, which
    only the operator clears. The arm stays where it was."""
    with Lockstep(model, firmware=firmware_elf()) as rig:
        clock, loop = rig.clock, rig.loop
        assert clock.result(loop.enable(), 5) == "enabled"
        before, _ = rig.emulator.plant.joint_state()
        rig.emulator.command(cmd="hang")
        assert loop.wait_for(lambda s: any(f.code == "CONTROLLER_RESTARTED" for f in s.faults),
                             1.0)
        clock.sleep(0.3)  # the chip's BOOT over
        snapshot = loop.snapshot()
        assert snapshot.controller == "IDLE"
        after, _ = rig.emulator.plant.joint_state()
        assert np.max(np.abs(after - before)) < 2e-3


def test_an_estop_s_reset_does_not_restart_the_belt(model, controller):
    """The belt stops with an e-stop and stays stopped after its reset until it is asked to
    run again (IEC 60204-1 9.2.5.4.2: resetting an emergency stop shall not restart the
    machine). Before: the controller kept the belt's last mode through the e-stop and the
    reset ran the belt again, with nobody asking."""
    with Lockstep(model, firmware=controller) as rig:
        clock, loop, plant = rig.clock, rig.loop, rig.emulator.plant
        assert clock.result(loop.conveyor("index"), 5) == "index"
        clock.sleep(0.05)
        assert plant.belt_mode == BeltMode.INDEX
        loop.estop()
        stopped = loop.wait_for(lambda s: s.lifecycle == Lifecycle.ESTOP, 1)
        clock.sleep(0.05)
        assert plant.belt_mode == BeltMode.STOP
        estop = next(f for f in stopped.faults if f.code == "ESTOP")
        clock.result(loop.acknowledge(estop.id, "fitter"), 5)
        assert clock.result(loop.reset(), 10) == "connected"
        clock.sleep(0.5)
        assert plant.belt_mode == BeltMode.STOP  # the reset ran nothing
        assert clock.result(loop.conveyor("index"), 5) == "index"  # asked again: it runs
        clock.sleep(0.05)
        assert plant.belt_mode == BeltMode.INDEX


def test_the_twin_sees_the_outputs_the_controller_drives(model, controller):
    """STATE's outputs are the controller's pins as the plant gets them (the model's levels,
    the chip's pins), not what the twin asked: the drives and brakes with the power states,
    the pump, the belt's mode; an e-stop takes the drives, the brakes and the belt at once
    and leaves the vacuum (a held part stays held)."""
    with Lockstep(model, firmware=controller) as rig:
        clock, loop, plant = rig.clock, rig.loop, rig.emulator.plant

        def seen() -> tuple[bool, bool, bool, str]:
            clock.sleep(0.1)  # (a STATE or two on)
            o = loop.snapshot().outputs
            assert (o.pump, o.belt.value) == (plant.pump, plant.belt_mode.name.lower())
            return o.drives, o.brakes_released, o.pump, o.belt.value

        assert seen() == (False, False, False, "stop")  # IDLE: nothing powered
        clock.result(loop.enable(), 5)
        assert seen() == (True, True, False, "stop")
        clock.result(loop.suction(True), 5)
        clock.result(loop.conveyor("index"), 5)
        assert seen() == (True, True, True, "index")
        clock.result(loop.conveyor("flush"), 5)
        assert seen() == (True, True, True, "flush")
        loop.estop()
        loop.wait_for(lambda s: s.lifecycle == Lifecycle.ESTOP, 1)
        assert seen() == (False, False, True, "stop")


def test_a_twin_gone_silent_stops_the_belt_with_the_arm(model, controller):
    """The twin stops talking while the belt flushes a piece (its process died): the
    controller's watchdog stops the arm (FAULT, COMMS_TIMEOUT) and the belt with it, and
    the belt stays stopped after the reset. Before: the belt ran on in FLUSH, carrying
    every piece that came into the reject chute, with nobody watching."""
    with Lockstep(model, firmware=controller) as rig:
        clock, loop, emulator = rig.clock, rig.loop, rig.emulator
        assert clock.result(loop.enable(), 5) == "enabled"
        assert clock.result(loop.conveyor("flush"), 5) == "flush"
        clock.sleep(0.05)
        assert emulator.plant.belt_mode == BeltMode.FLUSH
        loop.stop()  # no more setpoints nor heartbeats
        clock.sleep(0.5)  # the watchdog's 200 ms, and its controlled stop
        assert emulator.controller_state() == "FAULT"
        assert emulator.plant.belt_mode == BeltMode.STOP
