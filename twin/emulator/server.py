"""The emulator process: a pseudo terminal speaking the serial protocol, the controller's
firmware model and the plant, in real time at the controller's rate.

The host opens the pty's slave path (or the stable symlink given with --link, like
/dev/serial/by-id/...) exactly as it opens /dev/ttyACM0. Faults are injected by flags at
start and at run time through a control socket (JSON lines on a UNIX socket): drop or
corrupt frames, add latency, stall a joint, leak vacuum, press the e-stop button, vanish
(close the pty) and come back (a new pty behind the same symlink). The control socket also
answers {"cmd": "truth"} with the plant's own joint state and tool point, and {"cmd":
"pieces"} with every piece and where it lies: test-only channels. {"cmd": "empty_rack",
"rack": name} is the operator emptying a scrap rack, {"cmd": "remove_piece", "id": N} the
operator taking a piece out of the cell.
"""

from __future__ import annotations

import contextlib
import gc
import json
import os
import random
import socket
import sys
import time
import tty
from collections import deque
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..description import load_model
from ..layout import CellLayout, load_layout
from ..link.framing import Decoder, encode_frame
from ..link.protocol import (
    COUNTS_PER_RAD,
    Ack,
    BeltMode,
    ControllerState,
    EStop,
    Inputs,
    Part,
    PieceKind,
    ProtocolError,
    State,
    decode,
    encode,
)
from ..priority import prefer_realtime
from .controller import Controller, Settings
from .feeder import Feeder, StreamSettings
from .plant import Plant

#: the drives' velocity and acceleration clamps over the URDF's limits: a plan at the limits
#: leaves the position loop room to correct (a drive rated at the limits could not)
DRIVE_HEADROOM = 1.1
#: the emulator's scheduling priority: SCHED_FIFO priority (above the loop's), else nice
EMULATOR_FIFO = 20
EMULATOR_NICE = -10
#: held up for longer than this (s), the emulator gives the time up instead of catching up
MAX_BEHIND_S = 0.05


@dataclass
class Faults:
    """Fault injection, settable at start (flags) and at run time (control socket).

    drop: probability of dropping each frame, both directions; corrupt: probability of
    flipping one byte of each outgoing frame; latency_ms: delay added to outgoing frames;
    stalled: joints (0-based) that miss their steps; leak: vacuum leak; estop_button: the
    cell's e-stop button pressed.
    """

    drop: float = 0.0
    corrupt: float = 0.0
    latency_ms: float = 0.0
    stalled: set[int] = field(default_factory=set)
    leak: bool = False
    estop_button: bool = False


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
    faults: Faults = field(default_factory=Faults)


class Emulator:
    """Runs the controller and plant behind a pty until `stop()` or the process ends."""

    def __init__(self, settings: EmulatorSettings) -> None:
        self.settings = settings
        self.faults = settings.faults
        self.random = random.Random(settings.seed)
        self.model = load_model()
        self.plant = Plant(1.0 / settings.rate_hz, settings.layout, settings.parts)
        self.plant.set_joints(self.model.pose("home"))
        self.feeder = Feeder(self.plant, settings.stream)
        self.start = time.monotonic()
        self.controller = self._new_controller()
        self.decoder = Decoder()
        self.master: int | None = None
        self.slave: int | None = None
        self.outgoing: deque[tuple[float, bytes]] = deque()
        self.tx_seq: dict[int, int] = {}  # per message type, so gaps in STATE show loss
        self.running = True
        self.vanished_until: float | None = None
        self.clients: list[socket.socket] = []
        # link counters, and the control tick's timing: periods that started > 2 ms late
        self.counters = {"rx_frames": 0, "tx_frames": 0, "tx_dropped": 0, "rx_dropped": 0,
                         "tx_overflow": 0, "protocol_errors": 0, "ticks": 0, "late_ticks": 0,
                         "max_late_us": 0}
        self._open_pty()
        self.listener: socket.socket | None = None
        if settings.control:
            with contextlib.suppress(FileNotFoundError):
                settings.control.unlink()
            self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
            self.listener.bind(str(settings.control))
            self.listener.listen(4)
            self.listener.setblocking(False)

    def now_us(self) -> int:
        return int((time.monotonic() - self.start) * 1e6)

    def _new_controller(self) -> Controller:
        lim = self.model.limits
        settings = Settings(max_velocity=lim.velocity * DRIVE_HEADROOM,
                            max_acceleration=lim.acceleration * DRIVE_HEADROOM,
                            lower=lim.lower.copy(),
                            upper=lim.upper.copy(), feedback_hz=self.settings.feedback_hz)
        return Controller(self.now_us(), settings)

    # -- the pty ------------------------------------------------------------------------------

    def _open_pty(self) -> None:
        self.master, self.slave = os.openpty()
        tty.setraw(self.master)
        tty.setraw(self.slave)
        os.set_blocking(self.master, False)
        path = os.ttyname(self.slave)
        if self.settings.link:
            temporary = self.settings.link.with_name(self.settings.link.name + ".new")
            with contextlib.suppress(FileNotFoundError):
                temporary.unlink()
            temporary.symlink_to(path)
            temporary.replace(self.settings.link)
        if self.settings.pty_file:
            self.settings.pty_file.write_text(path + "\n")
        print(f"armtwin emulator: serving on {path}"
              + (f" (link {self.settings.link})" if self.settings.link else ""), flush=True)

    def _close_pty(self) -> None:
        for fd in (self.master, self.slave):
            if fd is not None:
                os.close(fd)
        self.master = self.slave = None
        self.outgoing.clear()
        if self.settings.link:
            with contextlib.suppress(FileNotFoundError):
                self.settings.link.unlink()

    def vanish(self, seconds: float) -> None:
        """Unplug the USB cable for `seconds`: the pty closes, the controller loses power."""
        self._close_pty()
        self.vanished_until = time.monotonic() + seconds

    # -- the loop -----------------------------------------------------------------------------

    def run(self) -> None:
        # the emulator stands in for a microcontroller that never waits for a CPU: ahead of
        # the control loop and everything else when allowed
        print(f"armtwin emulator: scheduling {prefer_realtime(EMULATOR_FIFO, EMULATOR_NICE)}",
              file=sys.stderr, flush=True)
        # what exists now lives as long as the process: out of the collector's full passes
        # (6 ms each over ~23,000 objects here, in a 1 ms period)
        gc.collect()
        gc.freeze()
        period = 1.0 / self.settings.rate_hz
        next_tick = time.monotonic()
        next_feedback = 0.0
        next_parent_check = 0.0
        next_part = 0.0
        next_report = 0.0
        while self.running:
            now, cpu = time.monotonic(), time.thread_time()
            if self.settings.parent_pid is not None and now >= next_parent_check:
                next_parent_check = now + 0.5
                if os.getppid() != self.settings.parent_pid:
                    break  # the process that started us is gone
            if self.vanished_until is not None and now >= self.vanished_until:
                self.vanished_until = None
                self.controller = self._new_controller()  # powered up again: BOOT
                self.decoder = Decoder()
                self._open_pty()
            self._serve_control()
            if self.master is not None:
                self._receive()
            self._tick()
            if self.master is not None and now >= next_feedback:
                feedback_period = 1.0 / self.controller.settings.feedback_hz
                next_feedback = max(next_feedback + feedback_period, now - feedback_period)
                self._send_state()
            if self.master is not None and now >= next_part:
                next_part = now + 0.1
                report = self.feeder.report()
                if report is not None:
                    self._queue(report)
            self._flush()
            next_tick += period
            done = time.monotonic()
            delay = next_tick - done
            self.counters["ticks"] += 1
            if delay < -0.002:  # the firmware's real-time health: a late control period
                self.counters["late_ticks"] += 1
                self.counters["max_late_us"] = max(self.counters["max_late_us"],
                                                   int(-delay * 1e6))
                if delay < -0.02 and done >= next_report:  # worth a line in the log
                    next_report = done + 0.5
                    print(f"armtwin emulator: control period {-delay * 1e3:.1f} ms late at "
                          f"{self.now_us() * 1e-6:.3f} s (this period took {(done - now) * 1e3:.1f}"
                          f" ms, {(time.thread_time() - cpu) * 1e3:.1f} ms of it on the CPU)",
                          file=sys.stderr, flush=True)
            if delay > 0:
                time.sleep(delay)
            elif delay < -MAX_BEHIND_S:  # fell far behind (machine busy): do not catch up
                next_tick = time.monotonic()
        self._close_pty()
        self.plant.close()

    def stop(self) -> None:
        self.running = False

    def _receive(self) -> None:
        assert self.master is not None
        try:
            data = os.read(self.master, 65536)
        except BlockingIOError:
            return
        except OSError:  # nobody holds the slave open: nothing to read
            return
        for frame in self.decoder.feed(data):
            if self.random.random() < self.faults.drop:
                self.counters["rx_dropped"] += 1
                continue
            self.counters["rx_frames"] += 1
            try:
                message = decode(frame)
            except ProtocolError:
                self.counters["protocol_errors"] += 1
                continue
            # frames apply as they are decoded (no command queue); an e-stop's answer also
            # jumps the outgoing queue
            ack = self.controller.handle(message, frame.seq, self.now_us())
            self._queue(ack, first=isinstance(message, EStop))

    def _inputs(self) -> Inputs:
        inputs = Inputs(0)
        if self.plant.part_present():
            inputs |= Inputs.PART_PRESENT
        if self.faults.estop_button:
            inputs |= Inputs.ESTOP_BUTTON
        q, _ = self.plant.joint_state()
        lo, hi = self.model.limits.lower, self.model.limits.upper
        for i, flag in enumerate((Inputs.LIMIT_J1, Inputs.LIMIT_J2, Inputs.LIMIT_J3,
                                  Inputs.LIMIT_J4)):
            if q[i] < lo[i] - 0.01 or q[i] > hi[i] + 0.01:  # switches sit 10 mrad past
                inputs |= flag
        return inputs

    def _counts(self) -> np.ndarray:
        q, _ = self.plant.joint_state()
        return np.rint(q * COUNTS_PER_RAD)

    def _tick(self) -> None:
        controller = self.controller
        self.plant.stalled = [i in self.faults.stalled for i in range(4)]
        self.plant.leak = self.faults.leak
        if self.vanished_until is not None:  # no power: brakes hold, valve vents
            self.plant.pump = False
            self.plant.belt_mode = BeltMode.STOP
            self.plant.step(None)
            return
        steps = controller.tick(self.now_us(), self._counts(), self._inputs())
        drives_on = controller.state not in (ControllerState.ESTOP, ControllerState.BOOT)
        self.plant.pump = controller.suction
        self.plant.belt_mode = controller.belt if drives_on else BeltMode.STOP
        self.feeder.step()
        self.plant.step(steps / COUNTS_PER_RAD if drives_on else None)

    def _send_state(self) -> None:
        c = self.controller
        counts = self._counts().astype(int)
        _, velocity = self.plant.joint_state()
        state = State(self.now_us() % (1 << 32), tuple(int(v) for v in counts),
                      tuple(float(v) for v in velocity), self.plant.pressure_kpa,
                      self.plant.contact_force(), self._inputs(), c.state, c.fault,
                      c.last_setpoint)
        self._queue(state)

    def _queue(self, message: State | Ack | Part, first: bool = False) -> None:
        kind, payload = encode(message)
        seq = self.tx_seq[kind] = (self.tx_seq.get(kind, 0) + 1) & 0xFFFF
        frame = bytearray(encode_frame(kind, seq, payload))
        if self.random.random() < self.faults.drop:
            self.counters["tx_dropped"] += 1
            return
        if self.random.random() < self.faults.corrupt:
            frame[self.random.randrange(1, len(frame) - 1)] ^= 1 << self.random.randrange(8)
        entry = (time.monotonic() + self.faults.latency_ms / 1000.0, bytes(frame))
        if first:
            self.outgoing.appendleft(entry)
        else:
            self.outgoing.append(entry)

    def _flush(self) -> None:
        now = time.monotonic()
        while self.outgoing and self.outgoing[0][0] <= now and self.master is not None:
            _, frame = self.outgoing.popleft()
            try:
                os.write(self.master, frame)
                self.counters["tx_frames"] += 1
            except BlockingIOError:  # the host is not reading: the buffer is full
                self.counters["tx_overflow"] += 1
            except OSError:
                self.counters["tx_overflow"] += 1

    # -- the control socket -------------------------------------------------------------------

    def _serve_control(self) -> None:
        if self.listener is None:
            return
        with contextlib.suppress(BlockingIOError):
            client, _ = self.listener.accept()
            client.setblocking(False)
            self.clients.append(client)
        for client in list(self.clients):
            try:
                data = client.recv(65536)
            except BlockingIOError:
                continue
            except OSError:
                data = b""
            if not data:
                self.clients.remove(client)
                client.close()
                continue
            for line in data.decode(errors="replace").splitlines():
                reply = self._command(line)
                with contextlib.suppress(OSError):
                    client.sendall((json.dumps(reply) + "\n").encode())

    def _pieces(self) -> list[dict[str, Any]]:
        """Every piece in the world and where it lies (a test-only channel, like truth)."""
        out = []
        for body, piece in self.plant.pieces.items():
            position, yaw = self.plant.piece_pose(body)
            out.append({"id": piece.id, "kind": piece.kind.name.lower(), "size": piece.size,
                        "thickness": piece.thickness, "hole": piece.hole,
                        "position": position.tolist(), "yaw": yaw,
                        "where": self.plant.where(body)})
        return out

    def _command(self, line: str) -> dict[str, Any]:
        try:
            command = json.loads(line)
            name = command["cmd"]
        except (json.JSONDecodeError, KeyError, TypeError):
            return {"ok": False, "error": f"not a command: {line[:80]!r}"}
        f = self.faults
        try:
            if name == "faults":
                f.drop = float(command.get("drop", f.drop))
                f.corrupt = float(command.get("corrupt", f.corrupt))
                f.latency_ms = float(command.get("latency_ms", f.latency_ms))
                f.leak = bool(command.get("leak", f.leak))
                f.estop_button = bool(command.get("estop_button", f.estop_button))
                if "stalled" in command:
                    f.stalled = {int(j) for j in command["stalled"]}
            elif name == "vanish":
                self.vanish(float(command.get("seconds", 1.0)))
            elif name == "spawn_part":
                self.plant.spawn_part(float(command["x"]), float(command["y"]),
                                      float(command.get("size", 0.08)),
                                      float(command.get("thickness", 0.01)),
                                      float(command.get("yaw", 0.0)),
                                      PieceKind(int(command.get("kind", PieceKind.BLANK))),
                                      command.get("id"), float(command.get("hole", 0.0)))
            elif name == "pieces":
                fed = [{"id": p.id, "kind": p.kind.name.lower(), "size": p.size,
                        "thickness": p.thickness, "hole": p.hole} for p in self.feeder.log]
                return {"ok": True, "pieces": self._pieces(),
                        "delivered": self.plant.delivered, "fed": fed,
                        "remaining": self.feeder.remaining}
            elif name == "remove_piece":  # the operator takes a piece out of the cell
                for body, piece in list(self.plant.pieces.items()):
                    if piece.id == int(command["id"]):
                        self.plant.remove_piece(body)
            elif name == "empty_rack":
                rack = str(command["rack"])
                for body in list(self.plant.pieces):
                    if self.plant.where(body) == rack:
                        self.plant.remove_piece(body)
            elif name == "truth":
                q, qd = self.plant.joint_state()
                return {"ok": True, "time_us": self.now_us(), "q": q.tolist(),
                        "qd": qd.tolist(), "tool": self.plant.tool_point().tolist(),
                        "pressure_kpa": self.plant.pressure_kpa,
                        "held": self.plant.held is not None,
                        "state": self.controller.state.name, "counters": self.counters}
            elif name == "stop":
                self.stop()
            else:
                return {"ok": False, "error": f"unknown command {name!r}"}
        except (KeyError, TypeError, ValueError) as exc:
            return {"ok": False, "error": str(exc)}
        return {"ok": True}
