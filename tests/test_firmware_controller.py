"""One behaviour, two implementations: the firmware's controller (firmware/core, built here
with the host's g++) and the emulator's Python model (twin/emulator/controller.py) run the
same scripts (boot, enable, the seed's quintic joint move streamed at 100 Hz, the watchdog,
the e-stop button, bad setpoints and settings, suction and the belt) with ideal drivers, and
must agree: every acknowledgement and every tick's state and fault exactly, the step
generators to within 2 counts (float32 on the board, float64 in the model)."""

from __future__ import annotations

import numpy as np
import pytest

from twin.arm.ik import ik_closed_form
from twin.arm.seed import SEED_P1, SEED_P2, SEED_PITCH
from twin.arm.trajectory import plan_joint
from twin.emulator.controller import Controller
from twin.link.framing import Decoder, encode_frame
from twin.link.protocol import (
    COUNTS_PER_RAD,
    Configure,
    Conveyor,
    Enable,
    EStop,
    Heartbeat,
    Home,
    Inputs,
    Reset,
    Setpoint,
    Suction,
    decode,
    encode,
)

from .firmware_host import host_program

TICK_US = 1000  # the control period of both, us


@pytest.fixture(scope="module")
def firmware(tmp_path_factory):
    """The firmware's controller on a script."""
    return host_program(tmp_path_factory.mktemp("firmware"), "scenario")


def python_model(script: list[str]) -> list[str]:
    """The same script through the Python model, answered in the same words."""
    out: list[str] = []
    controller: Controller | None = None
    counts = np.zeros(4)
    low, high = np.full(4, -np.inf), np.full(4, np.inf)
    for line in script:
        word, *args = line.split()
        if word == "new":
            controller = Controller(int(args[0]))
            counts = np.array([float(a) for a in args[1:]])
        elif word == "switches":
            low, high = np.array(args[:4], dtype=float), np.array(args[4:], dtype=float)
        elif word == "frame":
            assert controller is not None
            (frame,) = Decoder().feed(bytes.fromhex(args[1]))
            ack = controller.handle(decode(frame), frame.seq, int(args[0]))
            out.append(f"ack {frame.kind} {frame.seq} {int(ack.result)}")
        elif word == "tick":
            assert controller is not None
            inputs = int(args[1])
            for j in range(4):
                if counts[j] < low[j] or counts[j] > high[j]:
                    inputs |= 0x04 << j
            steps = controller.tick(int(args[0]), counts, Inputs(inputs))
            counts = steps
            out.append("tick " + " ".join(str(int(s)) for s in steps)
                       + f" {int(controller.state)} {int(controller.fault)}"
                       + f" {int(controller.drives)} {int(controller.brake)}"
                       + f" {controller.homed} "
                       + " ".join(str(int(o)) for o in controller.origin))
    return out


class Script:
    """A script: host frames at given times between control ticks every TICK_US."""

    def __init__(self, q: np.ndarray) -> None:
        counts = np.rint(q * COUNTS_PER_RAD).astype(int)
        self.lines = [f"new 0 {' '.join(str(c) for c in counts)}"]
        self.now = 0
        self.seq = 0

    def send(self, message) -> None:
        self.seq += 1
        kind, payload = encode(message)
        self.lines.append(f"frame {self.now} {encode_frame(kind, self.seq, payload).hex()}")

    def run(self, us: int, inputs: int = 0, every=None) -> None:
        """Tick for `us`; `every(now)` may send frames before each tick."""
        for _ in range(us // TICK_US):
            self.now += TICK_US
            if every is not None:
                every(self.now)
            self.lines.append(f"tick {self.now} {inputs}")


def compare(firmware, script: Script) -> list[str]:
    ours, theirs = firmware(script.lines), python_model(script.lines)
    assert len(ours) == len(theirs)
    worst = 0
    for k, (a, b) in enumerate(zip(ours, theirs, strict=True)):
        if a.startswith("ack"):
            assert a == b, (k, a, b)
        else:
            fa, fb = a.split(), b.split()
            assert fa[6] == fb[6], (k, a, b)  # the fault
            # the state, drives and brakes, the joints homed and where homing found them: the
            # same, or a period apart where a joint's deceleration ends or a slow homing
            # approach reaches its switch (float32 against float64: a count can fall a tick
            # apart); everything but the drives and brakes in one period
            near = [theirs[i].split() for i in (k - 1, k, k + 1)
                    if 0 <= i < len(theirs) and theirs[i].startswith("tick")]
            assert fa[7:9] in [n[7:9] for n in near], (k, a, b)
            assert fa[5:6] + fa[9:] in [n[5:6] + n[9:] for n in near], (k, a, b)
            worst = max(worst, *(abs(int(x) - int(y)) for x, y in zip(fa[1:5], fb[1:5],
                                                                       strict=True)))
    assert worst <= 2, worst
    return ours


def compare_events(firmware, script: Script, slack_ticks: int) -> list[list[str]]:
    """Run both and compare what happens, not each tick: every change of state, fault,
    joints homed and where homing found them, the same changes in the same order, each within
    `slack_ticks` of the other's, and the acknowledgements and the last tick's steps (within 2
    counts). For the homing cycle: its slow approaches cross a count a tick apart in float32
    and float64, and each phase starts where the last ended, so its events drift apart (by 8
    ticks over two joints). The firmware's ticks, split."""
    ours, theirs = firmware(script.lines), python_model(script.lines)
    assert [a for a in ours if a.startswith("ack")] == [b for b in theirs if b.startswith("ack")]

    def events(lines: list[str]) -> list[tuple[int, list[str]]]:
        ticks = [line.split() for line in lines if line.startswith("tick")]
        return [(k, t[5:7] + t[9:]) for k, t in enumerate(ticks)
                if k == 0 or t[5:7] + t[9:] != ticks[k - 1][5:7] + ticks[k - 1][9:]]

    a, b = events(ours), events(theirs)
    assert [e for _, e in a] == [e for _, e in b], (a, b)
    assert all(abs(ka - kb) <= slack_ticks for (ka, _), (kb, _) in zip(a, b, strict=True)), (a, b)
    last_a, last_b = ours[-1].split(), theirs[-1].split()
    assert max(abs(int(x) - int(y)) for x, y in zip(last_a[1:5], last_b[1:5], strict=True)) <= 2
    return [line.split() for line in ours if line.startswith("tick")]


def test_the_seed_move_then_the_watchdog(firmware, model):
    arm = model
    q1 = ik_closed_form(arm, SEED_P1, SEED_PITCH, near=arm.pose("home")).joints
    q2 = ik_closed_form(arm, SEED_P2, SEED_PITCH, near=q1).joints
    plan = plan_joint(arm, q1, q2, "quintic", 5.0)  # the seed's move
    script = Script(q1)
    script.send(Suction(True))  # refused while booting
    script.run(150_000)  # BOOT -> IDLE at 100 ms
    script.send(Enable(True))
    script.run(60_000)  # ENABLED once the brakes are free, 50 ms on
    start = script.now

    def stream(now: int) -> None:
        if (now - start) % 10_000 == 0:  # setpoints at 100 Hz, as the twin sends them
            t = min((now - start) * 1e-6, plan.duration)
            q, qd, _ = plan.evaluate(np.array([t]))
            script.send(Setpoint(now, tuple(q[0]), tuple(qd[0])))

    script.run(5_200_000, every=stream)
    script.send(Conveyor(1))
    script.run(300_000)  # silence: the watchdog's controlled stop at 200 ms
    answers = compare(firmware, script)
    ticks = [a.split() for a in answers if a.startswith("tick")]
    assert ticks[120][5] == "1" and ticks[200][5] == "2"  # IDLE after boot, ENABLED
    assert ticks[-1][5:7] == ["3", "1"]  # FAULT, COMMS_TIMEOUT
    moved = np.array([int(v) for v in ticks[210 + 5100][1:5]]) / COUNTS_PER_RAD
    assert np.max(np.abs(moved - q2)) < 2e-3  # the firmware followed the seed's move
    assert answers[0] == f"ack {0x02} 1 1"  # suction while booting: REJECTED


def test_estop_button_reset_bad_setpoints_and_settings(firmware):
    script = Script(np.array([0.0, 1.2, -1.6, -1.1708]))
    script.run(120_000)
    script.send(Enable(True))
    script.run(60_000)
    script.send(Setpoint(script.now, (0.0, 3.0, -1.6, -1.1708), (0.0,) * 4))  # j2 beyond
    script.run(20_000)
    script.send(Reset())
    script.send(Enable(True))
    script.run(20_000, every=lambda now: script.send(Heartbeat(now)))
    script.run(30_000, inputs=int(Inputs.ESTOP_BUTTON))  # the button: ESTOP at once
    script.send(Reset())  # refused while it is pressed
    script.run(10_000)
    script.send(Reset())
    script.send(EStop())
    script.send(Reset())
    good = Configure((25.0,) * 4, (0.0,) * 4, (0.0,) * 4, (2.0, 1.5, 2.0, 3.0),
                     (5.0, 4.0, 5.0, 8.0), (-2.9,) * 4, (2.9,) * 4, 500, 300)
    script.send(good)
    bad = Configure(*(getattr(good, f) for f in ("kp", "ki", "kd", "max_velocity",
                                                 "max_acceleration", "lower")), (-3.0,) * 4,
                    500, 300)  # upper below lower
    script.send(bad)
    script.send(Setpoint(script.now, (0.0,) * 4, (0.0,) * 4))  # while IDLE
    script.run(50_000, inputs=int(Inputs.LIMIT_J3))
    answers = compare(firmware, script)
    acks = [a.split()[3] for a in answers if a.startswith("ack")]
    # enable ok, setpoint invalid, reset ok, enable ok, heartbeats ok..., reset refused,
    # reset ok, e-stop ok, reset ok, good settings ok, bad invalid, setpoint while idle refused
    assert acks[:4] == ["0", "2", "0", "0"]
    assert acks[-7:] == ["1", "0", "0", "0", "0", "2", "1"]


def test_the_drives_have_power_only_from_enable_and_the_brakes_hold_whenever_they_do_not(
        firmware):
    park = (0.0, 1.2, -1.6, -1.1708)
    script = Script(np.array(park))
    marks: dict[str, int] = {}

    def mark(name: str) -> None:
        marks[name] = sum(1 for line in script.lines if line.startswith("tick"))

    script.run(150_000)  # BOOT, then IDLE: unpowered, braked
    mark("enable")
    script.send(Enable(True))
    script.run(100_000)
    mark("move")
    script.send(Setpoint(script.now, (0.3, *park[1:]), (1.0, 0.0, 0.0, 0.0)))
    script.run(100_000)
    mark("disable")
    script.send(Enable(False))  # mid-move: a controlled stop, then the brakes, then power off
    script.run(600_000)
    mark("enable again")
    script.send(Enable(True))
    script.run(100_000, every=lambda now: script.send(Heartbeat(now)))
    mark("estop")
    script.send(EStop())
    script.run(20_000)
    mark("reset")
    script.send(Reset())
    script.run(100_000)
    mark("switch")
    script.send(Enable(True))
    script.run(100_000, every=lambda now: script.send(Heartbeat(now)))
    script.run(200_000, inputs=int(Inputs.LIMIT_J2))
    ticks = [a.split() for a in compare(firmware, script) if a.startswith("tick")]
    state = [int(t[5]) for t in ticks]
    power = [(int(t[7]), int(t[8])) for t in ticks]  # (drives, brake)
    steps = np.array([[int(v) for v in t[1:5]] for t in ticks])

    def first(since: str, condition) -> int:
        return next(k for k in range(marks[since], len(ticks)) if condition(k)) - marks[since]

    assert set(power[:marks["enable"]]) == {(0, 1)}  # from power-up: no drive, brakes on
    # ENABLE: power at once, the brakes freed, ENABLED 50 ms on (no step before)
    assert power[marks["enable"]] == (1, 1) and state[marks["enable"]] == 1
    released = first("enable", lambda k: state[k] == 2)
    assert released == 49 and power[marks["enable"] + released] == (1, 0)
    assert np.all(steps[:marks["move"]] == steps[0])
    # disabled mid-move: still powered and free while it decelerates, then braked, then off
    moving = first("disable", lambda k: np.all(steps[k:marks["enable again"]] == steps[k]))
    braked = first("disable", lambda k: power[k][1] == 1)
    unpowered = first("disable", lambda k: power[k][0] == 0)
    assert state[marks["disable"]] == 1 and moving > 10
    # (braked once it has settled, 250 ms after its last step rate: its last periods ask
    # less than a count)
    assert 250 <= braked - moving < 270 and unpowered - braked == 50
    # an e-stop: power off and brakes on in the same period; a reset moves nothing
    assert power[marks["estop"]] == (0, 1) and state[marks["estop"]] == 4
    assert np.all(steps[marks["estop"]:marks["switch"]] == steps[marks["estop"]])
    assert set(power[marks["reset"]:marks["switch"]]) == {(0, 1)}
    assert state[marks["switch"] - 1] == 1  # IDLE after the reset
    # a limit switch on a joint at rest (a broken wire, say): FAULT, the brakes on at once
    # (nothing has moved for 250 ms), the drives off 50 ms on
    tripped = first("switch", lambda k: state[k] == 3) + marks["switch"]
    assert power[tripped] == (1, 1) and power[tripped + 49] == (1, 1)
    assert power[tripped + 50] == (0, 1)


PARK = np.array([0.0, 1.2, -1.6, -1.1708])


def homing_script(model, offset: np.ndarray, broken: int | None = None) -> Script:
    """Power up believing the arm parked while it stands `offset` (rad) from there; the
    switches at the URDF's limits (in the steps' counts, so shifted by the offset); ENABLE,
    HOME, heartbeats at 20 Hz. `broken`: that joint's switch never opens."""
    script = Script(PARK)
    shift = np.rint(offset * COUNTS_PER_RAD).astype(int)
    low = np.ceil(model.limits.lower * COUNTS_PER_RAD).astype(int) - shift
    high = np.floor(model.limits.upper * COUNTS_PER_RAD).astype(int) - shift
    if broken is not None:
        low[broken], high[broken] = -10**9, 10**9
    script.lines.insert(0, "switches " + " ".join(str(v) for v in (*low, *high)))
    script.run(150_000)
    script.send(Enable(True))
    script.run(60_000)
    script.send(Home())
    script.run(12_000_000, every=lambda now: now % 50_000 == 0 and script.send(Heartbeat(now)))
    return script


def test_homing_finds_where_the_joints_are_from_their_switches(firmware, model):
    """GRBL's cycle (seek, back off, locate slowly, pull off) joint by joint, j4 first: both
    implementations agree tick by tick, and where they find the joints is where they stand,
    to a count, however far from the park pose they woke."""
    offset = np.array([-0.4, 0.3, 0.25, -0.5])
    script = homing_script(model, offset)
    ticks = compare_events(firmware, script, slack_ticks=50)
    state = [int(t[5]) for t in ticks]
    homed = [int(t[9]) for t in ticks]
    started = state.index(5)  # HOMING
    done = next(k for k in range(started, len(ticks)) if state[k] == 2)  # ENABLED again
    # the joints homed one at a time, j4, j3, j2, j1
    assert [homed[k] for k in sorted({homed.index(m) for m in set(homed)})] == [0, 8, 12, 14, 15]
    assert homed[done] == 0x0F and homed[started - 1] == 0
    origin = np.array([int(v) for v in ticks[done][10:14]])
    truth = np.rint(offset * COUNTS_PER_RAD)
    assert np.all(np.abs(origin - truth) <= 1), (origin, truth)
    # after it every joint stands a pull-off inside its limit, at rest, and no fault
    steps = np.array([int(v) for v in ticks[-1][1:5]])
    joints = (steps + origin) / COUNTS_PER_RAD
    assert np.all(joints < model.limits.upper) and np.all(joints > model.limits.lower)
    assert set(state[done:]) == {2} and {int(t[6]) for t in ticks} == {0}
    assert (done - started) * TICK_US * 1e-6 < 11.0  # seconds, from 0.3-0.5 rad off park


def test_a_switch_that_never_opens_fails_homing_and_homes_nothing(firmware, model):
    script = homing_script(model, np.zeros(4), broken=1)  # j2's wire cut
    ticks = compare_events(firmware, script, slack_ticks=50)
    assert ticks[-1][5:7] == ["3", "5"]  # FAULT HOMING_FAILED
    assert int(ticks[-1][9]) == 0  # j4 and j3 were homed, and are not any more
    assert max(int(t[9]) for t in ticks) == 12


def test_home_is_refused_unless_enabled_and_setpoints_while_homing(firmware, model):
    script = Script(PARK)
    script.run(150_000)
    script.send(Home())  # IDLE: refused
    script.send(Enable(True))
    script.run(60_000)
    script.send(Home())
    script.run(10_000)
    script.send(Setpoint(script.now, tuple(PARK), (0.0,) * 4))  # while homing: refused
    script.send(Enable(False))  # ends the cycle: IDLE, nothing homed
    script.run(10_000)
    answers = compare(firmware, script)
    acks = [a.split()[3] for a in answers if a.startswith("ack")]
    assert acks == ["1", "0", "0", "1", "0"]
    assert answers[-1].split()[5] == "1" and answers[-1].split()[9] == "0"
