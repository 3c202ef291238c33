"""The firmware itself (firmware/build/armtwin.elf, built by `make firmware`) on a simulated
ATmega2560 at 16 MHz (simavr, cycle-accurate), with the plant on its pins and the project's
own SerialLink on the other end of the pty: every message answered, STATE at its rate without
gaps, the watchdog and the e-stop timed in the chip's own time, and a hostile wire.

The chip's times come from the emulator's test-only "chip" command: its clock, when each
message type last entered the chip's UART, and the cycle of the last step pulse; a STATE's
device_time_us is the firmware's micros(), the same clock."""

from __future__ import annotations

import itertools
import random
import subprocess
import time

import numpy as np
import pytest
import serial

from twin.emulator.chip import Chip
from twin.emulator.process import EmulatorProcess
from twin.link.framing import Decoder, encode_frame
from twin.link.protocol import (
    COUNTS_PER_RAD,
    Ack,
    AckResult,
    BeltMode,
    Configure,
    ControllerState,
    Conveyor,
    Enable,
    EStop,
    FaultCode,
    Heartbeat,
    Kind,
    Reset,
    ResetCause,
    Setpoint,
    State,
    Status,
    Suction,
    decode,
    encode,
)
from twin.link.transport import SerialLink

from .firmware_host import firmware_elf

#: the firmware's control period and its UART's byte time at 1,000,000 baud, us
CONTROL_US = 4000
BYTE_US = 10


@pytest.fixture(scope="module")
def elf():
    return firmware_elf()


@pytest.fixture
def chip(tmp_path, elf):
    process = EmulatorProcess(tmp_path, "--firmware", str(elf))
    yield process
    process.close()


@pytest.fixture
def link(chip):
    with SerialLink(str(chip.link)) as link:
        link.wait_connected(5.0)
        link.wait_state(lambda s: s.state == ControllerState.IDLE, 5.0)
        yield link


def answer(link: SerialLink, message) -> AckResult:
    return link.wait_ack(link.send(message), 1.0).result


def configure(**changes) -> Configure:
    """The firmware's defaults (firmware/core/controller.h), with `changes`."""
    values = dict(kp=(25.0,) * 4, ki=(0.0,) * 4, kd=(0.0,) * 4,
                  max_velocity=(2.2, 1.65, 2.2, 3.3), max_acceleration=(5.5, 4.4, 5.5, 8.8),
                  lower=(-2.96706, -1.5708, -2.61799, -2.61799),
                  upper=(2.96706, 2.61799, 2.61799, 2.61799), feedback_hz=250, watchdog_ms=200)
    values.update(changes)
    return Configure(**values)


def test_every_message_is_answered_with_its_result(link, chip):
    state = link.latest()[0]
    assert state.fault == FaultCode.NONE  # parked in the home pose: j2 at 1.2 rad
    assert state.counts[1] == round(1.2 * COUNTS_PER_RAD)
    held = np.array(state.position)
    assert answer(link, Heartbeat(1)) == AckResult.OK
    assert answer(link, Setpoint(1, tuple(held), (0.0,) * 4)) == AckResult.REJECTED  # idle
    assert answer(link, Reset()) == AckResult.OK  # nothing latched: nothing to do
    assert answer(link, configure(max_velocity=(0.0,) * 4)) == AckResult.INVALID
    assert answer(link, configure(feedback_hz=5000)) == AckResult.INVALID
    assert answer(link, Enable(True)) == AckResult.OK
    assert link.wait_state(lambda s: s.state == ControllerState.ENABLED, 1.0)
    assert answer(link, Enable(True)) == AckResult.REJECTED  # already enabled
    assert answer(link, Setpoint(2, tuple(held), (0.0,) * 4)) == AckResult.OK
    assert link.wait_state(lambda s: s.last_setpoint > 0, 1.0)
    assert answer(link, Suction(True)) == AckResult.OK
    assert answer(link, Conveyor(BeltMode.INDEX)) == AckResult.OK
    assert answer(link, Conveyor(BeltMode.STOP)) == AckResult.OK
    assert answer(link, Suction(False)) == AckResult.OK
    beyond = (held[0], 3.0, held[2], held[3])  # j2's upper limit is 2.618 rad
    assert answer(link, Setpoint(3, beyond, (0.0,) * 4)) == AckResult.INVALID
    faulted = link.wait_state(lambda s: s.state == ControllerState.FAULT, 1.0)
    assert faulted.fault == FaultCode.BAD_SETPOINT
    assert answer(link, Reset()) == AckResult.OK
    assert link.wait_state(lambda s: s.state == ControllerState.IDLE, 1.0)
    assert answer(link, configure(watchdog_ms=300)) == AckResult.OK
    assert answer(link, EStop()) == AckResult.OK
    assert link.wait_state(lambda s: s.state == ControllerState.ESTOP, 1.0)
    assert answer(link, Enable(True)) == AckResult.REJECTED
    assert answer(link, Suction(True)) == AckResult.REJECTED  # no suction in e-stop
    assert answer(link, Reset()) == AckResult.OK
    assert link.wait_state(lambda s: s.state == ControllerState.IDLE, 1.0)
    stats = link.stats()
    assert stats.crc_errors == stats.malformed == stats.protocol_errors == 0


def counted(link: SerialLink):
    """The link's counters and its newest STATE, read together (no frame between them)."""
    while True:
        stats, state = link.stats(), link.latest()[0]
        if link.stats().frames_rx == stats.frames_rx:
            return stats, state


def test_state_comes_at_the_configured_rate_without_gaps(link):
    for rate_hz, seconds in ((250, 10.0), (500, 3.0)):
        assert answer(link, configure(feedback_hz=rate_hz)) == AckResult.OK
        time.sleep(0.1)  # the new rate is under way
        before, first = counted(link)
        time.sleep(seconds)
        after, last = counted(link)
        span_us = (last.device_time_us - first.device_time_us) % (1 << 32)
        # nothing else was sent: STATE, and STATUS once a second (its phase: one either way)
        frames = after.frames_rx - before.frames_rx - span_us / 1e6
        assert after.dropped == before.dropped and after.replayed == before.replayed
        assert frames == pytest.approx(span_us * rate_hz / 1e6, abs=2)  # no gap, no extra
        assert frames > 0.9 * seconds * rate_hz  # and the chip kept real time
        assert last.state == ControllerState.IDLE


def test_the_simulated_line_runs_at_the_real_lines_speed(elf):
    """1,000,000 baud, 8N1: a byte is 10 bits, 10 us. simavr fixes a byte's time when UBRR0L
    is written, with the doubler (U2X0) as it is then, and counts a parity bit that 8N1 does
    not have; the firmware wrote the doubler after the baud rate, and its simulated line ran
    at 352 cycles a byte (22 us). The board keeps the byte time to the registers as they
    are, as the hardware does; the firmware now writes the doubler first, as GRBL does."""
    board = Chip(elf)
    try:
        board.run_to(100_000)  # past setup()
        assert board.byte_us() == BYTE_US
    finally:
        board.close()


def chip_us(chip: EmulatorProcess) -> dict:
    return chip.command(cmd="chip")


def test_watchdog_stops_at_200_ms_of_chip_time(link, chip):
    assert answer(link, configure(feedback_hz=1000)) == AckResult.OK  # a STATE per period
    assert answer(link, Enable(True)) == AckResult.OK
    held = link.wait_state(lambda s: s.state == ControllerState.ENABLED, 1.0).position
    for k in range(20):
        link.send(Setpoint(k, held, (0.0,) * 4))
        time.sleep(0.01)
    faulted = link.wait_state(lambda s: s.state == ControllerState.FAULT, 2.0)
    assert faulted.fault == FaultCode.COMMS_TIMEOUT
    probes = chip_us(chip)
    last_heard = probes["written_us"][str(int(Kind.SETPOINT))]
    setpoint_bytes = len(encode_frame(Kind.SETPOINT, 0, encode(Setpoint(0, held, held))[1]))
    # when the chip first said FAULT, by its own clock: the first FAULT STATE it sent (the
    # host may have missed it: a host that does not read loses STATEs, as a board's USB
    # bridge drops them)
    fault_us = probes["entered_us"]["FAULT"]
    assert fault_us <= faulted.device_time_us
    quiet_ms = (fault_us - last_heard) / 1e3
    # the frame's last byte is read ~0.45 ms after it entered the UART; the watchdog fires
    # at the first control period (4 ms) past 200 ms; a STATE (1 ms) reports it, within a
    # loop pass (~1.5 ms). The firmware's clock (micros(), in STATE) starts 1.9 ms after the
    # chip's (its C runtime clears RAM and the Arduino core's init() runs first: measured
    # 1,908-1,924 us at 240 ms of chip time, 2026-12-24, this firmware and the one before the
    # even steps alike), so the quiet time reads up to 2 ms short (it read 199.02 ms once)
    bytes_ms = setpoint_bytes * BYTE_US / 1e3
    assert 200.0 + bytes_ms - 2.0 <= quiet_ms <= 200.0 + bytes_ms + CONTROL_US / 1e3 + 2.5, \
        quiet_ms


def test_estop_stops_the_step_pulses_within_its_own_bytes_time(link, chip):
    assert answer(link, Enable(True)) == AckResult.OK
    q = np.array(link.wait_state(lambda s: s.state == ControllerState.ENABLED, 1.0).position)
    velocity = np.array([1.0, -1.0, 1.0, 1.0])  # rad/s, away from the home pose's limits:
    for k in range(50):  # 2,546 steps/s a joint, a pulse every ~100 us among the four
        link.send(Setpoint(k, tuple(q + velocity * 0.01 * k), tuple(velocity)))
        time.sleep(0.01)
    assert answer(link, EStop()) == AckResult.OK
    stopped = link.wait_state(lambda s: s.state == ControllerState.ESTOP, 1.0)
    time.sleep(0.1)
    probes = chip_us(chip)
    frame_in = probes["written_us"][str(int(Kind.ESTOP))]
    last_step = probes["probes"]["last_step_cycle"] / (probes["clock_hz"] / 1e6)
    assert frame_in - 400 < last_step  # it was stepping when the frame came
    # and stopped as its last byte came in: 9 bytes at 10 us, then the receive interrupt
    # (not the main loop, which may be in a 1.4 ms control period)
    estop_bytes = len(encode_frame(Kind.ESTOP, 0, b""))
    assert last_step - frame_in < estop_bytes * BYTE_US + 200, last_step - frame_in
    print(f"\nlast step pulse {last_step - frame_in:.1f} us after the ESTOP frame entered")
    assert link.latest()[0].counts == stopped.counts  # and stays stopped


def hostile_bytes(rng: random.Random, link_seq: int, count: int) -> tuple[bytes, set[int]]:
    """64 KiB of garbage with `count` heartbeat frames among it, a fifth of them with a byte
    flipped; the bytes and the sequence numbers of the intact ones."""
    garbage = bytearray(rng.randbytes(64 * 1024))
    chunks, intact = [], set()
    step = len(garbage) // count
    for i in range(count):
        seq = link_seq + i
        frame = bytearray(encode_frame(Kind.HEARTBEAT, seq, encode(Heartbeat(seq))[1]))
        if rng.random() < 0.2:
            frame[rng.randrange(1, len(frame) - 1)] ^= 1 << rng.randrange(8)
        else:
            intact.add(seq)
        chunks.append(bytes(garbage[i * step:(i + 1) * step]) + bytes(frame))
    return b"".join(chunks), intact


@pytest.mark.parametrize("held_up", [False, True], ids=["on time", "emulator held up"])
def test_garbage_and_corrupted_frames_never_reset_the_chip(chip, held_up):
    """Held up: the emulator stops running for 80 ms three times, as a busy host does to it;
    what the host wrote meanwhile still reaches the chip as it was written, 256 bytes every
    10 ms, not as one burst its 512-byte receive ring cannot take (every answer came)."""
    rng = random.Random(7)
    data, intact = hostile_bytes(rng, 1000, 200)
    port = serial.Serial(str(chip.link), 1_000_000, timeout=0)  # reads never wait
    decoder = Decoder()
    acks, states = set(), []

    def take() -> None:
        for frame in decoder.feed(port.read(65536)):
            message = decode(frame)
            if frame.kind == Kind.ACK and message.kind == Kind.HEARTBEAT:
                acks.add(message.seq)
            elif frame.kind == Kind.STATE:
                states.append(message)

    try:
        deadline = time.monotonic() + 5
        while not (states and states[-1].state == ControllerState.IDLE) and \
                time.monotonic() < deadline:  # booted and talking
            take()
            time.sleep(0.01)
        states.clear()
        for start in range(0, len(data), 256):  # 25 kB/s: a quarter of the line's rate
            if held_up and start % (64 * 256) == 32 * 256:
                chip.command(cmd="faults", freeze_ms=80)
            port.write(data[start:start + 256])
            take()
            time.sleep(0.01)
        # every intact frame answered: the chip may run behind the wall clock (a slow or
        # busy host), so wait on the answers themselves, then 0.5 s more for any extra
        deadline = time.monotonic() + 30.0
        while not intact <= acks and time.monotonic() < deadline:
            take()
            time.sleep(0.01)
        deadline = time.monotonic() + 0.5
        while time.monotonic() < deadline:
            take()
            time.sleep(0.01)
        counters = chip.command(cmd="truth")["counters"]
        counters["uart_overruns"] = chip.command(cmd="chip")["overruns"]
    finally:
        port.close()
    # every intact frame answered (the emulator's counters say where a lost one went: the
    # host's pty full, tx_overflow; the chip's queue, protocol_errors; else the chip's ring)
    # but one a byte overrun in the UART cost (the receive interrupt late: as on the real
    # chip, about one byte in 90 kB here, each costing at most the frame it fell in)
    assert len(intact - acks) <= counters["uart_overruns"], f"{sorted(intact - acks)} {counters}"
    times = [s.device_time_us for s in states]
    assert all(b > a for a, b in itertools.pairwise(times))  # one clock: no reset
    assert {s.state for s in states} == {ControllerState.IDLE}
    span_s = (times[-1] - times[0]) / 1e6  # the chip's time the hostile bytes took
    assert span_s > 2.0 and len(states) > 0.8 * 250 * span_s  # and feedback never stopped


def test_a_flood_at_the_line_rate_loses_frames_but_not_the_estop(chip):
    """At 100 kB/s the chip cannot parse everything and run its control period: the receive
    ring overflows and frames are lost. It never resets, and an ESTOP among the flood stops
    it: the receive interrupt sees every byte."""
    rng = random.Random(11)
    flood = rng.randbytes(48 * 1024) + encode_frame(Kind.ESTOP, 77, b"") + \
        rng.randbytes(16 * 1024)
    port = serial.Serial(str(chip.link), 1_000_000, timeout=0)
    decoder = Decoder()
    states = []
    try:
        deadline = time.monotonic() + 5
        while not (states and states[-1].state == ControllerState.IDLE) and \
                time.monotonic() < deadline:
            states += [decode(f) for f in decoder.feed(port.read(65536)) if f.kind == Kind.STATE]
            time.sleep(0.01)
        states.clear()
        port.write(flood)  # the pty takes it at once; the chip's UART at 10 us a byte
        deadline = time.monotonic() + 2.0
        while time.monotonic() < deadline:
            states += [decode(f) for f in decoder.feed(port.read(65536)) if f.kind == Kind.STATE]
            time.sleep(0.01)
    finally:
        port.close()
    times = [s.device_time_us for s in states]
    assert all(b > a for a, b in itertools.pairwise(times))  # no reset
    assert states[-1].state == ControllerState.ESTOP and states[-1].fault == FaultCode.NONE


def entry_points(elf, *names: str) -> list[tuple[int, int]]:
    """Each function's first instruction as the code range [its address, +1) in flash
    (avr-nm's addresses): the program counter reaches it only by a call."""
    out = subprocess.run(["avr-nm", "-C", "--defined-only", str(elf)],
                         capture_output=True, text=True, check=True).stdout
    table = {}
    for line in out.splitlines():
        address, _, name = line.split(maxsplit=2)
        table[name] = (int(address, 16), int(address, 16) + 1)
    return [table[name] for name in names]


def test_an_estop_wins_every_race_with_the_enable_path(elf):
    """The receive interrupt's e-stop halts the steppers and cuts the drives' power at once;
    the main loop's control period then releases a halt (after a reset), hands the step
    generator its goals and powers the drives. An e-stop is fired so that its receive
    interrupt comes at every cycle of that path, in a period of ENABLED and in the first
    period after a RESET: never is a driver powered again after its halt, nor a step made
    beyond the one in flight. (Before: a halt between stepper_enable's check of the halt
    and its pin writes, or between the loop's check of a pending e-stop and its release of
    the last one, was undone: the drives were powered until the loop's next pass.)"""
    tick, goal, enable, halt, received = entry_points(
        elf,
        "armtwin::Controller::tick(unsigned long, long const*, unsigned char, long*, "
        "unsigned long)",
        "board::stepper_segment(long const*)",
        "board::stepper_enable(bool, bool)", "board::stepper_halt()",
        "__vector_25")  # USART0_RX_vect
    numbers = itertools.count(1)
    never = 1e12  # run_to_code's bound, us: the code is always reached within a period

    def frame(message) -> bytes:
        kind, payload = encode(message)
        return encode_frame(kind, next(numbers) % 65536, payload)

    board = Chip(elf)
    board.set_inputs(0)
    board.set_sensors(0.0, 0.0)
    board.run_to(200_000)  # IDLE
    estop = frame(EStop())

    def send_after_a_tick(message) -> None:
        """`message` just after a control period began: the next period is the first to
        see it."""
        board.run_to_code(*tick, never)
        board.write(frame(message))

    def holding() -> None:
        """ENABLE, past the period that aligns the step generators: the arm held (each
        period then takes the same cycles, so an offset from the tick's entry is the same
        point of the path in every trial)."""
        send_after_a_tick(Enable(True))
        board.run_to(board.now_us + 50_000)  # the brakes' release: ENABLED
        board.run_to_code(*tick, never)
        board.run_to_code(*enable, never)

    def window() -> tuple[int, int]:
        """A dry run of the next period's path, with a trial's early bytes (their receive
        interrupts take their cycles): stepper_segment's entry and stepper_enable's end, cycles
        after the tick's entry."""
        t0 = board.run_to_code(*tick, never)
        board.write(estop[:-1])
        g = board.run_to_code(*goal, never)
        e = board.run_to_code(*enable, never)
        board.run_to(board.now_us + 100)
        board.write(b"\x01")  # the unfinished frame is garbage now, never an e-stop
        exits = [cycle for cycle, _, _ in board.power_log() if cycle > e]
        return g - t0, (exits[-1] if exits else e + 60) - t0  # (its ~40 cycles, 60)

    def trial(offset: int, interrupt_after: int) -> None:
        """An e-stop whose closing byte's receive interrupt comes `offset` cycles after the
        next tick's entry (it halts the steppers some 600 cycles on)."""
        t0 = board.run_to_code(*tick, never)
        board.write(estop[:-1])  # all but its closing delimiter, early
        at = t0 + offset - interrupt_after
        board.run_to_cycle(at)
        board.write(estop[-1:])
        halted = board.run_to_code(*halt, never)
        board.run_to_cycle(at + 20_000)
        again = [change for change in board.power_log() if change[0] > halted and change[2]]
        assert not again, (offset, halted - t0, again)
        assert not board.outputs()[0], offset
        stepped = board.probes().last_step_cycle - halted
        assert stepped < 1_100, (offset, stepped)  # but the step interrupt in flight

    try:
        # the closing delimiter's way to its receive interrupt (its 10 bits: 160 cycles)
        holding()
        t0 = board.run_to_code(*tick, never)
        board.write(estop[:-1])
        board.run_to_cycle(t0 + 3_000)
        board.write(estop[-1:])
        came = board.cycle
        interrupt_after = board.run_to_code(*received, never) - came
        assert 0 < interrupt_after < 400, interrupt_after
        send_after_a_tick(Reset())
        holding()
        start_a, end_a = window()  # a period of ENABLED: the goals, the power
        board.write(estop)
        board.run_to(board.now_us + 2_000)
        send_after_a_tick(Reset())
        start_b, end_b = window()  # the first period after a reset: the release too
        # from before the goal (the release, after a reset) to past the power's pin writes
        rounds = max(end_a - start_a, end_b - start_b) + 250
        assert 0 < rounds < 5_000, (start_a, end_a, start_b, end_b)
        for k in range(rounds):
            holding()
            trial(start_a - 150 + k, interrupt_after)
            send_after_a_tick(Reset())
            trial(start_b - 150 + k, interrupt_after)
            send_after_a_tick(Reset())
    finally:
        board.close()


def test_a_hung_main_loop_resets_the_chip_with_the_drives_off(elf):
    """The main loop hangs (its program counter sent to a jump to itself, the interrupts
    running on, as a bug would hang it) while ENABLED: the hardware watchdog (250 ms) resets
    the chip, setup() powers the drives down for BOOT, and the firmware reports again from
    BOOT, its clock started afresh (which the twin takes as a controller restart). (Before: no
    watchdog; the drives stayed powered, the comms watchdog, which runs in that loop, never
    fired, and nothing was sent again.)"""
    numbers = itertools.count(1)
    board = Chip(elf)
    try:
        board.set_inputs(0)
        board.set_sensors(0.0, 0.0)
        board.run_to(200_000)
        kind, payload = encode(Enable(True))
        board.write(encode_frame(kind, next(numbers), payload))
        board.run_to(260_000)  # the brakes' 50 ms release: ENABLED
        assert board.outputs()[:2] == (True, True)  # powered, the brakes released
        board.hang()
        hung = board.cycle
        board.read()
        board.run_to_cycle(hung + 500 * 16_000)  # 500 ms: past the reset and its BOOT
        offs = [cycle for cycle, _, powered in board.power_log() if cycle > hung and not powered]
        assert offs, "the drives stayed powered"
        off_ms = (min(offs) - hung) / 16_000
        assert 256.0 <= off_ms <= 266.0, off_ms  # its 256 ms (128 kHz), the boot to setup()
        states = [decode(f) for f in Decoder().feed(board.read())]
        states = [m for m in states if isinstance(m, State)]
        assert states and states[0].state == ControllerState.BOOT
        assert states[0].device_time_us < 40_000  # its own clock, started again
        assert states[-1].state == ControllerState.IDLE
        board.run_to_cycle(hung + 1_500 * 16_000)  # its first STATUS says why it reset
        (status, *_) = [m for m in map(decode, Decoder().feed(board.read()))
                        if isinstance(m, Status)]
        assert status.reset_cause == ResetCause.WATCHDOG
        # unpowered through BOOT and IDLE, the brakes engaged: no ENABLE since the reset
        ons = [cycle for cycle, _, powered in board.power_log() if cycle > min(offs) and powered]
        assert not ons and board.outputs()[:2] == (False, False), ons
    finally:
        board.close()


def test_the_drives_are_unpowered_until_enable_and_a_reset_moves_nothing(elf):
    """On the simulated chip: from power-up through BOOT and IDLE no enable pin goes low and
    D6 keeps the brakes engaged; ENABLE powers the drives at once and frees the brakes 50 ms
    on, when the firmware reports ENABLED; an ESTOP cuts both; a RESET and 300 ms of
    heartbeats after it make no step and power nothing. (Before: the drives were powered from
    100 ms after power-up with no ENABLE, and in IDLE after a RESET.)"""
    numbers = itertools.count(1)
    board = Chip(elf)

    def send(message) -> None:
        kind, payload = encode(message)
        board.write(encode_frame(kind, next(numbers), payload))

    def states() -> list[State]:
        return [m for m in map(decode, Decoder().feed(board.read())) if isinstance(m, State)]

    try:
        board.set_inputs(0)
        board.set_sensors(0.0, 0.0)
        board.run_to(300_000)
        assert states()[-1].state == ControllerState.IDLE
        assert not board.power_log() and board.outputs()[:2] == (False, False)
        send(Enable(True))
        board.run_to(340_000)  # 40 ms on: powered, still braked, not yet ENABLED
        assert board.outputs()[:2] == (True, False)
        assert states()[-1].state == ControllerState.IDLE
        board.run_to(360_000)
        assert board.outputs()[:2] == (True, True)
        assert states()[-1].state == ControllerState.ENABLED
        start = board.counts().copy()  # (the driver's counts start at 0 in the park pose)
        park = np.array([0.0, 1.2, -1.6, -1.1707963267948966])
        for k in range(20):  # j1 0.05 rad on, at 100 Hz
            target = park + np.array([0.0025 * (k + 1), 0.0, 0.0, 0.0])
            send(Setpoint(int(board.now_us), tuple(target), (0.0,) * 4))
            board.run_to(board.now_us + 10_000)
        assert np.any(board.counts() != start)  # it moved while ENABLED
        send(EStop())
        board.run_to(board.now_us + 1_000)
        assert board.outputs()[:2] == (False, False)
        stopped = board.counts().copy()
        send(Reset())
        board.run_to(board.now_us + 10_000)
        assert states()[-1].state == ControllerState.IDLE
        for _ in range(30):
            send(Heartbeat(int(board.now_us)))
            board.run_to(board.now_us + 10_000)
        assert np.all(board.counts() == stopped)
        assert board.outputs()[:2] == (False, False)
        assert states()[-1].state == ControllerState.IDLE
    finally:
        board.close()


def test_a_late_receive_interrupt_overruns_the_uart_and_the_firmware_reports_it(elf):
    """The simulated UART holds what the ATmega2560's does: a 2-byte FIFO and the shift
    register. With the receive interrupt held off (RXCIE0 cleared, as a long section with
    interrupts off would), 26 bytes of two heartbeats leave 3 in the UART and overrun 23;
    the firmware reads DOR0 with the next byte and its STATUS reports one overrun, its reset
    cause power-on; the line then works again. (Before: simavr's receive FIFO held 64 bytes,
    its overrun flag read 0, and the firmware read neither DOR0 nor FE0 nor said anything.)"""
    board = Chip(elf)

    def frame(message, seq: int) -> bytes:
        kind, payload = encode(message)
        return encode_frame(kind, seq, payload)

    def messages() -> list:
        return [m for m in map(decode, Decoder().feed(board.read()))]

    try:
        board.set_inputs(0)
        board.set_sensors(0.0, 0.0)
        board.run_to(1_100_000)
        statuses = [m for m in messages() if isinstance(m, Status)]
        assert statuses[0] == Status(ResetCause.POWER_ON, 0, 0, 0, 0, 0)
        ucsr0b = 0xC1
        board.poke(ucsr0b, board.peek(ucsr0b) & ~0x80)  # RXCIE0 off
        data = frame(Heartbeat(1), 1) + frame(Heartbeat(2), 2)
        board.write(data)
        board.run_to(board.now_us + 2_000)
        assert len(data) == 26 and board.overruns == 23
        board.poke(ucsr0b, board.peek(ucsr0b) | 0x80)
        board.run_to(board.now_us + 1_100_000)
        statuses = [m for m in messages() if isinstance(m, Status)]
        assert statuses[-1].rx_overruns == 1 and statuses[-1].reset_cause == ResetCause.POWER_ON
        board.write(frame(Heartbeat(3), 3))
        board.run_to(board.now_us + 10_000)
        acks = [m for m in messages() if isinstance(m, Ack)]
        assert [(a.seq, a.result) for a in acks] == [(3, AckResult.OK)]
    finally:
        board.close()
