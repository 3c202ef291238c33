"""The controller's firmware, as the Arduino runs it: state machine, watchdog, and per joint a
PID position loop driving a stepper (velocity and acceleration limits, microstep counts).

Pure and clock-free: `tick(now_us, encoder_counts, inputs)` is called at the control rate and
returns the step counts the drivers should be at; the emulator's server feeds it frames and
the plant. Time is the device's own microsecond clock.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..link.protocol import (
    COUNTS_PER_RAD,
    KIND_OF,
    N_JOINTS,
    SETPOINT_HORIZON_US,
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
    Home,
    Inputs,
    Message,
    Reset,
    Setpoint,
    Suction,
)
from .controller_settings import Scalars, Settings
from .homing import HOME_ORDER, LIMIT_BITS, HomingCycle

#: time from power-up to IDLE, us
BOOT_US = 100_000
#: the holding brakes' release and engage times, us: ENABLE powers the drives and releases the
#: brakes, ENABLED this long after; stopped outside ENABLED, the brakes engage and the drives
#: lose power this long after (firmware/core/controller.h kBrakeReleaseUs, kBrakeEngageUs)
BRAKE_RELEASE_US = 50_000
BRAKE_ENGAGE_US = 50_000
#: the brakes engage this long after the last commanded step, once the motors have settled
#: on their steps (kSettleUs)
SETTLE_US = 250_000
#: position errors below one encoder count are not corrected (rad): no hunting around the
#: last count, and a hold within 0.39 mrad a joint (under 1 mm at the tool)
DEADBAND = 1.0 / COUNTS_PER_RAD
ESTOP_BIT = int(Inputs.ESTOP_BUTTON)
LIMIT_MASK = sum(LIMIT_BITS)


class Controller(HomingCycle):
    """The firmware's state: BOOT -> IDLE -> ENABLED, FAULT and ESTOP latched until RESET."""

    def __init__(self, now_us: int, settings: Settings | None = None) -> None:
        self.settings = settings or Settings()
        self.state = ControllerState.BOOT
        self.fault = FaultCode.NONE
        self.suction = False
        self.belt = BeltMode.STOP
        self.drives = False  # the drivers enabled: off from power-up until ENABLE
        self.brake = True  # the holding brakes engaged (their coils off)
        self._releasing = False  # ENABLE taken: the drives on, the brakes releasing
        self._released_us = 0  # when the brakes were told to release
        self._engaged_us = now_us  # when they were told to engage
        self._moved_us = now_us  # the last period with a step rate
        self.boot_us = now_us
        self.last_heard_us = now_us
        self.last_setpoint = 0
        self._target: list[float] | None = None  # setpoint position, rad
        self._feedforward = [0.0] * N_JOINTS  # setpoint velocity, rad/s
        self._target_us = 0  # when the setpoint arrived
        self._rate = [0.0] * N_JOINTS  # commanded joint velocity, rad/s
        self._integral = [0.0] * N_JOINTS
        self._last_error = [0.0] * N_JOINTS
        self._steps: list[float] | None = None  # step generator position, counts (float)
        #: where the drivers' steps put them (the encoders' counts, float): a step generator
        #: set to the encoders (homing, a reset, ENABLE, a limit switch) sends no step
        self._driven: list[float] | None = None
        self._last_tick_us: int | None = None
        self._switches = 0  # the limit switches open at the last tick (Inputs' bits)
        #: bit j: joint j's position known from its switch (firmware's `homed`)
        self.homed = 0
        #: the encoders' counts + origin = the joints' counts (set by homing; the encoders
        #: are absolute, so homing finds it within a count of 0)
        self.origin = [0.0] * N_JOINTS
        self._home_index = 0  # HOME_ORDER's joint being homed
        self._phase = "seek"  # seek, clear, back, locate, pulloff
        self._home_from = 0.0  # counts: where the phase began ...
        self._home_goal = 0.0  # ... and where it ends
        self._scalars_of = self.settings  # what _scalars_cache was made of
        self._scalars_cache = Scalars.of(self.settings)

    # -- frames from the host -------------------------------------------------------------

    def handle(self, message: Message, seq: int, now_us: int) -> Ack:
        """Apply one host frame; every frame is acknowledged."""
        return Ack(KIND_OF[type(message)], seq, self._apply(message, seq, now_us))

    def _apply(self, message: Message, seq: int, now_us: int) -> AckResult:
        if isinstance(message, EStop):
            self.estop(FaultCode.NONE)
            return AckResult.OK
        if isinstance(message, Heartbeat):
            self.last_heard_us = now_us
            return AckResult.OK
        if isinstance(message, Home):  # from ENABLED: the cycle, then ENABLED again
            if self.state != ControllerState.ENABLED:
                return AckResult.REJECTED
            self.state, self.homed, self._target = ControllerState.HOMING, 0, None
            self._home_index, self._phase = 0, "seek"
            assert self._steps is not None
            self._home_from = float(self._steps[HOME_ORDER[0]])
            self.last_heard_us = now_us
            return AckResult.OK
        if isinstance(message, Setpoint):
            if self.state != ControllerState.ENABLED:
                return AckResult.REJECTED
            target = np.array(message.position)
            if np.any(target < self.settings.lower) or np.any(target > self.settings.upper) \
                    or np.any(np.abs(message.velocity) > self.settings.max_velocity):
                self._fail(FaultCode.BAD_SETPOINT)  # beyond a limit, or faster than the drive
                return AckResult.INVALID
            self._target = [float(p) for p in message.position]
            self._feedforward = [float(v) for v in message.velocity]
            self._target_us = now_us
            self.last_setpoint = seq
            self.last_heard_us = now_us
            return AckResult.OK
        if isinstance(message, Enable):
            if not message.on:
                if self.state == ControllerState.HOMING:
                    self.homed = 0  # the cycle ends early: nothing homed
                if self.state in (ControllerState.ENABLED, ControllerState.HOMING):
                    self.state = ControllerState.IDLE
                self._releasing = False
                return AckResult.OK
            if self.state != ControllerState.IDLE:
                return AckResult.REJECTED
            if not self.brake:  # still decelerating from a disable: as enabled
                self._enabled(now_us)
            elif not self._releasing:  # powered now, ENABLED once the brakes are free
                self._releasing, self.drives, self._released_us = True, True, now_us
            return AckResult.OK
        if isinstance(message, Conveyor):
            self.belt = message.mode
            return AckResult.OK
        if isinstance(message, Suction):
            if self.state in (ControllerState.ESTOP, ControllerState.BOOT) and message.on:
                return AckResult.REJECTED
            self.suction = message.on
            return AckResult.OK
        if isinstance(message, Reset):
            if self.state not in (ControllerState.FAULT, ControllerState.ESTOP):
                return AckResult.OK
            if self.fault == FaultCode.ESTOP_BUTTON and self._button:
                return AckResult.REJECTED
            self.state, self.fault = ControllerState.IDLE, FaultCode.NONE
            self._steps = None  # from where the joints are, as the firmware (never a step)
            return AckResult.OK
        if isinstance(message, Configure):
            values = [np.array(g, dtype=float) for g in (
                message.kp, message.ki, message.kd, message.max_velocity,
                message.max_acceleration, message.lower, message.upper)]
            if (np.any(values[3] <= 0) or np.any(values[4] <= 0) or np.any(values[0] < 0)
                    or np.any(values[5] >= values[6]) or not 1 <= message.feedback_hz <= 2000
                    or not 10 <= message.watchdog_ms <= 10_000):
                return AckResult.INVALID
            kp, ki, kd, max_velocity, max_acceleration, lower, upper = values
            self.settings = Settings(kp, ki, kd, max_velocity, max_acceleration, lower, upper,
                                     feedback_hz=message.feedback_hz,
                                     watchdog_ms=message.watchdog_ms)
            return AckResult.OK
        return AckResult.INVALID  # pragma: no cover - every host message is handled above

    _button = False

    def estop(self, fault: FaultCode) -> None:
        """Stop category 0: the drives lose power at once and the brakes engage, the belt stops
        and stays stopped after the reset until asked again; latched as ESTOP. A joint
        stopped dead from speed may lose steps: no longer homed."""
        if any(rate != 0.0 for rate in self._rate) or self.state == ControllerState.HOMING:
            self.homed = 0
        self.state = ControllerState.ESTOP
        self.fault = fault  # the vacuum valve is not a drive: a held part stays held
        self._rate = [0.0] * N_JOINTS
        self._target = None
        self._releasing, self.drives, self.brake = False, False, True
        self.belt = BeltMode.STOP  # (a reset restarts nothing: IEC 60204-1 9.2.5.4.2)

    def _fail(self, fault: FaultCode) -> None:
        """A controlled stop (category 1): decelerate at the limits, then the brakes and the
        drives off (`_power`); latched. The belt stops with the arm (the watchdog's too:
        nobody watches the cell) and stays stopped after the reset."""
        if self.state == ControllerState.HOMING:
            self.homed = 0
        if self.state != ControllerState.ESTOP:
            self.state, self.fault = ControllerState.FAULT, fault
        self._target = None
        self._releasing = False
        self.belt = BeltMode.STOP

    def _enabled(self, now_us: int) -> None:
        """The brakes free: ENABLED, holding where the joints are until a setpoint."""
        self.state = ControllerState.ENABLED
        self._releasing, self.brake = False, False
        self._target = None
        self._steps = None  # re-align the step generators with the encoders
        self._integral = [0.0] * N_JOINTS
        self.last_heard_us = now_us

    def _power(self, now_us: int) -> None:
        """The drives and brakes outside ENABLED: a joint still decelerating keeps both;
        once every joint has stopped the brakes engage, and BRAKE_ENGAGE_US later the drives lose
        power (as the firmware's Controller::power), SETTLE_US after the last step rate."""
        if any(rate != 0.0 for rate in self._rate):
            self._moved_us = now_us
        if self.state in (ControllerState.ENABLED, ControllerState.HOMING) or self._releasing:
            return
        if self.state in (ControllerState.BOOT, ControllerState.ESTOP):
            self.drives, self.brake = False, True
            return
        if now_us - self._moved_us < SETTLE_US:
            return
        if not self.brake:
            self.brake, self._engaged_us = True, now_us
        if self.drives and now_us - self._engaged_us >= BRAKE_ENGAGE_US:
            self.drives = False

    def _hard_limit(self, counts: list[float]) -> None:
        """A limit switch tripped: the step generators stop where the joints are (stop
        category 0 for the steps, the drives still holding); latched as LIMIT_SWITCH."""
        self._fail(FaultCode.LIMIT_SWITCH)
        self.homed = 0  # GRBL's alarm: the steps stopped dead
        self._rate = [0.0] * N_JOINTS
        self._steps = [float(c) for c in counts]

    # -- the control tick -------------------------------------------------------------------

    def tick(self, now_us: int, counts: Sequence[float], inputs: Inputs | int) -> list[float]:
        """One control period from the encoders' `counts`: returns the drivers' positions,
        the steps sent to them from their encoders' counts at power-up (4 whole numbers, as
        floats). Joint by joint in plain floats: the same IEEE operations in the same order
        as array arithmetic would do, a tenth of its cost on four joints (the emulator ticks
        1,000 times a second)."""
        counts = [c + o for c, o in zip(counts, self.origin, strict=True)]  # the joints'
        position = [c / COUNTS_PER_RAD for c in counts]
        if self._releasing and now_us - self._released_us >= BRAKE_RELEASE_US:
            self._enabled(now_us)
        if self._steps is None:
            self._steps = [float(c) for c in counts]
        if self._driven is None:
            self._driven = [st - o for st, o in zip(self._steps, self.origin, strict=True)]
        dt = 0.0 if self._last_tick_us is None else (now_us - self._last_tick_us) * 1e-6
        self._last_tick_us = now_us
        raw = int(inputs)
        self._button = bool(raw & ESTOP_BIT)
        if self.state == ControllerState.BOOT and now_us - self.boot_us >= BOOT_US:
            self.state = ControllerState.IDLE
        if self._button and self.state != ControllerState.ESTOP:
            self.estop(FaultCode.ESTOP_BUTTON)
        # a switch that opens stops the steps at once; one that stays open does not stop
        # again (the joint can be driven off it, never further); one open at power-up trips
        # as the controller leaves BOOT (as the firmware)
        limits = raw & LIMIT_MASK
        if self.state != ControllerState.BOOT:
            opened = limits & ~self._switches
            if self.state == ControllerState.HOMING:
                opened = self._home_switch(opened, counts)
            if opened and self.state != ControllerState.ESTOP:
                self._hard_limit(counts)
            self._switches = limits
        if (self.state in (ControllerState.ENABLED, ControllerState.HOMING)
                and now_us - self.last_heard_us > self.settings.watchdog_ms * 1000):
            self._fail(FaultCode.COMMS_TIMEOUT)
        if dt <= 0.0:
            self._power(now_us)
            return self._step_counts()
        s = self._scalars()
        if self.state == ControllerState.ENABLED:
            wanted = self._follow(position, now_us, dt, s)
        else:
            wanted = [0.0] * N_JOINTS  # decelerate to a stop
            self._integral = [0.0] * N_JOINTS
        homing = [False] * N_JOINTS  # the joint the cycle homes: no soft limits
        if self.state == ControllerState.HOMING:
            j = HOME_ORDER[self._home_index]
            homing[j] = True
            wanted[j] = self._home_rate(j, limits)
        rates = self._rate
        steps = self._steps
        if self.state == ControllerState.ESTOP:
            rates = [0.0] * N_JOINTS
        else:
            for i in range(N_JOINTS):
                want = min(max(wanted[i], -s.max_velocity[i]), s.max_velocity[i])
                # brake for the soft limits: once stopping at the acceleration limit from a
                # period ahead would take the joint to one, nothing more towards it (as the
                # firmware)
                rate = rates[i] * COUNTS_PER_RAD
                ahead = steps[i] + rate * dt
                room = s.high[i] - ahead if rate > 0 else ahead - s.low[i]
                if (not homing[i] and rate != 0 and (rate > 0) == (want > 0)
                        and rate * rate >= 2.0 * s.max_acceleration[i] * COUNTS_PER_RAD * room):
                    want = 0.0
                step = s.max_acceleration[i] * dt
                rates[i] += min(max(want - rates[i], -step), step)
        following = [0.0] * N_JOINTS
        for i, bit in enumerate(LIMIT_BITS):
            at = steps[i]
            towards = rates[i] > 0 if at > 0.5 * (s.lower_counts[i] + s.upper_counts[i]) \
                else rates[i] < 0
            if limits & bit and towards and not homing[i]:  # only away from its switch
                rates[i] = 0.0
            # the soft limits: never a step outward past them (whole counts inside); a joint
            # beyond one may only come back
            then = at + rates[i] * dt * COUNTS_PER_RAD
            if not homing[i] and then > s.high[i] and rates[i] > 0:
                then, rates[i] = max(at, s.high[i]), 0.0
            elif not homing[i] and then < s.low[i] and rates[i] < 0:
                then, rates[i] = min(at, s.low[i]), 0.0
            following[i] = then
            self._driven[i] += then - at
        self._rate = rates
        self._steps = following
        self._power(now_us)
        return self._step_counts()

    def _follow(self, position: list[float], now_us: int, dt: float,
                s: Scalars) -> list[float]:
        """ENABLED: the rates (rad/s) the position loop wants toward the setpoint, which
        moves on with its velocity until the next one arrives (the joints themselves
        without one)."""
        feedforward = [0.0] * N_JOINTS
        if self._target is None:
            target = position
        else:
            age_us = now_us - self._target_us
            run_us = min(age_us, SETPOINT_HORIZON_US)
            target = []
            for i in range(N_JOINTS):
                ahead = self._target[i] + self._feedforward[i] * run_us * 1e-6
                at = min(max(ahead, s.lower[i]), s.upper[i])
                target.append(at)
                # the feed-forward as long as the setpoint runs on, and never past a limit
                if age_us < SETPOINT_HORIZON_US and at == ahead:
                    feedforward[i] = self._feedforward[i]
        wanted = []
        for i in range(N_JOINTS):
            error = target[i] - position[i]
            # errors under a count are not corrected: no hunting around the encoder's last
            # count (the firmware's deadband is continuous: its feedback is its own plan, a
            # lead ahead; an encoder's is the plant, whose lag a continuous deadband leaves
            # creeping a count for half a second after a stop)
            if abs(error) < DEADBAND:
                error = 0.0
            self._integral[i] += error * dt
            derivative = (error - self._last_error[i]) / dt
            self._last_error[i] = error
            wanted.append(feedforward[i] + s.kp[i] * error + s.ki[i] * self._integral[i]
                          + s.kd[i] * derivative)
        return wanted

    def _step_counts(self) -> list[float]:
        """The drivers' positions, whole counts: the steps they were sent, from the encoders'
        counts at power-up."""
        assert self._driven is not None
        return [float(round(d)) for d in self._driven]

    def _scalars(self) -> Scalars:
        """The settings as plain floats, made once per settings."""
        if self._scalars_of is not self.settings:
            self._scalars_of, self._scalars_cache = self.settings, Scalars.of(self.settings)
        return self._scalars_cache

    @property
    def velocity(self) -> np.ndarray:
        """The commanded joint velocities, rad/s (what the step rates are)."""
        return np.array(self._rate)
