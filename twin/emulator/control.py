"""The emulator's control channel: fault injection, the test-only truth channel and the
operator's actions in the cell, as JSON lines on a UNIX socket (`armtwin emulate --control`)
or called in-process (`Emulator.command`, in lockstep on the clock's turn).

Commands: {"cmd": "faults", ...Faults' fields} sets the injected faults; "vanish" (seconds)
unplugs the line; "spawn_part" puts a piece on the belt; "pieces" answers every piece and
where it lies; "remove_piece" (id) and "empty_rack" (rack) are the operator's hands;
"truth" answers the plant's own joint state and tool point; "stop" ends the emulator.
"""

from __future__ import annotations

import contextlib
import json
import math
import socket
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..link.protocol import PieceKind

if TYPE_CHECKING:
    from .server import Emulator


@dataclass
class Faults:
    """Fault injection, settable at start (flags) and at run time (the control channel).

    drop: probability of dropping each frame, both directions; corrupt: probability of
    flipping one byte of each outgoing frame; latency_ms: delay added to outgoing frames;
    stalled: joints (0-based) that miss their steps; leak: vacuum leak (a torn seal);
    estop_button: the cell's e-stop button pressed; freeze_ms: the emulator's process stops
    for this long once (as when the machine does not run it), then catches up. (The cup's
    wear, the vacuum gauge's drift and the reducers' friction are the plant's: Plant.wear,
    Plant.gauge, Plant.drives.)
    """

    drop: float = 0.0
    corrupt: float = 0.0
    latency_ms: float = 0.0
    stalled: set[int] = field(default_factory=set)
    leak: bool = False
    estop_button: bool = False
    freeze_ms: float = 0.0


class ControlSocket:
    """JSON lines on a non-blocking UNIX socket, each answered with `answer`'s JSON; served
    once a control period (`serve`), never blocking the emulator."""

    def __init__(self, path: Path, answer: Callable[[str], dict[str, Any]]) -> None:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()
        self.answer = answer
        self.listener = socket.socket(socket.AF_UNIX, socket.SOCK_STREAM)
        self.listener.bind(str(path))
        self.listener.listen(4)
        self.listener.setblocking(False)
        self.clients: list[socket.socket] = []

    def serve(self) -> None:
        """Take a new client if one waits, and answer every whole line that came."""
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
                reply = self.answer(line)
                with contextlib.suppress(OSError):
                    client.sendall((json.dumps(reply) + "\n").encode())


def pieces(emulator: Emulator) -> list[dict[str, Any]]:
    """Every piece in the world and where it lies (a test-only channel, like truth)."""
    plant, out = emulator.plant, []
    for body, piece in plant.pieces.items():
        position, yaw = plant.piece_pose(body)
        out.append({"id": piece.id, "kind": piece.kind.name.lower(), "size": piece.size,
                    "thickness": piece.thickness, "hole": piece.hole,
                    "position": position.tolist(), "yaw": yaw, "where": plant.where(body)})
    return out


def friction_factors(value: Any) -> list[float]:
    """The reducers' friction over the new ones', j1..j4: four factors within 0..10."""
    try:
        factors = [float(v) for v in value]
    except (TypeError, ValueError):
        factors = []
    if len(factors) != 4 or not all(0.0 <= v <= 10.0 for v in factors):
        raise ValueError(f"friction must be 4 factors within 0..10 (j1..j4), got {value!r}")
    return factors


def answer(emulator: Emulator, line: str) -> dict[str, Any]:
    """One command's answer: {"ok": True, ...} or {"ok": False, "error": why}."""
    try:
        command = json.loads(line)
        name = command["cmd"]
    except (json.JSONDecodeError, KeyError, TypeError):
        return {"ok": False, "error": f"not a command: {line[:80]!r}"}
    f, plant = emulator.faults, emulator.plant
    try:
        if name == "faults":
            wear = [float(command.get(k, getattr(plant.wear, k)))
                    for k in ("wear", "wear_per_grip", "tear_at")]
            gauge = [float(command.get(k, getattr(plant.gauge, k)))
                     for k in ("rate_kpa_per_h", "offset_kpa")]
            friction = friction_factors(command.get("friction",
                                                    [d.factor for d in plant.drives]))
            if not all(0.0 <= v < math.inf for v in wear) or \
                    not all(abs(v) <= 100.0 for v in gauge):  # (refused: nothing set)
                raise ValueError(f"wear, wear_per_grip and tear_at must be finite and >= 0, "
                                 f"the gauge's rate_kpa_per_h and offset_kpa within 100, got "
                                 f"{wear}, {gauge}")
            f.drop = float(command.get("drop", f.drop))
            f.corrupt = float(command.get("corrupt", f.corrupt))
            f.latency_ms = float(command.get("latency_ms", f.latency_ms))
            f.leak = bool(command.get("leak", f.leak))
            f.estop_button = bool(command.get("estop_button", f.estop_button))
            f.freeze_ms = float(command.get("freeze_ms", f.freeze_ms))
            if "stalled" in command:
                f.stalled = {int(j) for j in command["stalled"]}
            plant.wear.wear, plant.wear.wear_per_grip, plant.wear.tear_at = wear
            plant.wear.torn = plant.wear.tear_at > 0.0 and plant.wear.wear >= plant.wear.tear_at
            plant.gauge.rate_kpa_per_h, plant.gauge.offset_kpa = gauge
            for drive, factor in zip(plant.drives, friction, strict=True):
                drive.factor = factor
        elif name == "vanish":
            emulator.vanish(float(command.get("seconds", 1.0)))
        elif name == "spawn_part":
            plant.spawn_part(float(command["x"]), float(command["y"]),
                             float(command.get("size", 0.08)),
                             float(command.get("thickness", 0.01)),
                             float(command.get("yaw", 0.0)),
                             PieceKind(int(command.get("kind", PieceKind.BLANK))),
                             command.get("id"), float(command.get("hole", 0.0)))
        elif name == "pieces":
            fed = [{"id": p.id, "kind": p.kind.name.lower(), "size": p.size,
                    "thickness": p.thickness, "hole": p.hole} for p in emulator.feeder.log]
            return {"ok": True, "pieces": pieces(emulator), "delivered": plant.delivered,
                    "fed": fed, "remaining": emulator.feeder.remaining}
        elif name == "remove_piece":  # the operator takes a piece out of the cell
            for body, piece in list(plant.pieces.items()):
                if piece.id == int(command["id"]):
                    plant.remove_piece(body)
        elif name == "empty_rack":
            rack = str(command["rack"])
            for body in list(plant.pieces):
                if plant.where(body) == rack:
                    plant.remove_piece(body)
        elif name == "truth":
            q, qd = plant.joint_state()
            return {"ok": True, "time_us": emulator.now_us(), "q": q.tolist(),
                    "qd": qd.tolist(), "steps": emulator.steps.tolist(),
                    "tool": plant.tool_point().tolist(), "pressure_kpa": plant.pressure_kpa,
                    "held": plant.held is not None, "state": emulator.controller_state(),
                    "counters": emulator.counters,
                    "host_to_device_us": emulator.host_to_device_us()}
        elif name == "stop":
            emulator.stop()
        else:
            return {"ok": False, "error": f"unknown command {name!r}"}
    except (KeyError, TypeError, ValueError) as exc:
        return {"ok": False, "error": str(exc)}
    return {"ok": True}
