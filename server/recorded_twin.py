"""The twin as the cell sees it, with each command it gives recorded once, as JSON, with the
source "cell" (the API records its own callers' commands, each under the caller's name)."""

from __future__ import annotations

from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

from twin.record.store import Recorder
from twin.sync.commands import Command, TwinCommands
from twin.sync.process import SyncProcess
from twin.sync.snapshot import MotionStatus, Snapshot


class RecordedTwin(TwinCommands):
    """The twin's command API (validated and checked here, in the caller's thread) with
    every command recorded when its outcome is known; snapshots read through."""

    def __init__(self, twin: SyncProcess, recorder: Recorder, source: str = "cell") -> None:
        self.twin = twin
        self.recorder = recorder
        self.source = source
        self.model = twin.model
        self.layout = twin.layout
        self.settings = twin.settings

    def dispatch(self, command: Command) -> Future[Any]:
        def done(f: Future[Any]) -> None:
            error = f.exception()
            result = f"error: {error}" if error is not None else str(f.result())
            self.recorder.command(command.name, self.source, command.params(), result)

        future = self.twin.dispatch(command)
        future.add_done_callback(done)
        return future

    def snapshot(self) -> Snapshot | None:
        return self.twin.snapshot()

    def wait_for(self, predicate: Callable[[Snapshot], bool], timeout: float) -> Snapshot:
        return self.twin.wait_for(predicate, timeout)

    def wait_motion(self, motion_id: int, timeout: float) -> MotionStatus:
        return self.twin.wait_motion(motion_id, timeout)
