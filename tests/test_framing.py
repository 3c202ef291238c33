"""Frames and messages: CRC and COBS against known values, every message round trip, and
garbage and corruption fuzzed: never an exception, never a corrupt frame accepted."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from twin.link.framing import Decoder, Frame, cobs_decode, cobs_encode, crc16, encode_frame
from twin.link.protocol import (
    FORMATS,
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
    Inputs,
    Kind,
    Outputs,
    Part,
    PieceKind,
    ProtocolError,
    Reset,
    ResetCause,
    Setpoint,
    State,
    Status,
    Suction,
    decode,
    encode,
)

MESSAGES = [
    Setpoint(123456, (0.5, -1.0, 2.0, 0.25), (0.1, 0.0, -0.5, 1.5)),
    Suction(True), Suction(False), Enable(True), Enable(False), EStop(), Reset(),
    Heartbeat(4_000_000_000),
    Configure((25.0,) * 4, (0.0,) * 4, (0.5,) * 4, (2.0, 1.5, 2.0, 3.0), (5.0, 4.0, 5.0, 8.0),
              (-2.5,) * 4, (2.5,) * 4, 250, 200),
    State(99, (10, -20, 30000, -40000), (0.5, -0.25, 0.0, 1.0), -62.5, 3.25,
          Inputs.PART_PRESENT | Inputs.LIMIT_J3, ControllerState.ENABLED, FaultCode.NONE, 65535,
          0b0101, Outputs.DRIVES | Outputs.BRAKES_RELEASED | Outputs.BELT | Outputs.BELT_FLUSH),
    Ack(Kind.SETPOINT, 17, AckResult.REJECTED),
    Conveyor(BeltMode.FLUSH),
    Part(4_000_000_001, PieceKind.UNKNOWN, 0.125, 0.01, 0.9, -0.5),
    Status(ResetCause.WATCHDOG | ResetCause.POWER_ON, 65535, 2, 300, 40_000, 7),
]


def test_crc16_is_ccitt_false():
    assert crc16(b"123456789") == 0x29B1
    assert crc16(b"") == 0xFFFF


def test_cobs_known_vectors():
    # from the COBS paper / Wikipedia's examples
    assert cobs_encode(b"\x00") == b"\x01\x01"
    assert cobs_encode(b"\x11\x22\x00\x33") == b"\x03\x11\x22\x02\x33"
    assert cobs_encode(bytes(range(1, 255))) == b"\xff" + bytes(range(1, 255)) + b"\x01"
    # (a run of 254 then a zero: its own block, then an empty one before the zero's)
    assert cobs_encode(b"\x01" * 254 + b"\x00") == b"\xff" + b"\x01" * 254 + b"\x01\x01"
    assert cobs_encode(b"\x01" * 255) == b"\xff" + b"\x01" * 254 + b"\x02\x01"
    assert cobs_encode(b"\x00\x00") == b"\x01\x01\x01"
    assert cobs_decode(b"\x03\x11\x22\x02\x33") == b"\x11\x22\x00\x33"
    assert cobs_decode(b"\x05\x11") is None  # the block runs past the end


@given(st.binary(max_size=700))
def test_cobs_round_trip_has_no_zero(data):
    encoded = cobs_encode(data)
    assert 0 not in encoded
    assert cobs_decode(encoded) == data
    assert len(encoded) <= len(data) + 1 + len(data) // 254


@pytest.mark.parametrize("message", MESSAGES, ids=lambda m: type(m).__name__)
def test_every_message_round_trips(message):
    kind, payload = encode(message)
    frames = Decoder().feed(encode_frame(kind, 4242, payload))
    assert len(frames) == 1 and frames[0].seq == 4242
    decoded = decode(frames[0])
    if isinstance(message, Setpoint | State | Configure | Part):  # float32 on the wire
        assert type(decoded) is type(message)
        assert encode(decoded) == (kind, payload)
    else:
        assert decoded == message


def test_bad_payloads_are_protocol_errors():
    with pytest.raises(ProtocolError, match="payload is 3 bytes"):
        decode(Frame(Kind.SETPOINT, 1, b"abc"))
    with pytest.raises(ProtocolError, match="unknown message type"):
        decode(Frame(0x55, 1, b""))
    state_kind, payload = encode(MESSAGES[9])
    bad_state = bytearray(payload)
    bad_state[-5] = 9  # controller state 9 does not exist
    with pytest.raises(ProtocolError):
        decode(Frame(state_kind, 1, bytes(bad_state)))
    with pytest.raises(ProtocolError):
        encode(Setpoint(0, (0.0, float("nan"), 0.0, 0.0), (0.0,) * 4))
    with pytest.raises(ProtocolError, match="finite"):
        encode(Part(1, PieceKind.BLANK, 0.1, float("inf"), 0.0, 0.0))
    with pytest.raises(ProtocolError):
        decode(Frame(Kind.CONVEYOR, 1, b"\x07"))  # belt mode 7 does not exist
    for outputs in (0x20, 0x80, int(Outputs.BELT_FLUSH)):  # no such output; flush, no belt
        with pytest.raises(ProtocolError, match="outputs"):
            decode(Frame(state_kind, 1, payload[:-1] + bytes([outputs])))
    assert decode(Frame(state_kind, 1, payload[:-1] + b"\x1f")).outputs.belt == BeltMode.FLUSH
    assert decode(Frame(state_kind, 1, payload[:-1] + b"\x08")).outputs.belt == BeltMode.INDEX


FLOAT_MESSAGES = [m for m in MESSAGES if isinstance(m, Setpoint | Configure | State | Part)]


@pytest.mark.parametrize("message", FLOAT_MESSAGES, ids=lambda m: type(m).__name__)
@pytest.mark.parametrize("bad", [float("nan"), float("inf"), float("-inf")])
def test_a_crc_valid_frame_with_a_non_finite_float_never_decodes(message, bad):
    kind, payload = encode(message)
    fmt = FORMATS[kind]
    values = fmt.unpack(payload)
    floats = [i for i, v in enumerate(values) if isinstance(v, float)]
    assert floats  # every such message carries floats
    decoder = Decoder()
    for i in floats:  # each float field in turn, the frame otherwise intact
        forged = list(values)
        forged[i] = bad
        (frame,) = decoder.feed(encode_frame(kind, 7, fmt.pack(*forged)))
        with pytest.raises(ProtocolError, match=f"field {i} .* must be finite"):
            decode(frame)
    assert decoder.stats.crc_errors == 0  # the frames were intact: only the codec refuses
    with pytest.raises(ProtocolError, match="finite"):
        encode(State(1, (0,) * 4, (0.0, bad, 0.0, 0.0), -1.0, 0.0, Inputs(0),
                     ControllerState.IDLE, FaultCode.NONE, 0))
    with pytest.raises(ProtocolError, match="finite"):
        encode(State(1, (0,) * 4, (0.0,) * 4, bad, 0.0, Inputs(0), ControllerState.IDLE,
                     FaultCode.NONE, 0))


frames_strategy = st.lists(st.tuples(st.integers(0, 255), st.integers(0, 0xFFFF),
                                     st.binary(max_size=80)), min_size=1, max_size=12)


@settings(max_examples=300, deadline=None)
@given(frames_strategy, st.lists(st.binary(max_size=40), min_size=12, max_size=12),
       st.integers(1, 64))
def test_garbage_between_frames_is_skipped(frames, garbage, chunk):
    stream = b"".join(g + encode_frame(*f) for g, f in zip(garbage, frames, strict=False))
    decoder = Decoder()
    got = []
    for i in range(0, len(stream), chunk):  # arbitrary read sizes
        got += decoder.feed(stream[i : i + chunk])
    assert [(f.kind, f.seq, f.payload) for f in got] == frames


@settings(max_examples=300, deadline=None)
@given(frames_strategy, st.data())
def test_corrupt_frames_are_never_accepted(frames, data):
    encoded = [bytearray(encode_frame(*f)) for f in frames]
    broken = set()
    for i, frame in enumerate(encoded):
        if data.draw(st.booleans()):
            position = data.draw(st.integers(1, len(frame) - 2))
            frame[position] ^= data.draw(st.integers(1, 255))
            broken.add(i)
    decoder = Decoder()
    got = [(f.kind, f.seq, f.payload) for f in decoder.feed(b"".join(encoded))]
    assert got == [f for i, f in enumerate(frames) if i not in broken]
    s = decoder.stats
    assert s.frames == len(got)
    assert s.crc_errors + s.malformed >= len(broken) > 0 or not broken


def test_long_random_run_recovers_every_intact_frame():
    rng = random.Random(7)
    decoder = Decoder()
    sent = intact = 0
    received = 0
    for _ in range(20_000):
        frame = bytearray(encode_frame(rng.randrange(256), rng.randrange(65536),
                                       rng.randbytes(rng.randrange(60))))
        sent += 1
        if rng.random() < 0.05:
            frame[rng.randrange(1, len(frame) - 1)] ^= 1 << rng.randrange(8)
        else:
            intact += 1
        noise = rng.randbytes(rng.randrange(8)) if rng.random() < 0.05 else b""
        received += len(decoder.feed(noise + bytes(frame)))
    assert received == intact
    s = decoder.stats
    assert s.frames == intact and s.crc_errors + s.malformed >= sent - intact
    assert s.resyncs >= sent - intact


def test_oversized_runs_without_delimiter_are_dropped():
    decoder = Decoder()
    assert decoder.feed(b"\x01" * 5000) == []
    assert decoder.stats.resyncs == 1
    good = encode_frame(1, 2, b"ok")
    assert decoder.feed(b"\x01" * 10 + good)[0].payload == b"ok"
