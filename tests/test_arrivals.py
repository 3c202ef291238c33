"""When the host's frames reached the controller (twin/emulator/arrivals.py), against times
worked out by hand: on time they arrive as read; after a hold-up, a stamped frame at the time
it was sent, the others spread over the hold-up by their size."""

from __future__ import annotations

from twin.emulator.arrivals import HOST_CLOCK_JUMP_US, Arrivals
from twin.link.protocol import Ack, AckResult, Heartbeat, Kind


def test_unstamped_frames_spread_over_the_time_since_the_last_read_by_their_size():
    arrivals = Arrivals()
    ack = Ack(Kind.ENABLE, 1, AckResult.OK)  # (any frame without a host stamp)
    # read at 10,000 us, the last read at 0: 1 + 3 bytes spread over the 10 ms
    assert arrivals.times([ack, ack], 0, 0, 10_000, [1, 3]) == [2_500, 10_000]
    # never before the last frame's arrival, never after now
    assert arrivals.times([ack, ack], 9_000, 0, 10_000) == [9_000, 10_000]
    assert arrivals.host_to_device_us() is None


def test_stamped_frames_arrive_when_they_were_sent_once_the_offset_is_learnt():
    arrivals = Arrivals()
    # the first stamp teaches the offset (arrival 5,000 us for a stamp of 1,000): read now,
    # not trusted, as the frame may have waited
    assert arrivals.times([Heartbeat(1_000)], 0, 0, 5_000) == [5_000]
    assert arrivals.host_to_device_us() == 4_000
    # (a first batch of two, read at 30,000 us: spread over the time since the last read,
    # not at its stamps plus the offset it taught, 20,000 and 30,000)
    assert Arrivals().times([Heartbeat(1_000), Heartbeat(11_000)], 0, 0, 30_000) == \
        [15_000, 30_000]
    # a less delayed frame lowers it
    assert arrivals.times([Heartbeat(11_000)], 5_000, 5_000, 14_500) == [14_500]
    assert arrivals.offset == 3_500
    # held up: three heartbeats sent 10 ms apart all read at 60,000 us arrive as they were
    # sent (stamp + 3,500), the newest, least delayed, no later than now
    held = [Heartbeat(21_000), Heartbeat(31_000), Heartbeat(41_000)]
    assert arrivals.times(held, 14_500, 14_500, 60_000) == [24_500, 34_500, 44_500]


def test_the_host_s_clock_is_unwrapped_past_32_bits_and_learnt_again_when_it_jumps():
    arrivals = Arrivals()
    top = (1 << 32) - 1_000
    arrivals.times([Heartbeat(top)], 0, 0, 2_000)
    offset, first = arrivals.offset, arrivals.host_us
    # 2,000 us later the stamp has wrapped to 1,000: the same offset holds
    assert arrivals.times([Heartbeat(1_000)], 2_000, 2_000, 4_000) == [4_000]
    assert arrivals.offset == offset and arrivals.host_us == first + 2_000
    # a host whose clock jumped by more than HOST_CLOCK_JUMP_US (a restarted twin): learnt
    # again, this batch read now
    jump = 1_000 + HOST_CLOCK_JUMP_US + 100_000
    assert arrivals.times([Heartbeat(jump)], 4_000, 4_000, 6_000) == [6_000]
    assert arrivals.offset == 6_000 - (first + 2_000 + HOST_CLOCK_JUMP_US + 100_000)
