"""The host transport on pyserial's loop:// (an echo port) and on a real pty: framing,
latest state, acks, round-trip statistics, a port that is absent, and STATE frames out of
order, replayed, with a forged seq or from a controller that restarted."""

from __future__ import annotations

import os
import time
import tty
from dataclasses import replace

import pytest

from twin.errors import LinkDown, LinkTimeout
from twin.link.framing import encode_frame
from twin.link.protocol import (
    Ack,
    AckResult,
    ControllerState,
    FaultCode,
    Inputs,
    Kind,
    ResetCause,
    State,
    Status,
    encode,
)
from twin.link.transport import SerialLink


def state(t: int) -> State:
    return State(t, (1, 2, 3, 4), (0.0,) * 4, -1.0, 0.0, Inputs(0), ControllerState.IDLE,
                 FaultCode.NONE, 0)


def test_loop_echo_delivers_states_and_acks():
    with SerialLink("loop://") as link:
        link.wait_connected(1.0)
        for t in range(5):
            link.send(state(t))
        got = link.wait_state(lambda s: s.device_time_us == 4, 1.0)
        assert got.counts == (1, 2, 3, 4)
        message, received = link.latest()
        assert message.device_time_us == 4 and received <= time.monotonic()
        # frame 6 is an ack of frame 6: the echo acknowledges itself, which times a round trip
        seq = link.send(Ack(Kind.ENABLE, 6, AckResult.OK))
        assert seq == 6
        assert link.wait_ack(6, 1.0) == Ack(Kind.ENABLE, 6, AckResult.OK)
        stats = link.stats()
        assert stats.rtt_ms_p50 is not None and 0 < stats.rtt_ms_p50 < 1000
        assert stats.frames_tx == 6 and stats.frames_rx == 6
        assert stats.crc_errors == 0 and stats.dropped == 0 and stats.connected


def test_wait_ack_times_out():
    with SerialLink("loop://") as link:
        link.wait_connected(1.0)
        with pytest.raises(LinkTimeout, match="frame 99"):
            link.wait_ack(99, 0.05)


def test_absent_port_is_link_down_and_keeps_retrying(tmp_path):
    link = SerialLink(str(tmp_path / "ttyNONE"), backoff=0.01, max_backoff=0.02)
    link.start()
    try:
        with pytest.raises(LinkDown, match="not connected"):
            link.wait_connected(0.1)
        with pytest.raises(LinkDown) as info:
            link.send(state(0))
        assert "open failed" in info.value.reason
        assert not link.stats().connected
    finally:
        link.close()


@pytest.fixture
def wire():
    """A real pty: the link opens its slave, the test writes raw frames on the master."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    link = SerialLink(os.ttyname(slave))
    link.start()
    link.wait_connected(2.0)

    def write(seq: int, message: State) -> None:
        os.write(master, encode_frame(Kind.STATE, seq, encode(message)[1]))

    yield link, write
    link.close()
    os.close(master)
    os.close(slave)


def settle(link: SerialLink, frames: int) -> None:
    deadline = time.monotonic() + 2.0
    while link.stats().frames_rx < frames and time.monotonic() < deadline:
        time.sleep(0.005)
    assert link.stats().frames_rx == frames


def test_a_replayed_or_duplicate_state_is_counted_never_taken(wire):
    link, write = wire
    for seq in (1, 2, 3):
        write(seq, state(10_000 * seq))
    settle(link, 3)
    write(2, state(20_000))  # an old frame replayed
    write(3, state(30_000))  # a duplicate
    write(9, state(25_000))  # a newer seq with an older device time
    settle(link, 6)
    stats = link.stats()
    assert link.latest()[0].device_time_us == 30_000  # the estimate never goes back
    assert stats.replayed == 3 and stats.dropped == 0 and stats.controller_restarts == 0
    write(5, state(50_000))  # seq 4 was lost on the way: one frame dropped
    settle(link, 7)
    assert link.latest()[0].device_time_us == 50_000 and link.stats().dropped == 1


def test_a_seq_jump_beyond_what_the_clock_allows_is_not_counted_as_losses(wire):
    link, write = wire
    write(1, state(10_000))
    write(30_001, state(20_000))  # 10 ms later: at most 21 frames at 2 kHz, not 29,999
    write(2, state(30_000))  # the real sequence goes on
    write(3, state(40_000))
    settle(link, 4)
    stats = link.stats()
    assert stats.dropped == 0 and stats.replayed == 2
    assert link.latest()[0].device_time_us == 40_000  # the real frames are still taken


def test_a_controller_that_boots_again_is_a_restart(wire):
    link, write = wire
    running = replace(state(5_000_000), state=ControllerState.ENABLED)
    write(700, running)
    write(701, replace(running, device_time_us=5_010_000))
    settle(link, 2)
    write(1, replace(state(2_000), state=ControllerState.BOOT))  # clock and seq start again
    settle(link, 3)
    assert link.stats().controller_restarts == 1 and link.stats().replayed == 0
    assert link.latest()[0].state == ControllerState.BOOT  # taken: the twin must see it
    write(2, replace(state(12_000), state=ControllerState.IDLE))
    settle(link, 4)
    assert link.stats().controller_restarts == 1 and link.latest()[0].device_time_us == 12_000


def test_a_clock_that_stays_behind_is_taken_as_a_restart_after_half_a_second(wire):
    link, write = wire
    write(500, replace(state(900_000_000), state=ControllerState.ENABLED))
    settle(link, 1)
    start = time.monotonic()
    seq = 1
    while link.stats().controller_restarts == 0 and time.monotonic() - start < 2.0:
        write(seq, state(seq * 10_000))  # a controller that restarted unseen, past BOOT
        seq += 1
        time.sleep(0.01)
    waited = time.monotonic() - start
    assert link.stats().controller_restarts == 1 and 0.5 <= waited < 1.0
    assert link.latest()[0].device_time_us < 900_000_000  # its frames are taken from then on


def test_a_looped_replay_of_old_frames_is_never_taken_as_a_restart(wire):
    """A man in the middle swallows the controller's frames and plays a recorded second of
    them in a loop: every one is refused as a replay, for longer than REFUSED_REBASE_S, and
    none is taken as a restart (which would take the estimate back to the recording)."""
    link, write = wire
    recording = [(seq, replace(state(4_000_000 + 10_000 * seq), state=ControllerState.ENABLED))
                 for seq in range(1, 101)]
    for seq, message in recording:
        write(seq, message)
    settle(link, 100)
    start = time.monotonic()
    sent = 100
    while time.monotonic() - start < 1.5:  # three REFUSED_REBASE_S, the loop wrapping
        for seq, message in recording[::10]:
            write(seq, message)
            sent += 1
            time.sleep(0.01)
    settle(link, sent)
    stats = link.stats()
    assert stats.controller_restarts == 0 and stats.replayed == sent - 100
    assert link.latest()[0].device_time_us == 4_000_000 + 10_000 * 100
    write(101, replace(state(5_020_000), state=ControllerState.ENABLED))  # the real one again
    settle(link, sent + 1)
    assert link.latest()[0].device_time_us == 5_020_000 and link.stats().dropped == 0


def test_a_frame_from_the_future_is_rebased_after_half_a_second(wire):
    """One CRC-valid frame whose clock is far ahead is taken; the real frames, now refused,
    lie between it and the frame before it, so after REFUSED_REBASE_S they are taken again
    (as a restart: the twin cannot trust the position it had)."""
    link, write = wire
    write(1, state(1_000_000))
    write(2, state(1_010_000))
    write(3, state(1_500_000_000))  # 25 minutes ahead
    settle(link, 3)
    start, seq = time.monotonic(), 3
    while link.stats().controller_restarts == 0 and time.monotonic() - start < 2.0:
        write(seq, state(1_010_000 + 10_000 * (seq - 2)))
        seq += 1
        time.sleep(0.01)
    assert link.stats().controller_restarts == 1 and 0.5 <= time.monotonic() - start < 1.0
    assert link.latest()[0].device_time_us < 1_500_000_000


def test_the_controllers_status_is_summed_across_its_restarts():
    """STATUS frames (once a second from the controller): what its receiver lost is summed
    into the link's counters, a count that went back (the controller restarted) taken from
    zero, and the last reset's cause kept."""
    master, slave = os.openpty()
    tty.setraw(master)
    tty.setraw(slave)
    link = SerialLink(os.ttyname(slave))
    link.start()
    try:
        link.wait_connected(2.0)
        assert link.stats().controller_reset_cause is None
        sent = [Status(ResetCause.POWER_ON, 2, 1, 0, 3, 0),
                Status(ResetCause.POWER_ON, 5, 1, 0, 3, 0),
                Status(ResetCause.WATCHDOG, 1, 0, 0, 0, 0)]  # restarted: from zero again
        for seq, status in enumerate(sent, start=1):
            os.write(master, encode_frame(Kind.STATUS, seq, encode(status)[1]))
        settle(link, 3)
        stats = link.stats()
        assert (stats.controller_rx_overruns, stats.controller_rx_errors) == (6, 10)
        assert stats.controller_reset_cause == ResetCause.WATCHDOG
        assert stats.protocol_errors == 0
    finally:
        link.close()
        os.close(master)
        os.close(slave)
