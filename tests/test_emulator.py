"""The host link against the emulator on a real pty: enable, stream the seed's trajectory,
watchdog, e-stop, suction on a part, fault injection, and the device vanishing. Each test
runs twice: on the emulator's Python controller model and on the firmware itself (the very
ELF, on a simulated ATmega2560); one behaviour, two implementations."""

from __future__ import annotations

import contextlib
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from twin.arm.ik import ik_closed_form
from twin.arm.seed import SEED_P1, SEED_P2, SEED_PITCH
from twin.arm.trajectory import JointTrajectory, plan_joint
from twin.emulator.process import EmulatorProcess
from twin.errors import LinkDown, LinkTimeout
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
    State,
    Suction,
)
from twin.link.transport import SerialLink

from .firmware_host import firmware_elf

STREAM_HZ = 100.0


@pytest.fixture(scope="module", params=["model", "firmware"])
def controller(request) -> tuple[str, ...]:
    """The emulator's flags for each controller: the Python model, or the firmware's ELF."""
    return () if request.param == "model" else ("--firmware", str(firmware_elf()))


@pytest.fixture
def emulator(tmp_path, controller):
    process = EmulatorProcess(tmp_path, "--part", "0", "0.9", *controller)
    yield process
    process.close()


@pytest.fixture
def link(emulator):
    with SerialLink(str(emulator.link)) as link:
        link.wait_connected(5.0)
        link.wait_state(lambda s: s.state == ControllerState.IDLE, 5.0)
        yield link


def enable(link: SerialLink) -> np.ndarray:
    assert link.wait_ack(link.send(Enable(True)), 1.0).result == AckResult.OK
    return np.array(link.wait_state(lambda s: s.state == ControllerState.ENABLED, 1.0).position)


@contextlib.contextmanager
def heartbeats(link: SerialLink, hz: float = 50.0) -> Iterator[None]:
    """A host that keeps its heartbeat going (as the twin's loop does) while a test waits on
    the controller: the watchdog trips on a quiet host, and a test's wait is not one."""
    done = threading.Event()

    def beat() -> None:
        while not done.wait(1.0 / hz):
            link.send(Heartbeat(int(time.monotonic() * 1e6) & 0xFFFFFFFF))

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        done.set()
        thread.join()


def device_seconds(since: State, until: State) -> float:
    """The controller's own time from one STATE frame to a later one, s (its clock wraps at
    2^32 us, 71 minutes: never within a test)."""
    return ((until.device_time_us - since.device_time_us) & 0xFFFFFFFF) * 1e-6


def settle(link: SerialLink, seconds: float) -> State:
    """Wait until the controller's own clock has run `seconds` past its newest STATE frame
    (an emulator the machine holds up runs behind the wall clock); the frame that says so."""
    since = link.latest()[0]
    return link.wait_state(lambda s: device_seconds(since, s) >= seconds, seconds + 5.0)


def stream(link: SerialLink, plan: JointTrajectory) -> list[State]:
    """Send the plan's setpoints in real time, stamped with the plan's own time (us from its
    start); the STATE frames received meanwhile, each once."""
    samples = plan.sample(1.0 / STREAM_HZ)
    start = time.monotonic()
    states: list[State] = []
    for t, q, qd in zip(samples.t, samples.q, samples.qd, strict=True):
        delay = start + t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        seq = link.send(Setpoint(int(t * 1e6), tuple(q), tuple(qd)))
        state = link.latest()[0]
        if not states or state.device_time_us != states[-1].device_time_us:
            states.append(state)
    # done once the controller has applied the last one (one held up runs behind the wall)
    try:
        states.append(link.wait_state(lambda s: s.last_setpoint == seq, 5.0))
    except LinkTimeout:
        raise AssertionError(f"setpoint {seq} not applied: {link.latest()[0]}") from None
    return states


def hold(link: SerialLink, q: np.ndarray, seconds: float) -> State:
    """Hold the arm at `q` (setpoints at rest, at the stream's rate) until the controller's
    own clock has run `seconds`; the STATE frame that says so."""
    since = link.latest()[0]
    deadline = time.monotonic() + seconds + 5.0
    while time.monotonic() < deadline:
        link.send(Setpoint(0, tuple(q), (0.0,) * 4))
        time.sleep(1.0 / STREAM_HZ)
        state = link.latest()[0]
        if device_seconds(since, state) >= seconds:
            return state
    raise AssertionError(f"the controller's clock did not run {seconds} s in {seconds + 5} s")


def tracking_errors(plan: JointTrajectory, states: list[State],
                    host_to_device_us: int) -> list[float]:
    """Per STATE frame, the worst joint error (rad) against the plan at the plan time its
    device time stands for: the setpoint stamped t reached the controller at device time
    t + host_to_device_us (the emulator's truth). The controller is judged on its own clock,
    which falls behind the wall clock while the machine cannot keep pace with the emulator
    (how late the link is on the wall clock is tests/bench's to say)."""
    errors = []
    for state in states:
        t = max(0.0, (state.device_time_us - host_to_device_us) * 1e-6)
        planned, _, _ = plan.evaluate(np.array([t]))
        errors.append(float(np.max(np.abs(np.array(state.position) - planned[0]))))
    return errors


def test_streams_the_seed_joint_trajectory_and_follows(link, emulator, model, controller):
    enable(link)
    q_home = np.array(link.latest()[0].position)
    q1 = ik_closed_form(model, SEED_P1, SEED_PITCH, near=q_home).joints
    q2 = ik_closed_form(model, SEED_P2, SEED_PITCH, near=q1).joints
    stream(link, plan_joint(model, q_home, q1, "quintic"))
    for _ in range(200):  # held at q1 until the drives are there (a loaded machine's
        link.send(Setpoint(0, tuple(q1), (0.0,) * 4))  # emulator lags a fast move's end)
        time.sleep(0.01)
        if np.max(np.abs(np.array(link.latest()[0].position) - q1)) < 1e-3:
            break
    move = plan_joint(model, q1, q2, "quintic", 5.0)  # the seed's 5 s move
    states = stream(link, move)
    truth = emulator.command(cmd="truth")  # before another stamp moves its figure
    errors = tracking_errors(move, states, truth["host_to_device_us"])
    assert len(errors) > 100  # the newest frame at each setpoint sent, most of them new
    assert max(errors) < 0.02  # rad: within 20 mrad of the plan throughout (10 seen idle)
    final = np.array(hold(link, q2, 0.3).position)
    assert np.max(np.abs(final - q2)) < 1e-3
    stats = link.stats()
    assert stats.crc_errors == 0 and stats.dropped == 0
    # every setpoint answered in time to follow; how fast is the benchmark's to say
    # (tests/bench/bench_firmware.py: the firmware's p99 ~10 ms alone). The firmware's round
    # trip adds the setpoint's 45 bytes on the line and the chip's main loop pass, and its
    # emulator needs ~3x the CPU of the model's: 34 and 65 ms seen in CI runs, on a loaded
    # machine; a round trip of 0.25 s is a link that no longer keeps up, unless the
    # emulator says it fell that far behind the wall clock (its reported lag)
    behind_ms = emulator.command(cmd="truth")["counters"]["max_behind_us"] / 1e3
    assert stats.rtt_ms_p99 is not None
    assert stats.rtt_ms_p99 < (250 if controller else 20) + behind_ms


def test_watchdog_stops_the_joints_when_the_host_goes_quiet(link, model):
    q = enable(link)
    goal = q + np.array([1.0, 0, 0, 0])
    plan = plan_joint(model, q, goal, "quintic", 2.0)
    stream(link, plan.__class__(model, 1.0, q, q + (goal - q) / 2, plan.law))  # half way, fast
    quiet = link.latest()[0]
    state = link.wait_state(lambda s: s.state == ControllerState.FAULT, 1.0)
    assert state.fault == FaultCode.COMMS_TIMEOUT
    assert 0.15 < device_seconds(quiet, state) < 0.5  # the 200 ms watchdog, its own clock
    stopped = link.wait_state(lambda s: max(abs(v) for v in s.velocity) < 1e-3, 1.0)
    assert settle(link, 0.2).counts == stopped.counts


def test_estop_frame_stops_the_joints_and_latches(link, model):
    q = enable(link)
    for k in range(40):  # accelerate j1 to 1 rad/s
        link.send(Setpoint(k, (q[0] + 0.01 * k, *q[1:]), (1.0, 0.0, 0.0, 0.0)))
        time.sleep(0.01)
    assert abs(link.latest()[0].velocity[0]) > 0.3
    assert link.wait_ack(link.send(EStop()), 1.0).result == AckResult.OK
    state = link.wait_state(lambda s: s.state == ControllerState.ESTOP, 1.0)
    stopped = link.wait_state(lambda s: abs(s.velocity[0]) < 0.05, 1.0)
    # on the controller's clock, from its first report of the e-stop (not from a STATE the
    # host read before it sent it: a host held up counted against the controller)
    assert device_seconds(state, stopped) < 0.1
    assert state.state == ControllerState.ESTOP
    assert link.wait_ack(link.send(Enable(True)), 1.0).result == AckResult.REJECTED
    held = np.array(settle(link, 0.1).position)
    assert link.wait_ack(link.send(Reset()), 1.0).result == AckResult.OK
    assert link.wait_state(lambda s: s.state == ControllerState.IDLE, 1.0).fault == \
        FaultCode.NONE
    settle(link, 0.3)
    # a reset never moves the arm: not one step (it stepped 6-10 mrad to the steps an
    # e-stop had dropped), and with no ENABLE there is nothing to step for
    assert np.max(np.abs(np.array(link.latest()[0].position) - held)) <= 1.01 / COUNTS_PER_RAD
    assert abs(stopped.position[0] - link.latest()[0].position[0]) < 0.01


def test_suction_holds_a_part_only_when_sealed(link, emulator, model):
    assert link.latest()[0].inputs & Inputs.PART_PRESENT
    link.wait_ack(link.send(Suction(True)), 1.0)
    assert -10.0 < settle(link, 0.5).vacuum_kpa < -3.0  # open cup: a weak flow, no seal
    link.wait_ack(link.send(Suction(False)), 1.0)
    with heartbeats(link):  # enabled from here on, the host beats as the twin's loop does
        q = enable(link)
        above = ik_closed_form(model, (0.0, 0.9, 0.05), SEED_PITCH, near=q).joints
        touch = ik_closed_form(model, (0.0, 0.9, 0.0005), SEED_PITCH, near=above).joints
        stream(link, plan_joint(model, q, above, "quintic"))
        stream(link, plan_joint(model, above, touch, "quintic", 1.0))
        before = link.latest()[0]  # at rest while the vacuum builds
        link.wait_ack(link.send(Suction(True)), 1.0)
        held = link.wait_state(lambda s: s.vacuum_kpa < -40.0, 2.0)
        assert 0.05 < device_seconds(before, held) < 0.6  # a pump's 150 ms time constant
        assert held.inputs & Inputs.PART_PRESENT
        stream(link, plan_joint(model, touch, above, "quintic", 1.0))
        truth = emulator.command(cmd="truth")
        assert truth["held"] and not link.latest()[0].inputs & Inputs.PART_PRESENT
        link.wait_ack(link.send(Suction(False)), 1.0)
        link.wait_state(lambda s: s.vacuum_kpa > -5.0, 2.0)
        settle(link, 0.3)
        assert link.latest()[0].state == ControllerState.ENABLED
    assert not emulator.command(cmd="truth")["held"]
    assert link.latest()[0].inputs & Inputs.PART_PRESENT  # the part fell back on the belt


@pytest.mark.parametrize("freeze_ms", [400, 1500])
def test_a_held_up_emulator_never_makes_its_controller_believe_the_host_went_quiet(
        link, emulator, freeze_ms):
    """The machine stops running the emulator for twice the 200 ms watchdog, then for longer
    than it catches up after (a second), while the host keeps its heartbeat: the controller
    sees the heartbeats as they were sent (the overdue periods run with them), or does not
    see the time given up at all, so it stays enabled; the hold-up is a reported figure.
    (The firmware that got the frames all at once as the pty was read timed out.)"""
    enable(link)
    with heartbeats(link):
        emulator.command(cmd="faults", freeze_ms=freeze_ms)
        time.sleep(freeze_ms / 1000 + 0.3)
        state = link.latest()[0]
        counters = emulator.command(cmd="truth")["counters"]
    assert (state.state, state.fault) == (ControllerState.ENABLED, FaultCode.NONE)
    assert counters["max_behind_us"] > 0.8 * freeze_ms * 1000
    if freeze_ms < 1000:
        # (the overdue periods ran back to back: a CI run on a loaded machine counted 304
        # of the 400 as caught up, the rest run on time as the pass finished)
        assert counters["lost_us"] == 0 and counters["caught_up_ticks"] > 0.6 * freeze_ms
    else:
        assert counters["lost_us"] > (freeze_ms - 1000) * 1000


def test_a_setpoint_faster_than_the_drive_is_refused(link):
    """A feed-forward no drive could follow (-1e30 rad/s; 2.5 rad/s on j1, whose drive
    clamps at 2.2) is refused as a position beyond a limit is: INVALID, BAD_SETPOINT, and
    the arm holds. (-1e30 was taken: j1 ran past its limit to -12.9 rad, enabled.)"""
    for velocity in (-1e30, 2.5):
        q = enable(link)
        sent = Setpoint(0, tuple(q), (velocity, 0.0, 0.0, 0.0))
        assert link.wait_ack(link.send(sent), 1.0).result == AckResult.INVALID
        faulted = link.wait_state(lambda s: s.state == ControllerState.FAULT, 1.0)
        assert faulted.fault == FaultCode.BAD_SETPOINT
        settle(link, 0.1)
        assert np.max(np.abs(np.array(link.latest()[0].position) - q)) < 2e-3
        assert link.wait_ack(link.send(Reset()), 1.0).result == AckResult.OK
        link.wait_state(lambda s: s.state == ControllerState.IDLE, 1.0)


def test_the_feed_forward_never_carries_a_joint_past_its_limit(link, emulator, model):
    """A last setpoint at j1's upper limit (configured at 0.3 rad here) with +1 rad/s, then
    only heartbeats: the setpoint runs on for its 50 ms horizon, clamped at the limit, and
    its feed-forward with it, so j1 stops at the limit. (The feed-forward ran on unclamped:
    j1 held ff / kp = 40 mrad past the limit, 80 mrad at 2 rad/s.)"""
    lim = model.limits
    upper = (0.3, *(float(v) for v in lim.upper[1:]))
    narrowed = Configure(kp=(25.0,) * 4, ki=(0.0,) * 4, kd=(0.0,) * 4,
                         max_velocity=tuple(float(v) * 1.1 for v in lim.velocity),
                         max_acceleration=tuple(float(v) * 1.1 for v in lim.acceleration),
                         lower=tuple(float(v) for v in lim.lower), upper=upper,
                         feedback_hz=250, watchdog_ms=200)
    assert link.wait_ack(link.send(narrowed), 1.0).result == AckResult.OK
    q = enable(link)
    goal = q.copy()
    goal[0] = 0.3
    stream(link, plan_joint(model, q, goal, "quintic", 1.0))
    with heartbeats(link):
        link.send(Setpoint(0, tuple(goal), (1.0, 0.0, 0.0, 0.0)))
        settle(link, 0.6)
        truth = emulator.command(cmd="truth")["q"]
        state = link.latest()[0]
    assert state.state == ControllerState.ENABLED
    assert truth[0] < 0.3 + 3e-3 and state.position[0] < 0.3 + 3e-3


def test_a_stalled_joint_stays_put_while_the_others_move(link, emulator, model, controller):
    q = enable(link)
    emulator.command(cmd="faults", stalled=[1])  # j2 misses its steps
    goal = q + np.array([0.3, 0.2, 0.0, 0.0])
    stream(link, plan_joint(model, q, goal, "quintic", 1.0))
    now = np.array(link.latest()[0].position)
    truth = np.array(emulator.command(cmd="truth")["q"])
    assert abs(now[0] - goal[0]) < 0.01 and abs(truth[0] - goal[0]) < 0.01
    assert abs(truth[1] - q[1]) < 0.005  # the stalled joint did not follow
    if controller:  # the firmware counts its own steps (no encoders): it cannot tell
        assert abs(now[1] - goal[1]) < 0.01
    else:  # the model reads encoders
        assert abs(now[1] - q[1]) < 0.005


def test_dropped_and_corrupted_frames_are_counted_not_fatal(link, emulator):
    emulator.command(cmd="faults", drop=0.2, corrupt=0.2)
    begun, deadline = link.stats(), time.monotonic() + 5.0  # (~1 s at 250 STATEs a second)
    while True:
        stats = link.stats()
        if (stats.crc_errors + stats.malformed - begun.crc_errors - begun.malformed > 10
                and stats.dropped - begun.dropped > 10
                and stats.frames_rx - begun.frames_rx > 100):  # feedback keeps coming
            break
        assert time.monotonic() < deadline, stats
        time.sleep(0.05)
    emulator.command(cmd="faults", drop=0.0, corrupt=0.0)
    assert link.wait_state(lambda s: s.state == ControllerState.IDLE, 1.0)


def test_latency_injection_shows_in_the_round_trip(link, emulator):
    emulator.command(cmd="faults", latency_ms=30.0)
    sent = time.monotonic()
    link.wait_ack(link.send(Heartbeat(0)), 1.0)
    assert time.monotonic() - sent > 0.025


def test_vanish_and_return_is_survived_with_reconnection(link, emulator):
    emulator.command(cmd="vanish", seconds=0.6)
    deadline = time.monotonic() + 2.0
    while link.connected and time.monotonic() < deadline:
        time.sleep(0.01)
    assert not link.connected
    with pytest.raises(LinkDown):
        link.send(Heartbeat(0))
    link.wait_connected(5.0)
    assert link.stats().reconnects == 1
    # the controller lost power: it boots again into IDLE
    state = link.wait_state(lambda s: s.state == ControllerState.IDLE, 3.0)
    assert state.fault == FaultCode.NONE
    assert link.wait_ack(link.send(Enable(True)), 1.0).result == AckResult.OK


def test_estop_button_latches_until_released(tmp_path, controller):
    process = EmulatorProcess(tmp_path, "--estop", *controller)
    try:
        with SerialLink(str(process.link)) as link:
            link.wait_connected(5.0)
            state = link.wait_state(lambda s: s.state == ControllerState.ESTOP, 3.0)
            assert state.fault == FaultCode.ESTOP_BUTTON and state.inputs & Inputs.ESTOP_BUTTON
            assert link.wait_ack(link.send(Reset()), 1.0).result == AckResult.REJECTED
            process.command(cmd="faults", estop_button=False)
            time.sleep(0.05)
            assert link.wait_ack(link.send(Reset()), 1.0).result == AckResult.OK
    finally:
        process.close()


def test_bad_emulator_flags_exit_2(tmp_path):
    import subprocess
    import sys

    out = subprocess.run([sys.executable, "-m", "twin.cli", "emulate", "--drop", "2"],
                         capture_output=True, text=True, timeout=30, check=False)
    assert out.returncode == 2 and "fractions" in out.stderr
    # one line of ours (pybullet's own build banner may come before it)
    assert out.stderr.splitlines()[-1].startswith("armtwin: ") and "Traceback" not in out.stderr


def test_the_emulator_exits_with_the_process_that_started_it(tmp_path):
    import os
    import subprocess
    import sys

    code = ("from pathlib import Path; from twin.emulator.process import EmulatorProcess; "
            f"e = EmulatorProcess(Path({str(tmp_path)!r})); print(e.process.pid, flush=True); "
            "import os; os._exit(0)")  # the parent dies without cleaning up
    pid = int(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                             timeout=60, check=True).stdout)
    deadline = time.monotonic() + 5.0
    while os.path.exists(f"/proc/{pid}") and time.monotonic() < deadline:
        with open(f"/proc/{pid}/stat") as stat:
            if stat.read().split()[2] == "Z":
                break
        time.sleep(0.1)
    else:
        assert not os.path.exists(f"/proc/{pid}"), "the emulator outlived its parent"
