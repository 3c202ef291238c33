"""The messages of the serial protocol and their payload codecs (spec: PROTOCOL.md).

Shared by the host link and the emulator, so both sides agree by construction. Payloads are
little-endian; angles are float32 rad, except joint positions in the controller's state,
which are the encoders' int32 counts (COUNTS_PER_RAD). A payload of the wrong size or with
an out-of-range enum or a float that is not finite (NaN, infinity: CRC-valid garbage from a
broken controller) decodes to a ProtocolError, never to a half-filled message.
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from enum import IntEnum, IntFlag

from ..errors import ArmtwinError
from .framing import Frame

N_JOINTS = 4
#: 200 full steps x 4 microsteps x a 20:1 gearbox per turn: 393 microrad per count. Four,
#: not sixteen: j4 at its drive clamp (3.3 rad/s) then needs 8,400 steps/s, 53 % of the
#: firmware's 16 kHz step interrupt (16 would need 33,600; firmware/README.md "Budget")
COUNTS_PER_RAD = 200 * 4 * 20 / (2.0 * math.pi)
#: the controller carries the last setpoint on with its velocity for this long (us), and
#: the host's plan clock runs on by real time for as long through a late cycle: a host or
#: controller held up for up to this long leaves both agreeing where the arm should be
SETPOINT_HORIZON_US = 50_000


class ProtocolError(ArmtwinError):
    """A frame whose payload does not decode to its message type."""


class Kind(IntEnum):
    """Message types: host to controller below 0x80, controller to host from 0x80."""

    SETPOINT = 0x01
    SUCTION = 0x02
    ENABLE = 0x03
    ESTOP = 0x04
    RESET = 0x05
    HEARTBEAT = 0x06
    CONFIGURE = 0x07
    CONVEYOR = 0x08
    HOME = 0x09
    STATE = 0x81
    ACK = 0x82
    PART = 0x83
    STATUS = 0x84


class ControllerState(IntEnum):
    BOOT = 0
    IDLE = 1
    ENABLED = 2
    FAULT = 3
    ESTOP = 4
    HOMING = 5  # the homing cycle on the limit switches (HOME), then ENABLED


class FaultCode(IntEnum):
    NONE = 0
    COMMS_TIMEOUT = 1  # no valid setpoint or heartbeat within the watchdog time
    LIMIT_SWITCH = 2  # a joint reached its end-of-travel switch
    BAD_SETPOINT = 3  # a setpoint outside the configured joint limits
    ESTOP_BUTTON = 4  # the cell's e-stop button is pressed
    HOMING_FAILED = 5  # a homing seek or locate travelled its distance without its switch


class AckResult(IntEnum):
    OK = 0
    REJECTED = 1  # valid, but not in this controller state (e.g. a setpoint while IDLE)
    INVALID = 2  # out-of-range values


class BeltMode(IntEnum):
    """The input conveyor: stopped, indexing the next piece to the pick station, or running
    the piece at the station on into the reject chute."""

    STOP = 0
    INDEX = 1
    FLUSH = 2


class PieceKind(IntEnum):
    """What the line's marking on a piece says (UNKNOWN: the mark could not be read)."""

    UNKNOWN = 0
    BLANK = 1
    SCRAP = 2


class Inputs(IntFlag):
    """Digital inputs in the state frame."""

    PART_PRESENT = 0x01
    ESTOP_BUTTON = 0x02
    LIMIT_J1 = 0x04
    LIMIT_J2 = 0x08
    LIMIT_J3 = 0x10
    LIMIT_J4 = 0x20


class Outputs(IntFlag):
    """The controller's outputs as it drives them, in the state frame (its output pins): the
    drivers enabled, the brakes released (their coils powered), the vacuum pump on (the
    valve closed; off, it vents), the input conveyor running, and running to flush (the
    piece at the station on into the reject chute; only with BELT)."""

    NONE = 0x00
    DRIVES = 0x01
    BRAKES_RELEASED = 0x02
    PUMP = 0x04
    BELT = 0x08
    BELT_FLUSH = 0x10

    @property
    def belt(self) -> BeltMode:
        """The conveyor's mode as it runs."""
        if not self & Outputs.BELT:
            return BeltMode.STOP
        return BeltMode.FLUSH if self & Outputs.BELT_FLUSH else BeltMode.INDEX


#: every output bit
ALL_OUTPUTS = int(Outputs.DRIVES | Outputs.BRAKES_RELEASED | Outputs.PUMP | Outputs.BELT
                  | Outputs.BELT_FLUSH)


def outputs_of(drives: bool, brakes_released: bool, pump: bool, belt: BeltMode) -> Outputs:
    """The outputs' bits for the output pins' levels."""
    bits = (Outputs.DRIVES if drives else 0) | (Outputs.BRAKES_RELEASED if brakes_released
                                                else 0) | (Outputs.PUMP if pump else 0)
    if belt != BeltMode.STOP:
        bits |= Outputs.BELT | (Outputs.BELT_FLUSH if belt == BeltMode.FLUSH else 0)
    return Outputs(bits)


def _floats(values: tuple[float, ...] | list[float], what: str) -> tuple[float, ...]:
    out = tuple(float(v) for v in values)
    if len(out) != N_JOINTS or not all(math.isfinite(v) for v in out):
        raise ProtocolError(f"{what} must be {N_JOINTS} finite numbers, got {values}")
    return out


@dataclass(frozen=True)
class Setpoint:
    """Per-joint position (rad) and velocity (rad/s) to track, stamped with host time (us)."""

    host_time_us: int
    position: tuple[float, ...]
    velocity: tuple[float, ...]


@dataclass(frozen=True)
class Suction:
    on: bool


@dataclass(frozen=True)
class Enable:
    """on: enable the drives (IDLE -> ENABLED); off: controlled stop and disable."""

    on: bool


@dataclass(frozen=True)
class EStop:
    """Stop category 0: drives off at once. Handled on decode, ahead of any queue."""


@dataclass(frozen=True)
class Reset:
    """Clear a FAULT or ESTOP (if its cause is gone): back to IDLE."""


@dataclass(frozen=True)
class Home:
    """Run the homing cycle (ENABLED -> HOMING -> ENABLED): every joint finds its limit
    switch, and the controller's counts are set from there."""


@dataclass(frozen=True)
class Conveyor:
    """Set the input conveyor's mode (the output conveyor always runs)."""

    mode: BeltMode


@dataclass(frozen=True)
class Part:
    """The pick station's vision report of the piece lying there, repeated while it lies
    there: the line's piece id and marking, its measured side (m), centre (x, y, m, base
    frame) and yaw (rad)."""

    part_id: int
    kind: PieceKind
    size: float
    x: float
    y: float
    yaw: float


@dataclass(frozen=True)
class Heartbeat:
    host_time_us: int


@dataclass(frozen=True)
class Configure:
    """PID gains per joint (kp 1/s, ki 1/s^2, kd dimensionless on the position error's
    rate), velocity (rad/s) and acceleration (rad/s^2) limits, joint position limits (rad),
    feedback rate (Hz) and watchdog timeout (ms)."""

    kp: tuple[float, ...]
    ki: tuple[float, ...]
    kd: tuple[float, ...]
    max_velocity: tuple[float, ...]
    max_acceleration: tuple[float, ...]
    lower: tuple[float, ...]
    upper: tuple[float, ...]
    feedback_hz: int
    watchdog_ms: int


@dataclass(frozen=True)
class State:
    """The controller's feedback: device time (us, wraps at 2^32), encoder counts, joint
    velocities (rad/s), vacuum (kPa gauge, negative is suction), contact force at the cup (N),
    digital inputs, controller state, fault code, seq of the last applied setpoint, and the
    joints whose position the controller knows from their switches (bit j: joint j+1 homed;
    the others' counts are from where the controller woke), and its outputs as it drives
    them."""

    device_time_us: int
    counts: tuple[int, ...]
    velocity: tuple[float, ...]
    vacuum_kpa: float
    force_n: float
    inputs: Inputs
    state: ControllerState
    fault: FaultCode
    last_setpoint: int
    homed: int = 0
    outputs: Outputs = Outputs.NONE

    @property
    def position(self) -> tuple[float, ...]:
        """Joint positions (rad) from the encoder counts."""
        return tuple(c / COUNTS_PER_RAD for c in self.counts)


@dataclass(frozen=True)
class Ack:
    """The controller's answer to a command frame (every kind but SETPOINT and HEARTBEAT,
    whose application shows in State.last_setpoint)."""

    kind: Kind
    seq: int
    result: AckResult


class ResetCause(IntFlag):
    """Why the controller last came out of reset (the ATmega2560's MCUSR bits)."""

    POWER_ON = 0x01
    EXTERNAL = 0x02
    BROWN_OUT = 0x04
    WATCHDOG = 0x08


@dataclass(frozen=True)
class Status:
    """The controller's own health, once a second: why it last reset, and what its receiver
    lost since then (counts wrap at 2^16): bytes overrun in the UART (DOR0: the receive
    interrupt came too late), bytes with a framing error (FE0: noise, a wrong baud rate, a
    break), bytes its receive ring had no room for, and frames its decoder refused (a bad CRC,
    malformed)."""

    reset_cause: ResetCause
    rx_overruns: int
    rx_framing_errors: int
    rx_dropped: int
    crc_errors: int
    malformed: int

    @property
    def lost(self) -> tuple[int, int]:
        """(the overruns, every loss counted: overruns, framing errors, drops, refusals)."""
        return self.rx_overruns, (self.rx_overruns + self.rx_framing_errors + self.rx_dropped
                                  + self.crc_errors + self.malformed)


Message = (Setpoint | Suction | Enable | EStop | Reset | Heartbeat | Configure | Conveyor
           | Home | State | Ack | Part | Status)

KIND_OF: dict[type, Kind] = {
    Setpoint: Kind.SETPOINT, Suction: Kind.SUCTION, Enable: Kind.ENABLE, EStop: Kind.ESTOP,
    Reset: Kind.RESET, Heartbeat: Kind.HEARTBEAT, Configure: Kind.CONFIGURE,
    Conveyor: Kind.CONVEYOR, Home: Kind.HOME, State: Kind.STATE, Ack: Kind.ACK, Part: Kind.PART,
    Status: Kind.STATUS,
}
CLASS_OF = {kind: cls for cls, kind in KIND_OF.items()}
FORMATS = {
    Kind.SETPOINT: struct.Struct("<I4f4f"), Kind.SUCTION: struct.Struct("<B"),
    Kind.ENABLE: struct.Struct("<B"), Kind.ESTOP: struct.Struct("<"),
    Kind.RESET: struct.Struct("<"), Kind.HOME: struct.Struct("<"),
    Kind.HEARTBEAT: struct.Struct("<I"),
    Kind.CONFIGURE: struct.Struct("<4f4f4f4f4f4f4fHH"),
    Kind.CONVEYOR: struct.Struct("<B"), Kind.STATE: struct.Struct("<I4i4fffBBBHBB"),
    Kind.ACK: struct.Struct("<BHB"), Kind.PART: struct.Struct("<IB4f"),
    Kind.STATUS: struct.Struct("<BHHHHH"),
}
"""the payload layout of each message type"""


def encode(message: Message) -> tuple[int, bytes]:
    """(message type, payload bytes) of a message."""
    kind = KIND_OF[type(message)]
    fmt = FORMATS[kind]
    match message:
        case Setpoint(t, p, v):
            return kind, fmt.pack(t, *_floats(p, "position"), *_floats(v, "velocity"))
        case Suction(on) | Enable(on):
            return kind, fmt.pack(int(bool(on)))
        case EStop() | Reset() | Home():
            return kind, b""
        case Heartbeat(t):
            return kind, fmt.pack(t)
        case Conveyor(mode):
            return kind, fmt.pack(int(mode))
        case Part(part_id, piece, size, x, y, yaw):
            measured = (size, x, y, yaw)
            if not all(math.isfinite(v) for v in measured):
                raise ProtocolError(f"part values must be finite, got {measured}")
            return kind, fmt.pack(part_id, int(piece), *measured)
        case Configure():
            groups = (message.kp, message.ki, message.kd, message.max_velocity,
                      message.max_acceleration, message.lower, message.upper)
            values = [v for g, name in zip(groups, ("kp", "ki", "kd", "max_velocity",
                      "max_acceleration", "lower", "upper"), strict=True)
                      for v in _floats(g, name)]
            return kind, fmt.pack(*values, message.feedback_hz, message.watchdog_ms)
        case State():
            _floats(message.velocity, "velocity")
            if not (math.isfinite(message.vacuum_kpa) and math.isfinite(message.force_n)):
                raise ProtocolError(f"vacuum and force must be finite, got "
                                    f"{message.vacuum_kpa}, {message.force_n}")
            return kind, fmt.pack(message.device_time_us, *message.counts, *message.velocity,
                                  message.vacuum_kpa, message.force_n, int(message.inputs),
                                  int(message.state), int(message.fault), message.last_setpoint,
                                  message.homed, int(message.outputs))
        case Ack(k, seq, result):
            return kind, fmt.pack(int(k), seq, int(result))
        case Status():
            return kind, fmt.pack(int(message.reset_cause), message.rx_overruns,
                                  message.rx_framing_errors, message.rx_dropped,
                                  message.crc_errors, message.malformed)
    raise ProtocolError(f"cannot encode {message!r}")  # pragma: no cover - exhaustive match


def decode(frame: Frame) -> Message:
    """The message in a frame; ProtocolError for an unknown type or a malformed payload."""
    try:
        kind = Kind(frame.kind)
    except ValueError:
        raise ProtocolError(f"unknown message type 0x{frame.kind:02x}") from None
    cls, fmt = CLASS_OF[kind], FORMATS[kind]
    if len(frame.payload) != fmt.size:
        raise ProtocolError(f"{cls.__name__} payload is {len(frame.payload)} bytes, "
                            f"expected {fmt.size}")
    v = fmt.unpack(frame.payload)
    bad = [i for i, x in enumerate(v) if isinstance(x, float) and not math.isfinite(x)]
    if bad:
        raise ProtocolError(f"{cls.__name__}: field {bad[0]} of the payload is {v[bad[0]]}: "
                            f"every float must be finite")
    try:
        if kind == Kind.SETPOINT:
            return Setpoint(v[0], v[1:5], v[5:9])
        if kind == Kind.SUCTION:
            return Suction(bool(v[0]))
        if kind == Kind.ENABLE:
            return Enable(bool(v[0]))
        if kind == Kind.ESTOP:
            return EStop()
        if kind == Kind.RESET:
            return Reset()
        if kind == Kind.HOME:
            return Home()
        if kind == Kind.HEARTBEAT:
            return Heartbeat(v[0])
        if kind == Kind.CONFIGURE:
            return Configure(v[0:4], v[4:8], v[8:12], v[12:16], v[16:20], v[20:24], v[24:28],
                             feedback_hz=v[28], watchdog_ms=v[29])
        if kind == Kind.CONVEYOR:
            return Conveyor(BeltMode(v[0]))
        if kind == Kind.PART:
            return Part(v[0], PieceKind(v[1]), *v[2:6])
        if kind == Kind.STATE:
            if v[15] >> N_JOINTS:
                raise ValueError(f"homed 0x{v[15]:02x} names joints the arm does not have")
            flush_only = v[16] & (Outputs.BELT | Outputs.BELT_FLUSH) == Outputs.BELT_FLUSH
            if v[16] & ~ALL_OUTPUTS or flush_only:
                raise ValueError(f"outputs 0x{v[16]:02x} are not outputs the controller has")
            return State(v[0], v[1:5], v[5:9], v[9], v[10], Inputs(v[11]),
                         ControllerState(v[12]), FaultCode(v[13]), v[14], v[15],
                         Outputs(v[16]))
        if kind == Kind.STATUS:
            return Status(ResetCause(v[0]), *v[1:])
        return Ack(Kind(v[0]), v[1], AckResult(v[2]))
    except ValueError as exc:
        raise ProtocolError(f"{cls.__name__}: {exc}") from None
