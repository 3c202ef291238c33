"""The twin synchroniser against the emulator on a real pty: the seed's motions, fidelity to
the plant, a stalled joint, the device vanishing, e-stop, jogging, refusals, the record."""

from __future__ import annotations

import math
import sys
import time

import numpy as np
import pytest

from twin.arm.ik import ik_closed_form
from twin.arm.kinematics import jacobian_position
from twin.arm.line import plan_line
from twin.arm.seed import SEED_P1, SEED_P2, SEED_P3, SEED_PITCH
from twin.arm.trajectory import plan_joint
from twin.clock import RealClock
from twin.emulator.process import EmulatorProcess
from twin.errors import Conflict, InvalidInput, TrajectoryRefused
from twin.link.transport import SerialLink
from twin.record.faults import CATALOGUE, Severity
from twin.record.store import Recorder
from twin.sync.jog import DEADMAN
from twin.sync.lifecycle import Lifecycle
from twin.sync.loop import SyncLoop
from twin.sync.monitor import Tolerances
from twin.sync.pace import SLOW_JITTER
from twin.sync.settings import SyncSettings


def enabled_cell(tmp_path, model, settings: SyncSettings | None = None):
    """The emulator on a pty, a recorder and an enabled loop (with `settings`); closed after."""
    emulator = EmulatorProcess(tmp_path)
    link = SerialLink(str(emulator.link))
    link.start()
    recorder = Recorder(tmp_path / "twin.db")
    loop = SyncLoop(model, link, settings, recorder=recorder)
    loop.start()
    loop.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED and s.controller == "IDLE", 10)
    assert loop.enable().result(5) == "enabled"
    yield emulator, loop, recorder
    loop.stop()
    link.close()
    recorder.close()
    emulator.close()


@pytest.fixture
def cell(tmp_path, model):
    yield from enabled_cell(tmp_path, model)


def run(loop: SyncLoop, plan, timeout: float = 15.0):
    return loop.wait_motion(loop.execute(plan).result(5), timeout)


def succeeds(loop: SyncLoop, plan, timeout: float = 15.0):
    """Run `plan`; its status, which must be a success (else the reason, the faults and the
    loop's and link's statistics say why)."""
    status = run(loop, plan, timeout)
    assert status.outcome == "succeeded", why(loop, status)
    return status


def why(loop: SyncLoop, status) -> str:
    """What a failed motion's test shows: the status, the faults, the loop and the link."""
    snapshot = loop.snapshot()
    faults = [(f.code, f.message, f.details) for f in snapshot.faults]
    return f"{status}\nfaults {faults}\nloop {snapshot.loop}\nlink {snapshot.link}"


def here(loop: SyncLoop) -> np.ndarray:
    return np.array(loop.snapshot().q)


def at_full_speed(loop: SyncLoop, model) -> tuple[np.ndarray, int]:
    """Start a 2 rad minimum-time j1 move; return (its start, its id) once j1 passes
    1.5 rad/s."""
    start = here(loop)
    motion = loop.execute(plan_joint(model, start, start + np.array([2.0, 0, 0, 0]),
                                     "jerk")).result(5)
    loop.wait_for(lambda s: s.motion is not None and s.motion.id == motion
                  and abs(s.qd[0]) > 1.5, 5)
    return start, motion


def test_seed_motions_reach_their_targets_within_1_mm(cell, model):
    emulator, loop, _ = cell
    q1 = ik_closed_form(model, SEED_P1, SEED_PITCH, near=here(loop)).joints
    q2 = ik_closed_form(model, SEED_P2, SEED_PITCH, near=q1).joints
    succeeds(loop, plan_joint(model, here(loop), q1))
    seed_move = succeeds(loop, plan_joint(model, q1, q2, "quintic", 5.0))
    assert max(seed_move.worst_error) < 0.025  # rad: half the 0.05 rad path tolerance
    snapshot = loop.snapshot()
    assert np.linalg.norm(np.array(snapshot.tool) - SEED_P2) < 1e-3
    succeeds(loop, plan_line(model, SEED_P2, SEED_P3, SEED_PITCH, "constant", 3.0, near=q2))
    deadline = time.monotonic() + 2  # the drives settling: the truth (the emulator's own)
    while True:  # and the twin's estimate of it, each within 1 mm
        truth = np.array(emulator.command(cmd="truth")["tool"])
        estimate = np.array(loop.snapshot().tool)
        if max(np.linalg.norm(truth - SEED_P3), np.linalg.norm(estimate - SEED_P3)) < 1e-3:
            break
        assert time.monotonic() < deadline, (truth, estimate)
        time.sleep(0.02)


def test_twin_tool_point_follows_the_plant_within_1_mm_rms(cell, model):
    emulator, loop, _ = cell
    q1 = ik_closed_form(model, SEED_P1, SEED_PITCH, near=here(loop)).joints
    q2 = ik_closed_form(model, SEED_P2, SEED_PITCH, near=q1).joints
    run(loop, plan_joint(model, here(loop), q1))
    motion = loop.execute(plan_joint(model, q1, q2, "quintic", 5.0)).result(5)  # the seed's
    loop.wait_for(lambda s: s.motion is not None and s.motion.id == motion, 2)
    errors = []
    while True:
        twin = loop.snapshot()
        if twin.motion is None or twin.motion.id != motion or twin.motion.outcome != "running":
            break
        truth = emulator.command(cmd="truth")
        # the plant's instant on the host clock, through the twin's device clock mapping
        t_truth = truth["time_us"] * 1e-6 + loop.estimator.clock.offset
        velocity = jacobian_position(model, twin.q, check_limits=False) @ np.array(twin.qd)
        predicted = np.array(twin.tool) + velocity * (t_truth - twin.time)
        errors.append(np.linalg.norm(predicted - np.array(truth["tool"])))
        time.sleep(0.02)
    status = loop.wait_motion(motion, 5)
    assert status.outcome == "succeeded", why(loop, status)
    assert len(errors) > 100
    rms = math.sqrt(float(np.mean(np.square(errors))))
    assert rms < 1e-3, f"RMS {rms * 1e3:.3f} mm"


def test_stalled_joint_raises_following_error_and_holds(cell, model):
    emulator, loop, recorder = cell
    emulator.command(cmd="faults", stalled=[1])  # j2 misses its steps
    start = here(loop)
    goal = start + np.array([0.0, 0.4, -0.4, 0.0])
    motion = loop.execute(plan_joint(model, start, goal, "quintic", 1.5)).result(5)
    status = loop.wait_motion(motion, 5)
    assert status.outcome == "aborted" and "j2 following error" in status.reason
    snapshot = loop.wait_for(lambda s: s.lifecycle == Lifecycle.FAULT, 2)
    fault = next(f for f in snapshot.faults if f.code == "FOLLOWING_ERROR")
    assert fault.details["joint"] == "j2" and fault.details["limit"] == 0.05
    time.sleep(0.5)  # the arm holds: nothing moves any more
    held = here(loop)
    time.sleep(0.3)
    assert np.max(np.abs(here(loop) - held)) < 2e-3
    with pytest.raises(Conflict):
        loop.execute(plan_joint(model, held, start, "quintic", 1.0)).result(2)
    emulator.command(cmd="faults", stalled=[])
    loop.acknowledge().result(2)
    assert loop.reset().result(5) == "enabled"
    assert np.max(np.abs(np.array(loop.snapshot().q_command) - here(loop))) < 2e-3
    assert recorder.flush()
    assert any(r["code"] == "FOLLOWING_ERROR" for r in recorder.latest("faults", 20))


def test_vanish_goes_stale_then_faults_then_recovers_without_a_jump(cell, model):
    emulator, loop, _ = cell
    before = here(loop)
    emulator.command(cmd="vanish", seconds=1.0)
    stale = loop.wait_for(lambda s: s.stale, 2)
    assert stale.feedback_age > 0.05
    faulted = loop.wait_for(lambda s: s.lifecycle == Lifecycle.FAULT, 2)
    assert {f.code for f in faulted.faults} & {"FEEDBACK_TIMEOUT", "LINK_DOWN"}
    back = loop.wait_for(lambda s: not s.stale and s.controller == "IDLE", 10)
    assert np.max(np.abs(np.array(back.q) - before)) < 2e-3  # nothing moved meanwhile
    loop.acknowledge().result(2)
    assert loop.reset().result(5) == "connected"  # the controller rebooted: drives are off
    assert loop.enable().result(5) == "enabled"
    snapshot = loop.snapshot()
    assert np.max(np.abs(np.array(snapshot.q_command) - np.array(snapshot.q))) < 2e-3


def test_estop_latches_until_acknowledged_and_reset(cell, model):
    emulator, loop, _ = cell
    start = here(loop)
    loop.execute(plan_joint(model, start, start + np.array([1.0, 0, 0, 0]), "quintic", 2.0))
    loop.wait_for(lambda s: s.lifecycle == Lifecycle.MOVING and s.motion.elapsed > 0.8, 5)
    called = time.monotonic()
    loop.estop()
    snapshot = loop.wait_for(lambda s: s.lifecycle == Lifecycle.ESTOP, 1)
    assert time.monotonic() - called < 0.1
    assert any(f.code == "ESTOP" and f.stop_category == 0 for f in snapshot.faults)
    loop.wait_for(lambda s: s.controller == "ESTOP", 1)
    deadline = time.monotonic() + 0.2  # drives off: the joints come to rest on their brakes
    while max(abs(v) for v in emulator.command(cmd="truth")["qd"]) > 0.01:
        assert time.monotonic() < deadline
    with pytest.raises(Conflict, match="acknowledge first"):
        loop.reset().result(2)
    with pytest.raises(Conflict):
        loop.enable().result(2)
    loop.acknowledge().result(2)
    assert loop.reset().result(5) == "connected"
    assert loop.snapshot().controller == "IDLE"


def test_joint_jog_moves_while_renewed_and_stops_on_release(cell, model):
    _, loop, _ = cell
    start = here(loop)
    end = time.monotonic() + 0.6
    while time.monotonic() < end:
        loop.jog("joint", [0.5, 0.0, 0.0, 0.0]).result(2)
        time.sleep(0.05)
    assert loop.snapshot().lifecycle == Lifecycle.JOGGING
    released = time.monotonic()
    loop.wait_for(lambda s: s.lifecycle == Lifecycle.ENABLED, 2)
    assert time.monotonic() - released < 0.2 + 0.1 + 0.15  # deadman + deceleration + slack
    loop.wait_for(lambda s: max(map(abs, s.qd)) < 0.01, 2)  # it settles on the hold point
    moved = here(loop)[0] - start[0]
    assert 0.2 < moved < 0.45  # about 0.5 rad/s for 0.6 s plus the deadman's tail
    assert abs(loop.snapshot().q_command[0] - here(loop)[0]) < 2e-3
    time.sleep(0.3)
    assert abs(here(loop)[0] - start[0] - moved) < 2e-3


def test_cartesian_jog_is_capped_at_250_mm_per_s(cell, model):
    _, loop, _ = cell
    start = np.array(loop.snapshot().tool)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        loop.jog("cartesian", [0.0, 0.0, 1.0]).result(2)  # asks for 1 m/s up
        time.sleep(0.05)
    snapshot = loop.snapshot()
    assert "250 mm/s" in snapshot.jog_reason
    loop.stop_motion().result(2)
    loop.wait_for(lambda s: s.lifecycle == Lifecycle.ENABLED, 2)
    rise = np.array(loop.snapshot().tool) - start
    assert 0.05 < rise[2] < 0.25 * 0.5 + 0.03
    assert abs(rise[0]) < 0.01 and abs(rise[1]) < 0.01


def test_a_reset_waits_for_the_brake_and_the_next_plan_starts_at_rest(cell, model):
    """A fault at full speed: the arm brakes; a reset asked for at once completes only when
    it has stopped, where it stopped, so the move planned from there runs cleanly."""
    _, loop, _ = cell
    start, motion = at_full_speed(loop, model)
    loop.raise_fault(CATALOGUE["VACUUM_LOST"], {"vacuum_kpa": -12.0}).result(2)  # category 2
    loop.acknowledge().result(2)
    asked = time.monotonic()
    assert loop.reset().result(5) == "enabled"
    took = time.monotonic() - asked
    snapshot = loop.snapshot()
    assert max(abs(v) for v in snapshot.qd) < 0.2, (took, snapshot.qd)  # at rest
    assert np.max(np.abs(np.array(snapshot.q_command) - np.array(snapshot.q))) < 5e-3
    assert loop.wait_motion(motion, 1).outcome == "aborted"
    back = succeeds(loop, plan_joint(model, here(loop), start, "jerk"))
    # at full speed within half the path tolerance (3-10 mrad alone, up to 21 in a full run)
    assert max(back.worst_error) < Tolerances().path.max() / 2


def test_a_held_up_emulator_catches_up_without_a_following_error(cell, model):
    """The machine stops running the emulator for 60 ms in a move at full speed (as this
    VM does now and then): the emulated device runs the overdue periods back to back,
    firmware and physics together, with the setpoints that queued meanwhile handed over at
    the times they were sent, and the arm keeps to its plan. (An emulator that stepped the
    hold-up's motion at once aborted this move on j1 at 0.083 rad.)"""
    emulator, loop, _ = cell
    _, motion = at_full_speed(loop, model)
    before = emulator.command(cmd="truth")["counters"]["caught_up_ticks"]
    emulator.command(cmd="faults", freeze_ms=60)
    status = loop.wait_motion(motion, 10)
    assert status.outcome == "succeeded", why(loop, status)
    assert max(status.worst_error) < 0.02
    counters = emulator.command(cmd="truth")["counters"]
    assert counters["caught_up_ticks"] - before >= 50  # it froze and caught up
    assert counters["lost_us"] == 0


def test_a_held_up_host_loop_leaves_the_move_on_plan(cell, model):
    """The host's loop is held up for 45 ms in a move at full speed (this thread keeps the
    interpreter, as a long collection or a busy API thread would): the controller carries the
    last setpoint on with its velocity and the plan's clock runs on by real time, so both
    agree where the arm should be afterwards (with the controller stopping at the last target
    after 15 ms and the plan's clock slowed to two periods, j1 erred 0.037 rad here)."""
    _, loop, _ = cell
    _, motion = at_full_speed(loop, model)
    interval = sys.getswitchinterval()
    sys.setswitchinterval(5.0)
    try:
        # A thread already waiting for the interpreter waits out the old interval and then
        # forces a switch (CPython reads it when the wait starts): let such waiters through
        # first, so that the hold below is whole (ci, stop 35: a 45 ms hold, 27.6 ms seen).
        time.sleep(0.005)
        end = time.perf_counter() + 0.045
        while time.perf_counter() < end:
            pass
    finally:
        sys.setswitchinterval(interval)
    status = loop.wait_motion(motion, 10)
    assert status.outcome == "succeeded", why(loop, status)
    assert max(status.worst_error) < 0.025  # rad: half the path tolerance
    # it was held up (the loop's statistics are refreshed once a second)
    loop.wait_for(lambda s: s.loop.jitter_max_ms > 35.0, 3)


class Oversleeping(RealClock):
    """The machine's clocks on a machine too busy for the loop: each of its waits ends
    `late` s after it was due (another process had the core)."""

    late = 0.012

    def wait(self, event, timeout: float) -> bool:
        fired = super().wait(event, timeout)
        time.sleep(self.late)
        return fired


def test_a_loop_that_cannot_keep_its_rate_says_so_and_stops_nothing(tmp_path, model):
    """Every cycle of the loop starting 12 ms late (a starved machine: at load 10-23 the loop
    ran at 77 Hz, p99 75 ms, and nothing said so) raises LOOP_SLOW, a warning with the
    measured rate and jitter that stops nothing; it clears when the loop keeps its rate
    again. (jitter_window 100: judged within a second or two.)"""
    clock = Oversleeping()
    settings = SyncSettings(clock=clock, jitter_window=100)
    for _, loop, _ in enabled_cell(tmp_path, model, settings):
        slow = loop.wait_for(lambda s: any(f.code == "LOOP_SLOW" and f.condition_active
                                           for f in s.faults), 10)
        (fault,) = [f for f in slow.faults if f.code == "LOOP_SLOW"]
        assert fault.severity == Severity.WARNING and fault.stop_category is None
        assert "Hz of 100" in fault.message and slow.loop.jitter_p99_ms > 10.0, fault.message
        assert slow.loop.rate_hz < 90.0
        assert slow.lifecycle == Lifecycle.ENABLED  # nothing stopped
        clock.late = 0.0
        kept = loop.wait_for(lambda s: not any(f.code == "LOOP_SLOW" and f.condition_active
                                               for f in s.faults), 10)
        assert kept.loop.jitter_p99_ms <= SLOW_JITTER * 10.0  # (ms: a period is 10 ms)
        assert kept.loop.rate_hz >= 90.0 and kept.lifecycle == Lifecycle.ENABLED


def test_refused_plans_change_nothing(cell, model):
    _, loop, _ = cell
    before = loop.snapshot()
    line = plan_line(model, (0, 0.9, 0.1), (0, 0.9, -0.03), SEED_PITCH, "constant", 1.3)
    with pytest.raises(TrajectoryRefused, match="hits the cell"):
        loop.execute(line)
    far = plan_joint(model, before.q, np.array(before.q) + np.array([0.3, 0, 0, 0]), "quintic", 1.0)
    succeeds(loop, far)
    stale_start = plan_joint(model, before.q, np.array(before.q) + np.array([0.6, 0, 0, 0]))
    with pytest.raises(Conflict, match=r"starts 0\.3"):
        loop.execute(stale_start).result(5)
    assert loop.snapshot().lifecycle == Lifecycle.ENABLED


def test_a_new_motion_preempts_with_a_controlled_stop(cell, model):
    """A plan sent while another runs: the running one brakes to a stop (preempted) and the
    new one starts from there. It is sent late in the first move, at ~0.25 rad/s, so that
    the time this thread takes to plan and send it (up to 0.1 s on a loaded machine: ci8's
    arm was 0.06 rad on at 0.6 rad/s) keeps the stop within the start tolerance."""
    _, loop, recorder = cell
    start = here(loop)
    first = loop.execute(plan_joint(model, start, start + np.array([1.0, 0, 0, 0]), "quintic", 3.0))
    first_id = first.result(5)
    loop.wait_for(lambda s: s.motion is not None and s.motion.elapsed > 2.4, 5)
    q_now = here(loop)
    second = plan_joint(model, q_now + np.array([0.01, 0, 0, 0]),
                        q_now + np.array([-0.2, 0, 0, 0]), "quintic", 1.0)
    second_id = loop.execute(second).result(5)
    status = loop.wait_motion(second_id, 5)
    assert status.outcome == "succeeded", why(loop, status)
    assert recorder.flush()
    outcomes = {r["motion_id"]: r["outcome"] for r in recorder.latest("motions", 10)}
    assert outcomes[first_id] == "preempted" and outcomes[second_id] == "succeeded"


def test_a_guarded_descent_ends_on_touch_and_overforce_stops_the_arm(cell, model):
    emulator, loop, _ = cell
    top = loop.layout.belt.top
    emulator.command(cmd="spawn_part", x=0.0, y=0.9, size=0.1, thickness=0.012)
    start = here(loop)
    above = ik_closed_form(model, (0.0, 0.9, 0.05), SEED_PITCH, near=start).joints
    succeeds(loop, plan_joint(model, start, above))
    bottom = top - 0.004  # below the belt's top: the touch ends it long before
    descent = plan_line(model, (0.0, 0.9, 0.05), (0.0, 0.9, bottom), SEED_PITCH,
                        "constant", (0.05 - bottom) / 0.04, near=above)
    status = loop.wait_motion(loop.execute(descent, guard_n=4.0).result(5), 10)
    assert status.outcome == "touched" and status.elapsed < descent.duration
    assert 4.0 <= status.peak_force_n < 8.0
    snapshot = loop.wait_for(lambda s: s.lifecycle == Lifecycle.ENABLED, 2)
    compression = snapshot.force_n / loop.layout.cup.rate
    # the piece's top (belt top + 12 mm) from the touch height and the bellows' compression
    assert snapshot.tool[2] + compression - top == pytest.approx(0.012, abs=1e-3)
    with pytest.raises(InvalidInput):
        loop.execute(descent, guard_n=50.0)  # a guard above the force limit is refused
    # unguarded, 12 mm deeper than the bellows' stroke: the load cell passes the limit
    here_q = here(loop)
    press = plan_line(model, tuple(snapshot.tool), (0.0, 0.9, bottom), SEED_PITCH,
                      "constant", 1.0, near=here_q)
    motion = loop.execute(press).result(5)
    assert loop.wait_motion(motion, 5).outcome == "aborted"
    faulted = loop.wait_for(lambda s: s.lifecycle == Lifecycle.FAULT, 2)
    overforce = next(f for f in faulted.faults if f.code == "OVERFORCE")
    assert overforce.details["force_n"] > loop.settings.force_limit_n


def test_an_unguarded_move_that_ends_pressing_warns(cell, model):
    emulator, loop, recorder = cell
    top, rate = loop.layout.belt.top, loop.layout.cup.rate
    emulator.command(cmd="spawn_part", x=0.0, y=0.9, size=0.1, thickness=0.012)
    start = here(loop)
    above = ik_closed_form(model, (0.0, 0.9, 0.05), SEED_PITCH, near=start).joints
    free = succeeds(loop, plan_joint(model, start, above))
    assert free.warning == ""  # nothing touched
    pressed = top + 0.012 - 12.0 / rate  # the bellows compressed to ~12 N: below the limit
    line = plan_line(model, (0.0, 0.9, 0.05), (0.0, 0.9, pressed), SEED_PITCH, "quintic",
                     3.0, near=above)
    status = succeeds(loop, line)  # no fault: but the operator is told
    assert "pressed on something" in status.warning and 5.0 < status.peak_force_n < 20.0
    assert recorder.flush()
    contact = [e for e in recorder.latest("events", 50) if e["kind"] == "contact"]
    assert len(contact) == 1 and contact[0]["data"]["force_n"] > 5.0
    motion = recorder.latest("motions", 1)[0]
    assert "pressed on something" in motion["plan"]["warning"]


@pytest.fixture
def light_cell(tmp_path, model):
    """The cell of `cell`, with a 12 N force limit: below what the fully compressed bellows
    push (18 N), so an arm stopped pressing on the belt stays above the limit."""
    yield from enabled_cell(tmp_path, model, SyncSettings(force_limit_n=12.0))


def jog_for(loop: SyncLoop, velocity: list[float], until, timeout: float):
    """Renew a Cartesian jog every 50 ms until `until(snapshot)` or the timeout; return the
    last snapshot."""
    deadline = time.monotonic() + timeout
    while True:
        loop.jog("cartesian", velocity).result(2)
        snapshot = loop.snapshot()
        if until(snapshot) or time.monotonic() > deadline:
            return snapshot
        time.sleep(0.05)


def at_rest(loop: SyncLoop):
    """The snapshot once a jog's deadman has run out and the arm has stopped."""
    time.sleep(DEADMAN + 0.05)
    return loop.wait_for(lambda s: max(map(abs, s.qd)) < 0.01, 3)


def test_a_relief_jog_frees_an_arm_pressing_on_the_belt(light_cell, model):
    """Stopped pressing on the belt above the force limit, the arm cannot be reset (the
    cause lasts) nor planned; once the fault is acknowledged the operator may jog it free in
    fault, at a tenth of the jog speed, never pressing harder (a jog down stops once the
    force rises 5 N, and that way is refused after); free, only the reset is left."""
    emulator, loop, _ = light_cell
    top = loop.layout.belt.top
    start = here(loop)
    above = ik_closed_form(model, (0.0, 0.9, 0.05), SEED_PITCH, near=start).joints
    succeeds(loop, plan_joint(model, start, above))
    # on a 12 mm piece, at 80 mm/s towards 10 mm of compression (15 N): stopped past 12 N
    emulator.command(cmd="spawn_part", x=0.0, y=0.9, size=0.1, thickness=0.012)
    bottom = top + 0.012 - 0.010
    press = plan_line(model, (0.0, 0.9, 0.05), (0.0, 0.9, bottom), SEED_PITCH,
                      "constant", (0.05 - bottom) / 0.08, near=above)
    pressed = run(loop, press)
    assert pressed.outcome == "aborted", why(loop, pressed)
    pressing = at_rest(loop)
    assert pressing.lifecycle == Lifecycle.FAULT and pressing.force_n > 12.0
    with pytest.raises(Conflict, match="acknowledge OVERFORCE first"):
        loop.jog("cartesian", [0.0, 0.0, 0.05]).result(2)
    loop.acknowledge(None).result(2)
    with pytest.raises(Conflict, match="contact force"):
        loop.reset().result(5)
    # pushing further down: stopped at the rise (10 mm more would press the rigid holder on
    # the piece), and that way is refused from then on
    with pytest.raises(Conflict, match="that way pressed harder"):
        jog_for(loop, [0.0, 0.0, -0.05], lambda s: False, 2.0)
    stopped = at_rest(loop)
    assert stopped.lifecycle == Lifecycle.FAULT
    # stopped at the rise: past 18 N the rigid holder meets the piece, where 0.1 mm is
    # several N, and a count of the drives (0.39 mrad, 0.35 mm at the tool) up to ~25 N
    # (22-24 N seen at 16 microsteps, 38-43 N at 4); pushed on for the 2 s it reaches
    # ~150 N (measured)
    assert stopped.force_n < 60.0
    with pytest.raises(Conflict, match="that way pressed harder"):
        loop.jog("cartesian", [0.01, 0.0, -0.05]).result(2)
    # up, held for 3 s: a tenth of the 50 mm/s asked for, until the bellows is free
    z0 = stopped.tool[2]
    free = jog_for(loop, [0.0, 0.0, 0.05], lambda s: False, 3.0)
    assert 0.010 < free.tool[2] - z0 < 0.018  # m (5 mm/s for 3 s, less its start)
    assert free.force_n < 1.0 and free.lifecycle == Lifecycle.FAULT
    at_rest(loop)
    with pytest.raises(Conflict, match="nothing to relieve"):
        loop.jog("cartesian", [0.0, 0.0, 0.05]).result(2)
    assert loop.reset().result(5) == "enabled"
