"""The emulator process: a pseudo terminal speaking the serial protocol, the controller's
firmware model and the plant, in real time at the controller's rate.

A microcontroller is never held up; this process sometimes is (the machine did not run it,
or a step of its own took long). The device's clock is real time, one control period per
tick; when periods are overdue the emulator runs them back to back, firmware and physics
together at each period's own time, and hands each frame that queued meanwhile to the
firmware at the time it was sent (a setpoint's or heartbeat's host stamp, through the
smallest offset seen between that stamp and its arrival), so the arm moves as if nothing had
happened and only the feedback is late. Held up for more than a second, it gives that time
up.

On a virtual clock (twin/lockstep.py, with an in-process wire for the pty) the same loop
runs one period per turn and is never late.

The host opens the pty's slave path (or the stable symlink given with --link, like
/dev/serial/by-id/...) exactly as it opens /dev/ttyACM0. Faults are injected by flags at
start and at run time through the control channel (twin/emulator/control.py: a UNIX socket
of JSON lines), which also answers the test-only truth and takes the operator's hands.

When frames reached the controller: arrivals.py; frames to the host: outbox.py. The firmware
emulator (firmware.py) overrides this loop's steps one by one.
"""

from __future__ import annotations

import json
import os
import random
import resource
import sys
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..clock import REAL, Clock
from ..description import load_model
from ..layout import CellLayout, load_layout
from ..link.framing import Decoder
from ..link.protocol import (
    COUNTS_PER_RAD,
    BeltMode,
    ControllerState,
    EStop,
    Inputs,
    Message,
    ProtocolError,
    ResetCause,
    State,
    Status,
    decode,
    outputs_of,
)
from . import control
from .arrivals import Arrivals
from .control import Faults
from .controller import Controller, Settings
from .feeder import Feeder, StreamSettings
from .homing import LIMIT_BITS
from .outbox import Outbox
from .plant import Plant
from .port import DevicePort, DeviceWire, PtyPort
from .sensors import Sensors

#: the drives' velocity and acceleration clamps over the URDF's limits: a plan at the limits
#: leaves the position loop room to correct (a drive rated at the limits could not)
DRIVE_HEADROOM = 1.1
#: the emulator's scheduling priority as a process of its own (`armtwin emulate`): SCHED_FIFO
#: priority (above the loop's), else nice
EMULATOR_FIFO = 20
EMULATOR_NICE = -10
#: the controller's STATUS period, us (the firmware's kStatusUs)
STATUS_US = 1_000_000
#: held up for longer than this (us), the emulator gives the time up instead of catching up
MAX_BEHIND_US = 1_000_000
#: catching up, at most this many periods run back to back before the link is served again
#: (read, and what was sent flushed): a catch-up of a second would otherwise leave the host
#: a second without a frame
CATCH_UP_PERIODS = 20


@dataclass
class EmulatorSettings:
    """Where the emulator publishes itself and how fast it runs."""

    link: Path | None = None  # a stable symlink to the current pty slave
    pty_file: Path | None = None  # a file the slave path is written to
    control: Path | None = None  # the control socket's path
    rate_hz: float = 1000.0  # control and physics rate
    feedback_hz: int = 250
    seed: int = 0
    parent_pid: int | None = None  # stop when this process is gone (no orphans)
    layout: CellLayout = field(default_factory=load_layout)
    parts: tuple[tuple[float, float, float, float], ...] = ()  # (x, y, size, thickness), m
    stream: StreamSettings = field(default_factory=StreamSettings)
    #: the line's counter file: its numbering goes on across restarts (None: from first_id)
    line_counter: Path | None = None
    faults: Faults = field(default_factory=Faults)
    #: the sensors' noise in each reading (firmware/README.md "Sensors"), seeded by `seed`
    noise: bool = True
    #: where the arm stands at power-up, rad (None: parked in the "home" pose). The firmware
    #: believes it parked whatever this is, until it homes; the Python model reads encoders.
    start: tuple[float, ...] | None = None


class Emulator:
    """Runs the controller and plant behind a pty until `stop()` or the process ends."""

    def __init__(self, settings: EmulatorSettings, clock: Clock = REAL,
                 wire: DeviceWire | None = None) -> None:
        """clock: the device's time (live: real time, its periods paced to it); wire: the
        line's device end (None: a pty, published as the settings say)."""
        self.settings = settings
        self.clock = clock
        self.wire = wire
        self.faults = settings.faults
        self.random = random.Random(settings.seed)
        self.model = load_model()
        #: the joints' limits, rad, where the limit switches open (plain floats: read each period)
        self._lower = tuple(float(v) for v in self.model.limits.lower)
        self._upper = tuple(float(v) for v in self.model.limits.upper)
        self.plant = Plant(1.0 / settings.rate_hz, settings.layout, settings.parts)
        start = (self.model.pose("home") if settings.start is None
                 else np.array(settings.start, dtype=float))
        self.plant.set_joints(start)
        #: where the drivers were last told the joints are (the step generators), rad, and
        #: the output pins' last levels (drives, brakes released, pump, belt: STATE's outputs)
        self.steps, self.levels = start.copy(), (False, False, False, BeltMode.STOP)
        self.feeder = Feeder(self.plant, settings.stream, settings.line_counter)
        self.sensors = Sensors(settings.noise, settings.seed)  # as the model's ADC reads them
        self.start = self.clock.now()
        self.clock_us = 0  # the device's clock: the time of the current control period, us
        self.inbox: deque[tuple[int, Message, int]] = deque()  # (arrival us, message, seq)
        self.arrivals = Arrivals()  # the host's clock, learnt from its frames' stamps
        self._read_us = 0  # when the pty was last read (wall, us): what is read came since
        self.controller: Controller | None = None  # the Python model's, while powered
        self._power_up()
        self.decoder = Decoder()
        self.port: DevicePort | None = None  # the line, while plugged in
        self.running = True
        self.vanished_until: float | None = None
        # link counters, and the control tick's timing: periods that started > 2 ms late
        self.counters = dict.fromkeys((
            "rx_frames", "tx_frames", "tx_dropped", "rx_dropped", "tx_overflow", "protocol_errors",
            "ticks", "late_ticks", "max_late_us", "caught_up_ticks", "lost_us", "max_behind_us"), 0)
        self.outbox = Outbox(self.faults, self.random, clock, self.counters)
        self._open_pty()
        self.control = control.ControlSocket(settings.control, self._command) \
            if settings.control else None

    def now_us(self) -> int:
        """The device's clock, us: the time of the control period being run (real time, or
        behind it while catching up)."""
        return self.clock_us

    def wall_us(self) -> int:
        """Real time since the emulator started, us."""
        return int((self.clock.now() - self.start) * 1e6)

    def _model(self) -> Controller:
        """The Python controller model (the firmware emulator has none)."""
        assert self.controller is not None, "the controller model runs only while powered"
        return self.controller

    def _new_controller(self) -> Controller:
        lim = self.model.limits
        settings = Settings(max_velocity=lim.velocity * DRIVE_HEADROOM,
                            max_acceleration=lim.acceleration * DRIVE_HEADROOM,
                            lower=lim.lower.copy(), upper=lim.upper.copy(),
                            feedback_hz=self.settings.feedback_hz)
        return Controller(self.now_us(), settings)

    # -- the pty ------------------------------------------------------------------------------

    def _open_pty(self) -> None:
        if self.wire is not None:
            self.wire.open()
            self.port = self.wire
            return
        self.port = pty = PtyPort(self.settings.link, self.settings.pty_file)
        print(f"armtwin emulator: serving on {pty.path}"
              + (f" (link {self.settings.link})" if self.settings.link else ""), flush=True)

    def _close_pty(self) -> None:
        if self.port is not None:
            self.port.close()
        self.port = None
        self.outbox.clear()

    def vanish(self, seconds: float) -> None:
        """Unplug the USB cable for `seconds`: the pty closes, the controller loses power."""
        self._close_pty()
        self.vanished_until = self.clock.now() + seconds

    # -- the loop -----------------------------------------------------------------------------

    def run(self) -> None:
        period_us = round(1e6 / self.settings.rate_hz)
        self.clock_us = self.wall_us()
        next_feedback = next_part = next_status = self.clock_us
        next_parent_check = 0.0
        next_report = 0.0
        while self.running:
            wall = self.clock.now()
            usage = resource.getrusage(resource.RUSAGE_THREAD)
            if self.settings.parent_pid is not None and wall >= next_parent_check:
                next_parent_check = wall + 0.5
                if os.getppid() != self.settings.parent_pid:
                    break  # the process that started us is gone
            if self.vanished_until is not None and wall >= self.vanished_until:
                self.vanished_until = None
                self._power_up()  # powered up again: BOOT
                self.decoder = Decoder()
                self._open_pty()
            if self.control is not None:
                self.control.serve()
            served = self.clock.now()
            behind = self.wall_us() - self.clock_us
            self.counters["max_behind_us"] = max(self.counters["max_behind_us"], behind)
            if behind > MAX_BEHIND_US:  # held up too long to catch up: that time is lost
                self._give_up(behind - period_us)
            if self.port is not None:
                self._receive()
            overdue = (self.wall_us() - self.clock_us) // period_us
            due = max(1, min(overdue, CATCH_UP_PERIODS))
            for i in range(due):  # one period, or the overdue ones back to back
                self.clock_us += period_us
                # the last period of a pass that catches up (or the one period on time) also
                # takes what arrives within the next period: read now, not a period late,
                # yet never more than a period early (after a hold-up, everything read at
                # once reached a chip as one burst its receive ring could not take)
                last = i == due - 1 and overdue <= CATCH_UP_PERIODS
                self._deliver(self.clock_us + (period_us if last else 0))
                self._tick()
                if self.port is not None and self.clock_us >= next_feedback:
                    feedback_us = 1_000_000 // self.settings.feedback_hz
                    next_feedback = max(next_feedback + feedback_us, self.clock_us - feedback_us)
                    self._send_state()
            ticked = self.clock.now()
            self.counters["ticks"] += due
            self.counters["caught_up_ticks"] += due - 1
            if self.port is not None and self.clock_us >= next_status:
                next_status = self.clock_us + STATUS_US
                self._send_status()
            if self.port is not None and self.clock_us >= next_part:
                next_part = self.clock_us + 100_000
                report = self.feeder.report()
                if report is not None:
                    self.outbox.message(report)
            self.outbox.flush(self.port)
            if self.faults.freeze_ms > 0:  # injected: the machine stops running us
                self.clock.sleep(self.faults.freeze_ms / 1000.0)
                self.faults.freeze_ms = 0.0
            done = self.clock.now()
            late = self.wall_us() - (self.clock_us + period_us)  # past the next period's start
            if late > 2_000:  # the firmware's real-time health: a late control period
                self.counters["late_ticks"] += 1
                self.counters["max_late_us"] = max(self.counters["max_late_us"], late)
                if late > 20_000 and done >= next_report:  # worth a line in the log
                    next_report = done + 0.5
                    used = resource.getrusage(resource.RUSAGE_THREAD)
                    print(f"armtwin emulator: {late / 1e3:.1f} ms behind at "
                          f"{self.clock_us * 1e-6:.3f} s, catching up (this pass took "
                          f"{(done - wall) * 1e3:.1f} ms: control socket "
                          f"{(served - wall) * 1e3:.1f} ms, {due} periods "
                          f"{(ticked - served) * 1e3:.1f} ms; on the CPU "
                          f"{(used.ru_utime - usage.ru_utime) * 1e3:.1f} ms user, "
                          f"{(used.ru_stime - usage.ru_stime) * 1e3:.1f} ms system; "
                          f"{used.ru_minflt - usage.ru_minflt} page faults)",
                          file=sys.stderr, flush=True)
            if late < 0:
                self.clock.sleep(-late * 1e-6)
        self._close_pty()
        self._power_down()
        self.plant.close()

    def _give_up(self, us: int) -> None:
        """Skip `us` of the device's clock that the emulator could not run: the controller
        model's clock jumps with it (frames that waited meanwhile are delivered at once)."""
        self.counters["lost_us"] += us
        self.clock_us += us
        print(f"armtwin emulator: held up {us / 1e3:.0f} ms, too long to catch up: that time "
              f"is given up ({self.counters['lost_us'] / 1e3:.0f} ms in all)",
              file=sys.stderr, flush=True)

    # -- what a controller on a chip does differently (twin/emulator/firmware.py) ------------

    def _power_up(self) -> None:
        """The controller gets power (at start and after vanishing): it boots afresh."""
        self.controller = self._new_controller()

    def _power_down(self) -> None:
        """The controller loses power (at the end)."""

    def controller_state(self) -> str:
        """The controller's state's name, as its last STATE frame would say."""
        return self._model().state.name

    def stop(self) -> None:
        self.running = False

    def _receive(self) -> None:
        assert self.port is not None
        since, self._read_us = self._read_us, self.wall_us()
        data = self.port.read()
        if not data:  # (most periods: nothing arrived)
            return
        read: list[tuple[Message, int]] = []
        for frame in self.decoder.feed(data):
            if self.random.random() < self.faults.drop:
                self.counters["rx_dropped"] += 1
                continue
            self.counters["rx_frames"] += 1
            try:
                read.append((decode(frame), frame.seq))
            except ProtocolError:
                self.counters["protocol_errors"] += 1
        floor = self.inbox[-1][0] if self.inbox else self.clock_us
        arrivals = self.arrivals.times([message for message, _ in read], floor, since,
                                       self.wall_us())
        self.inbox.extend((at, message, seq) for at, (message, seq) in zip(arrivals, read,
                                                                           strict=True))

    def host_to_device_us(self) -> int | None:
        """Where the host's stamps fall on the controller's clock (Arrivals')."""
        return self.arrivals.host_to_device_us()

    def _deliver(self, until_us: int) -> None:
        """Hand the frames that arrived by `until_us` to the controller, in order, at this
        period's time; an e-stop's answer jumps the outgoing queue."""
        while self.inbox and self.inbox[0][0] <= until_us:
            _, message, seq = self.inbox.popleft()
            ack = self._model().handle(message, seq, self.clock_us)
            self.outbox.message(ack, first=isinstance(message, EStop))

    def _inputs(self, switches: bool = True) -> Inputs:
        """The cell's inputs as the controller reads them now; the limit switches (each
        open while its joint is past one of its limits, where the hardware puts them) only
        when `switches`."""
        bits = 0  # (IntFlag's operators are slow: one flag made at the end)
        if self.plant.part_present():
            bits |= Inputs.PART_PRESENT.value
        if self.faults.estop_button:
            bits |= Inputs.ESTOP_BUTTON.value
        if switches:
            q, _ = self.plant.joint_values()
            for i, bit in enumerate(LIMIT_BITS):
                if q[i] < self._lower[i] or q[i] > self._upper[i]:
                    bits |= bit
        return Inputs(bits)

    def _counts(self) -> list[float]:
        """The encoders' counts now, whole."""
        return [float(round(q * COUNTS_PER_RAD)) for q in self.plant.joint_values()[0]]

    def _tick(self) -> None:
        if not self._powered():
            return
        controller = self._model()
        steps = controller.tick(self.now_us(), self._counts(), self._inputs())
        belt = controller.belt if controller.state not in (
            ControllerState.ESTOP, ControllerState.BOOT) else BeltMode.STOP
        self._drive(controller.drives, not controller.brake, controller.suction, belt,
                    [count / COUNTS_PER_RAD for count in steps])

    def _powered(self) -> bool:
        """Apply the injected plant faults; without power (vanished) the brakes hold and the
        valve vents for this period: False."""
        self.plant.stalled = [i in self.faults.stalled for i in range(4)]
        self.plant.leak = self.faults.leak
        if self.vanished_until is None:
            return True
        self.plant.pump = False
        self.plant.belt_mode = BeltMode.STOP
        self.plant.step(None, braked=True)  # no power: the brakes' springs hold
        return False

    def _drive(self, drives_on: bool, released: bool, pump: bool, belt: BeltMode,
               target: Sequence[float]) -> None:
        """One period of the plant under the controller's outputs: the joints to `target`
        (rad) while the drives have power and the brakes are `released`; held by the
        brakes while they are engaged."""
        self.plant.pump, self.plant.belt_mode = pump, belt
        self.levels = (drives_on, released, pump, belt)
        self.feeder.step()
        self.steps = np.array(target, dtype=float)
        self.plant.step(target if drives_on else None, braked=not released)

    def _send_status(self) -> None:
        """The controller's STATUS: the model's receiver has no UART to overrun; what its
        decoder refused since it powered up."""
        stats = self.decoder.stats
        self.outbox.message(Status(ResetCause.POWER_ON, 0, 0, 0, stats.crc_errors & 0xFFFF,
                           stats.malformed & 0xFFFF))

    def _send_state(self) -> None:
        c = self._model()
        counts = tuple(int(count + origin) for count, origin in  # as homing found the joints
                       zip(self._counts(), c.origin, strict=True))
        p, (_, velocity) = self.plant, self.plant.joint_values()
        self.outbox.message(State(
            self.now_us() % (1 << 32), counts, velocity,
            self.sensors.vacuum_kpa(p.gauge.sensed(p.pressure_kpa)),
            self.sensors.force_n(p.contact_force()), self._inputs(), c.state, c.fault,
            c.last_setpoint, c.homed, outputs_of(*self.levels)))

    # -- the control channel (twin/emulator/control.py) ------------------------------------

    def command(self, **fields: Any) -> dict[str, Any]:
        """A control-socket command from this process (in lockstep: on the clock's turn),
        as EmulatorProcess.command sends one: command(cmd="truth")."""
        return self._command(json.dumps(fields))

    def _command(self, line: str) -> dict[str, Any]:
        """One control command's answer (the firmware emulator adds its own)."""
        return control.answer(self, line)
