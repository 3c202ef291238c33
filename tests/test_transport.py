"""The host transport on pyserial's loop:// (an echo port): framing, latest state, acks,
round-trip statistics, and a port that is absent."""

from __future__ import annotations

import time

import pytest

from twin.errors import LinkDown, LinkTimeout
from twin.link.protocol import Ack, AckResult, ControllerState, FaultCode, Inputs, Kind, State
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
