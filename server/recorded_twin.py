"""The twin as the cell sees it, with each command it gives recorded once, as JSON, with the
source "cell" (the API records its own callers' commands, each under the caller's name)."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from twin.arm.trajectory import JointTrajectory
from twin.record.store import Recorder
from twin.sim.shadow import Payload
from twin.sync.loop import MotionStatus, Snapshot
from twin.sync.process import SyncProcess
from twin.sync.station import Belt


class RecordedTwin:
    """Delegates to the twin; commands are recorded when their outcome is known."""

    def __init__(self, twin: SyncProcess, recorder: Recorder, source: str = "cell") -> None:
        self.twin = twin
        self.recorder = recorder
        self.source = source
        self.model = twin.model
        self.layout = twin.layout

    def _recorded(self, name: str, params: dict[str, Any], future: Future[Any]) -> Future[Any]:
        def done(f: Future[Any]) -> None:
            error = f.exception()
            result = f"error: {error}" if error is not None else str(f.result())
            self.recorder.command(name, self.source, params, result)

        future.add_done_callback(done)
        return future

    def snapshot(self) -> Snapshot | None:
        return self.twin.snapshot()

    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float) -> Snapshot:
        return self.twin.wait_for(predicate, timeout)

    def wait_motion(self, motion_id: int, timeout: float) -> MotionStatus:
        return self.twin.wait_motion(motion_id, timeout)

    def execute(self, trajectory: JointTrajectory, check_dt: float = 0.01,
                guard_n: float | None = None, payload: Payload | None = None) -> Future[Any]:
        params = {"profile": trajectory.profile, "duration": trajectory.duration,
                  "guard_n": guard_n, "carrying": payload is not None}
        return self._recorded("execute", params,
                              self.twin.execute(trajectory, check_dt, guard_n, payload))

    def enable(self) -> Future[Any]:
        return self._recorded("enable", {}, self.twin.enable())

    def suction(self, on: bool) -> Future[Any]:
        return self._recorded("suction", {"on": on}, self.twin.suction(on))

    def conveyor(self, mode: Belt) -> Future[Any]:
        return self._recorded("conveyor", {"mode": str(mode)}, self.twin.conveyor(mode))

    def raise_fault(self, code: str, details: dict[str, Any]) -> Future[Any]:
        return self._recorded("raise_fault", {"code": code, **details},
                              self.twin.raise_fault(code, details))

    def resolve_fault(self, code: str, how: str) -> Future[Any]:
        return self._recorded("resolve_fault", {"code": code, "how": how},
                              self.twin.resolve_fault(code, how))
