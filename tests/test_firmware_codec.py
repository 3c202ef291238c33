"""The firmware's codec (firmware/core, plain C++ built here with the host's g++) against the
Python codec, through shared test vectors: every message the Python side encodes is decoded
and encoded again by the C++ side byte for byte; what Python refuses (non-finite floats,
wrong lengths, enums out of range, broken CRC) C++ refuses too; and in a stream of garbage
and frames both find exactly the same intact frames."""

from __future__ import annotations

import random
import re
import struct

import pytest

from twin.link.framing import Decoder, encode_frame
from twin.link.protocol import FORMATS, Kind, ProtocolError, decode, encode

from .firmware_host import host_program
from .test_framing import MESSAGES


@pytest.fixture(scope="module")
def vectors(tmp_path_factory):
    """The C++ vector runner, built from the firmware's sources."""
    return host_program(tmp_path_factory.mktemp("firmware"), "vectors")


def wire(kind: int, seq: int, payload: bytes) -> str:
    return encode_frame(kind, seq, payload).hex()


def test_every_python_message_is_decoded_and_encoded_again_byte_for_byte(vectors):
    frames = [wire(encode(m)[0], seq, encode(m)[1]) for seq, m in enumerate(MESSAGES, 1)]
    rng = random.Random(7)
    for _ in range(300):  # and random ones of every type
        kind = rng.choice(list(Kind))
        codes = "".join(c * int(n or 1) for n, c in re.findall(r"(\d*)([a-zA-Z])",
                                                                FORMATS[kind].format[1:]))
        values = [rng.uniform(-1e6, 1e6) if c == "f" else rng.randrange(2) for c in codes]
        if kind == Kind.ACK:
            values[0] = int(rng.choice(list(Kind)))
        frames.append(wire(kind, rng.randrange(0x10000), FORMATS[kind].pack(*values)))
    answers = vectors([f"frame {f}" for f in frames])
    assert answers == [f"ok {f}" for f in frames]


def test_what_python_refuses_the_firmware_refuses(vectors):
    state_kind, payload = encode(MESSAGES[9])  # a STATE
    values = list(FORMATS[state_kind].unpack(payload))
    cases = []
    for index in (5, 9, 10):  # velocity, vacuum, force: NaN and infinity
        for bad in (float("nan"), float("inf"), float("-inf")):
            forged = values.copy()
            forged[index] = bad
            cases.append((state_kind, FORMATS[state_kind].pack(*forged), "not_finite"))
    bad_state = values.copy()
    bad_state[12] = 9  # no controller state 9
    cases.append((state_kind, FORMATS[state_kind].pack(*bad_state), "enum_range"))
    for outputs in (0x20, 0x10):  # no such output; the belt flushing, not running
        bad_state = values.copy()
        bad_state[16] = outputs
        cases.append((state_kind, FORMATS[state_kind].pack(*bad_state), "enum_range"))
    cases.append((Kind.SETPOINT, b"abc", "length"))
    cases.append((0x55, b"", "unknown_kind"))
    cases.append((Kind.CONVEYOR, b"\x07", "enum_range"))
    cases.append((Kind.ACK, struct.pack("<BHB", 0x99, 1, 0), "enum_range"))
    for kind, forged, _ in cases:
        with pytest.raises(ProtocolError):
            decode(Decoder().feed(encode_frame(kind, 1, forged))[0])
    answers = vectors([f"frame {wire(kind, 1, forged)}" for kind, forged, _ in cases])
    assert answers == [f"refused {why}" for _, _, why in cases]
    broken = bytearray(encode_frame(Kind.HEARTBEAT, 3, struct.pack("<I", 5)))
    broken[3] ^= 0x40  # a flipped bit: the CRC fails
    assert vectors([f"frame {bytes(broken).hex()}"]) == ["refused framing"]


def test_both_find_the_same_frames_in_garbage(vectors):
    rng = random.Random(11)
    stream = bytearray()
    for _ in range(400):
        message = rng.choice(MESSAGES)
        kind, payload = encode(message)
        frame = bytearray(encode_frame(kind, rng.randrange(0x10000), payload))
        if rng.random() < 0.2:  # a corrupted byte inside
            frame[rng.randrange(1, len(frame) - 1)] ^= 1 << rng.randrange(8)
        stream += frame
        if rng.random() < 0.3:
            stream += bytes(rng.randrange(256) for _ in range(rng.randrange(1, 300)))
    python = Decoder().feed(bytes(stream))
    expected = [f"frame {encode_frame(f.kind, f.seq, f.payload).hex()}" for f in python]
    answers = vectors([f"stream {bytes(stream).hex()}"])
    assert answers[-1] == "end" and answers[:-1] == expected
    assert 250 < len(expected) < 400  # most frames intact, the corrupted ones dropped
