"""The twin and the emulated controller in one process, in lockstep on one virtual clock.

Live, the control loop and the emulator are two processes on the wall clock with a pty
between them. Here the same loop, link and emulator (its controller model and plant) run as
participants of one VirtualClock (twin/clock.py), joined by an in-process Wire that carries
the line's bytes at its baud rate (twin/link/wire.py): nothing waits on the machine, so a
run goes as fast as the computation allows, and the same settings and seed give the same
run, bit for bit. What drives it (a test, a scenario) is a participant too: it acts, then
waits on the clock (`clock.sleep`, `clock.result`, the loop's `wait_for`).

    with Lockstep(model) as rig:
        rig.clock.result(rig.loop.enable(), 5)
        rig.loop.wait_motion(rig.clock.result(rig.loop.execute(plan), 5), 10)
        q, _ = rig.emulator.plant.joint_state()
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from types import TracebackType

from .arm.model import ArmModel
from .clock import VirtualClock
from .emulator.server import Emulator, EmulatorSettings
from .errors import LinkDown
from .layout import CellLayout, load_layout
from .link.transport import SerialLink
from .link.wire import Wire
from .record.store import Recorder
from .sync.lifecycle import Lifecycle
from .sync.loop import SyncLoop
from .sync.settings import SyncSettings

#: the line's rate, as the live link opens the port (bit/s)
BAUDRATE = 1_000_000
#: what one distance query of a plan's check costs the host live, s: 18 us, measured with the
#: live stack on this 2-core machine (the cell's process beside the emulator's and the
#: loop's SCHED_FIFO processes: a plan's check took 0.53 ms a sample, 29 queries, 0.67 ms
#: with a held piece, 34; alone it takes 0.15 ms a sample). On the virtual clock the check
#: takes no time; charged, the cell waits for it as it does live (docs/virtual-time.md,
#: "Speed and agreement")
CHECK_QUERY_S = 18e-6


class Lockstep:
    """The loop, its link and the emulator on `clock`, connected and the controller IDLE
    once made (LinkDown if it does not come up within `connect_timeout`, virtual s)."""

    def __init__(self, model: ArmModel, emulator: EmulatorSettings | None = None,
                 sync: SyncSettings | None = None, layout: CellLayout | None = None,
                 recorder: Recorder | None = None, clock: VirtualClock | None = None,
                 firmware: Path | None = None, connect_timeout: float = 5.0) -> None:
        """firmware: the controller's ELF, run on the simulated chip (twin/emulator/
        firmware.py) in place of the Python controller model."""
        self.clock = clock or VirtualClock()
        self.layout = layout or load_layout()
        self.wire = Wire(self.clock, BAUDRATE)
        settings = emulator or EmulatorSettings(layout=self.layout)
        self._emulator: Emulator | None = None
        # the emulator's plant is made in its own thread, as the pybullet worlds are
        self._device = self.clock.thread(lambda: self._run_device(settings, firmware),
                                         "emulator")
        self._device.start()
        self.link = SerialLink("wire://emulator", BAUDRATE, clock=self.clock,
                               opener=self.wire.host)
        self.link.start()
        sync = sync or SyncSettings(check_query_s=CHECK_QUERY_S)
        self.loop = SyncLoop(model, self.link, replace(sync, clock=self.clock), recorder,
                             self.layout)
        self.loop.start()
        try:
            self.loop.wait_for(lambda s: s.lifecycle == Lifecycle.CONNECTED
                               and s.controller == "IDLE", connect_timeout)
        except Exception:
            self.close()
            raise

    def _run_device(self, settings: EmulatorSettings, firmware: Path | None) -> None:
        if firmware is None:
            self._emulator = Emulator(settings, self.clock, self.wire.device)
        else:
            from .emulator.firmware import FirmwareEmulator  # (needs the built chip library)

            self._emulator = FirmwareEmulator(settings, firmware, self.clock, self.wire.device)
        self._emulator.run()

    @property
    def emulator(self) -> Emulator:
        """The emulated controller and its plant (read it on the clock's turn: it is not
        running meanwhile)."""
        if self._emulator is None:
            raise LinkDown("the emulator has not started", reason="emulator")
        return self._emulator

    def close(self) -> None:
        """Stop the loop, the link and the emulator, in that order."""
        self.loop.stop()
        self.link.close()
        if self._emulator is not None:
            self._emulator.stop()
        self.clock.join(self._device, 5.0)

    def __enter__(self) -> Lockstep:
        return self

    def __exit__(self, kind: type[BaseException] | None, value: BaseException | None,
                 traceback: TracebackType | None) -> None:
        self.close()
