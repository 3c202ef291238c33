"""The twin's commands as typed objects, and the API that builds them.

Each API method validates its arguments in the caller's thread (InvalidInput; a plan is
checked in a shadow of the caller's own thread, TrajectoryRefused), builds one command and
hands it to `dispatch`, which says where commands go: the loop's queue (SyncLoop), a pipe to
the loop's process (SyncProcess), or the twin with each command recorded (the server's
RecordedTwin). The loop applies each command type with one handler, from one table.
"""

from __future__ import annotations

import threading
from collections import OrderedDict
from concurrent.futures import Future
from dataclasses import dataclass, field
from enum import Enum
from typing import Any, ClassVar

from ..arm.model import ArmModel
from ..arm.trajectory import JointTrajectory
from ..errors import InvalidInput
from ..layout import CellLayout
from ..record.faults import FaultSpec
from ..sim.shadow import Payload, Shadow
from .jog import Jog, make_jog
from .settings import SyncSettings
from .station import Belt


@dataclass(frozen=True)
class _Command:
    """A command: its name and arguments as the record keeps them."""

    name: ClassVar[str]

    def params(self) -> dict[str, Any]:
        """The arguments as JSON-able values (an enum by its value)."""
        return {k: (v.value if isinstance(v, Enum) else v) for k, v in vars(self).items()}


@dataclass(frozen=True)
class EnableDrives(_Command):
    """Enable the drives; done once the controller reports ENABLED."""

    name: ClassVar[str] = "enable"


@dataclass(frozen=True)
class HomeArm(_Command):
    """Run the controller's homing cycle; done once every joint is homed and it holds."""

    name: ClassVar[str] = "home"


@dataclass(frozen=True)
class DisableDrives(_Command):
    name: ClassVar[str] = "disable"


@dataclass(frozen=True)
class RunPlan(_Command):
    """Run a plan that passed `check_plan`; guard_n (N): end it ("touched") at that force."""

    trajectory: JointTrajectory
    guard_n: float | None = None
    name: ClassVar[str] = "execute"

    def params(self) -> dict[str, Any]:
        return {"profile": self.trajectory.profile, "duration": self.trajectory.duration,
                "guard_n": self.guard_n}


@dataclass(frozen=True)
class SetBelt(_Command):
    belt: Belt
    name: ClassVar[str] = "conveyor"


@dataclass(frozen=True)
class StopMotion(_Command):
    """Cancel the motion or jog: brake to a stop and hold."""

    name: ClassVar[str] = "stop"


@dataclass(frozen=True)
class RenewJog(_Command):
    """Start or renew a jog (validated by make_jog; the loop stamps its renewal time)."""

    jog: Jog
    name: ClassVar[str] = "jog"

    def params(self) -> dict[str, Any]:
        return {"mode": self.jog.mode, "velocity": list(self.jog.velocity),
                "pitch_rate": self.jog.pitch_rate}


@dataclass(frozen=True)
class SetSuction(_Command):
    on: bool
    name: ClassVar[str] = "suction"


@dataclass(frozen=True)
class Acknowledge(_Command):
    """Acknowledge one fault by id, or every fault (None), as operator `by`."""

    fault_id: int | None = None
    by: str = ""
    name: ClassVar[str] = "acknowledge"


@dataclass(frozen=True)
class RaiseFault(_Command):
    """A fault another part of the twin detected and declares (the cell's)."""

    spec: FaultSpec
    details: dict[str, Any] = field(default_factory=dict)
    name: ClassVar[str] = "raise_fault"

    def params(self) -> dict[str, Any]:
        return {"code": self.spec.code, **self.details}


@dataclass(frozen=True)
class ResolveFault(_Command):
    """End a cell fault by the operator's decision `how`."""

    code: str
    how: str
    name: ClassVar[str] = "resolve_fault"


@dataclass(frozen=True)
class ResetFaults(_Command):
    """Clear latched faults (all acknowledged, their causes gone) and reset the controller."""

    name: ClassVar[str] = "reset"


Command = (EnableDrives | HomeArm | DisableDrives | RunPlan | SetBelt | StopMotion | RenewJog
           | SetSuction | Acknowledge | RaiseFault | ResolveFault | ResetFaults)


#: the plans kept by the motion id they ran as (the newest: what a view draws of a motion)
PLANS_KEPT = 16


class RanPlans:
    """The trajectories of the latest motions, by motion id: each RunPlan's, once the loop
    accepted it (its future resolved with the id). Thread-safe."""

    def __init__(self) -> None:
        self._plans: OrderedDict[int, JointTrajectory] = OrderedDict()
        self._lock = threading.Lock()

    def track(self, command: Command, future: Future[Any]) -> None:
        if not isinstance(command, RunPlan):
            return

        def accepted(done: Future[Any]) -> None:
            if done.cancelled() or done.exception() is not None:
                return
            with self._lock:
                self._plans[int(done.result())] = command.trajectory
                while len(self._plans) > PLANS_KEPT:
                    self._plans.popitem(last=False)

        future.add_done_callback(accepted)

    def get(self, motion_id: int) -> JointTrajectory | None:
        """The plan motion `motion_id` runs (or ran); None if it is not among the latest."""
        with self._lock:
            return self._plans.get(motion_id)


class TwinCommands:
    """The command API; subclasses implement `dispatch`. Every method returns a Future."""

    model: ArmModel
    layout: CellLayout
    settings: SyncSettings

    def dispatch(self, command: Command) -> Future[Any]:
        raise NotImplementedError

    def enable(self) -> Future[Any]:
        """Enable the drives; resolves once the controller reports ENABLED."""
        return self.dispatch(EnableDrives())

    def disable(self) -> Future[Any]:
        return self.dispatch(DisableDrives())

    def home(self) -> Future[Any]:
        """Home the arm on its limit switches (from ENABLED, holding: the controller moves
        every joint to its switch and back, j4 first, ~10 s); resolves once every joint is
        homed and the arm holds."""
        return self.dispatch(HomeArm())

    def execute(self, trajectory: JointTrajectory, check_dt: float = 0.01,
                guard_n: float | None = None, payload: Payload | None = None) -> Future[Any]:
        """Check the plan in a shadow of the caller's thread (TrajectoryRefused names the
        sample), then queue it; resolves with its motion id once accepted. A running motion is
        preempted: it brakes to a stop and the new one starts from there. With `guard_n` (N)
        it is a guarded move: it ends, outcome "touched", braking at once, in the first cycle
        the load cell reads at least that force. `payload`: the piece the cup holds, checked
        against the cell too."""
        limit = self.settings.force_limit_n
        if guard_n is not None and not 0.0 < guard_n < limit:
            raise InvalidInput(f"guard_n must be in (0, {limit}) N, got {guard_n}")
        queries = check_plan(self.model, self.layout, trajectory, check_dt, payload)
        if self.settings.check_query_s > 0.0:  # (a virtual clock's: the check takes no time)
            self.settings.clock.sleep(queries * self.settings.check_query_s)
        return self.dispatch(RunPlan(trajectory, guard_n))

    def conveyor(self, mode: Belt | str) -> Future[Any]:
        """Set the input conveyor: stop (always allowed), index or flush."""
        try:
            belt = Belt(mode)
        except ValueError:
            raise InvalidInput(f"conveyor mode must be stop, index or flush, got {mode!r}") \
                from None
        return self.dispatch(SetBelt(belt))

    def stop_motion(self) -> Future[Any]:
        """Cancel the motion or jog: decelerate to a stop and hold. Always allowed."""
        return self.dispatch(StopMotion())

    def jog(self, mode: str, velocity: list[float] | tuple[float, ...],
            pitch_rate: float = 0.0, hold: str = "") -> Future[Any]:
        """Start or renew a jog (deadman: it expires 0.2 s after the last renewal); `hold`
        names the press: once its deadman ended it, its renewals are refused (Conflict)."""
        return self.dispatch(RenewJog(make_jog(self.model, mode, velocity, pitch_rate,
                                               self.settings.clock.now(), hold)))

    def suction(self, on: bool) -> Future[Any]:
        return self.dispatch(SetSuction(bool(on)))

    def acknowledge(self, fault_id: int | None = None, by: str = "") -> Future[Any]:
        """Acknowledge one fault (or all not yet acknowledged, with None) as operator `by`;
        resolves with the ids acknowledged."""
        return self.dispatch(Acknowledge(fault_id, by))

    def raise_fault(self, spec: FaultSpec, details: dict[str, Any]) -> Future[Any]:
        """Raise a fault another part of the twin detected (the cell's, which declares its
        spec); resolves with the active fault."""
        return self.dispatch(RaiseFault(spec, dict(details)))

    def resolve_fault(self, code: str, how: str) -> Future[Any]:
        """End a cell fault by the operator's decision `how`; resolves with whether it was
        active."""
        return self.dispatch(ResolveFault(code, how))

    def reset(self) -> Future[Any]:
        """Reset latched faults (all must be acknowledged and their causes gone); resets the
        controller too. Resolves once the twin is out of FAULT / ESTOP."""
        return self.dispatch(ResetFaults())


_CHECKERS = threading.local()


def check_plan(model: ArmModel, layout: CellLayout, trajectory: JointTrajectory,
               check_dt: float = 0.01, payload: Payload | None = None) -> int:
    """Check a plan every check_dt s in a shadow owned by the calling thread (pybullet
    objects belong to one thread); the distance queries it took (its cost)."""
    checker = getattr(_CHECKERS, "shadow", None)
    if checker is None or checker.layout != layout or checker.model is not model:
        checker = _CHECKERS.shadow = Shadow(model, layout)
    samples = trajectory.sample(check_dt)
    before = checker.queries
    checker.check_plan(samples.t, samples.q, payload)
    return checker.queries - before
