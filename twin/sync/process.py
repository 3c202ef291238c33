"""The control loop in a process of its own.

Python threads share one interpreter lock: a planning request, a WebSocket fan-out or the
viser scene in the server's process would delay the loop's cycles by tens of milliseconds
(measured: a thread checking plans cut a 100 Hz loop to 73 Hz with 103 ms stalls). So the
server runs the loop here, in a child process that owns the serial link, the shadow, the
estimate and the recorder, and talks to it through pipes:

    requests  parent -> child   (id, command): a typed command (commands.py), answered by a
                                reply with the same id
    estop     parent -> child   a dedicated pipe and thread: the frame goes out at once
    events    child -> parent   snapshots (every cycle) and replies

`SyncProcess` has the same command API as `SyncLoop` (TwinCommands: the arguments are
validated and plans checked in the parent, in its own shadow); their Futures resolve in the
parent.
"""

from __future__ import annotations

import contextlib
import gc
import itertools
import multiprocessing
import signal
import sys
import threading
from concurrent.futures import Future, InvalidStateError
from dataclasses import dataclass
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

from ..arm.model import ArmModel
from ..errors import ArmtwinError, LinkDown, LinkTimeout
from ..layout import CellLayout
from ..priority import prefer_realtime
from .commands import Command, RanPlans, TwinCommands
from .loop import SyncLoop
from .settings import SyncSettings
from .snapshot import Snapshot, SnapshotSource

#: the request that ends the child
SHUTDOWN = "shutdown"

#: the child's thread switch interval, s: the loop thread waits at most this for the lock
SWITCH_INTERVAL = 0.0005
#: the child's scheduling priority: SCHED_FIFO priority (below the emulator's), else nice
LOOP_FIFO = 10
LOOP_NICE = -5


@dataclass(frozen=True)
class ProcessConfig:
    """What the child needs to build the loop (all picklable)."""

    model: ArmModel
    url: str
    baudrate: int
    settings: SyncSettings
    layout: CellLayout
    database: Path | None


class SyncProcess(TwinCommands, SnapshotSource):
    """A SyncLoop running in a child process; the same API, from the parent."""

    def __init__(self, config: ProcessConfig) -> None:
        self.config = config
        self.ran = RanPlans()  # the latest motions' plans, by motion id
        self.model = config.model
        self.layout = config.layout
        self.settings = config.settings
        context = multiprocessing.get_context("spawn")
        self._requests, child_requests = context.Pipe()
        child_events, self._events = context.Pipe()
        self._estop_pipe, child_estop = context.Pipe()
        self._process = context.Process(
            target=_serve, args=(config, child_requests, child_events, child_estop),
            name="armtwin-sync", daemon=True)
        self._ids = itertools.count(1)
        self._futures: dict[int, Future[Any]] = {}
        self._lock = threading.Lock()
        self._changed = threading.Condition()
        self._snapshot: Snapshot | None = None
        self._listeners = []
        self._reader: threading.Thread | None = None
        self._stopped = False

    def start(self) -> None:
        self._process.start()
        self._reader = threading.Thread(target=self._read, name="sync-events", daemon=True)
        self._reader.start()

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        with contextlib.suppress(ArmtwinError, TimeoutError, OSError):
            self._call(SHUTDOWN).result(10)
        self._estop_pipe.close()  # the child's e-stop thread ends with it (its loop is gone)
        self._process.join(timeout=10)
        if self._process.is_alive():
            self._process.kill()
            self._process.join()
        for connection in (self._requests, self._events):
            connection.close()

    @property
    def alive(self) -> bool:
        return self._process.is_alive()

    def _read(self) -> None:
        while True:
            try:
                kind, *payload = self._events.recv()
            except (EOFError, OSError):
                break
            if kind == "snapshot":
                self._published(payload[0])
            else:
                request, ok, value = payload
                with self._lock:
                    future = self._futures.pop(request, None)
                # a caller that gave up may have cancelled its future: never let that (or
                # anything) end the reader, which carries every snapshot
                if future is not None:
                    with contextlib.suppress(InvalidStateError):
                        if ok:
                            future.set_result(value)
                        else:
                            future.set_exception(value)
        with self._lock:  # the child is gone: nobody will answer
            for future in self._futures.values():
                if not future.done():
                    future.set_exception(LinkDown("the control loop's process ended",
                                                  reason="process ended"))
            self._futures.clear()

    def _call(self, command: Command | str) -> Future[Any]:
        future: Future[Any] = Future()
        request = next(self._ids)
        with self._lock:
            self._futures[request] = future
            try:
                self._requests.send((request, command))
            except (OSError, ValueError) as exc:
                self._futures.pop(request)
                future.set_exception(LinkDown(f"the control loop's process is gone: {exc}",
                                              reason="process ended"))
        return future

    def dispatch(self, command: Command) -> Future[Any]:
        """Send a command to the loop in the child."""
        future = self._call(command)
        self.ran.track(command, future)
        return future

    def estop(self, origin: str = "operator") -> None:
        """Straight to the child's e-stop thread, ahead of every request."""
        # with no process there are no setpoints either: the controller's watchdog stops
        with contextlib.suppress(OSError, ValueError):
            self._estop_pipe.send(origin)


def _serve(config: ProcessConfig, requests: Connection, events: Connection,
           estop: Connection) -> None:
    """The child: serve the loop until shutdown, then collect what it held before the
    interpreter ends. It was frozen out of the collector, and a frozen cycle is never
    collected, so the plans in it (ruckig's trajectories) were alive at exit, each named in a
    "nanobind: leaked" line on Ctrl-C."""
    try:
        _serve_loop(config, requests, events, estop)
    finally:
        gc.unfreeze()
        gc.collect()


def _serve_loop(config: ProcessConfig, requests: Connection, events: Connection,
                estop: Connection) -> None:
    """Build the link, recorder and loop; serve requests until shutdown."""
    from ..link.transport import SerialLink
    from ..record.store import Recorder

    # Ctrl-C in a terminal reaches the whole process group: the parent stops this process
    # in order (a KeyboardInterrupt here would only print a traceback)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    sys.setswitchinterval(SWITCH_INTERVAL)
    # a real-time loop: ahead of the API, the browser and the tests when allowed; its
    # threads (the loop, the link's reader, the requests) inherit it
    print(f"armtwin control loop: scheduling {prefer_realtime(LOOP_FIFO, LOOP_NICE)}",
          file=sys.stderr, flush=True)
    link = SerialLink(config.url, config.baudrate, clock=config.settings.clock)
    link.start()
    recorder = Recorder(config.database, clock=config.settings.clock) if config.database else None
    loop = SyncLoop(config.model, link, config.settings, recorder, config.layout)
    gc.collect()  # what exists now lives as long as the process: out of the full passes
    gc.freeze()
    loop.start()
    send_lock = threading.Lock()
    running = True

    def send(message: tuple[Any, ...]) -> None:
        with send_lock, contextlib.suppress(OSError, ValueError):
            events.send(message)

    def publish() -> None:
        seq = -1

        def newer(snapshot: Snapshot) -> bool:
            return snapshot.seq > seq

        while running:
            try:
                snapshot = loop.wait_for(newer, 0.5)
            except LinkTimeout:
                continue
            seq = snapshot.seq
            send(("snapshot", snapshot))

    def estops() -> None:
        while True:
            try:
                origin = estop.recv()
            except (EOFError, OSError):
                return
            loop.estop(origin)

    publisher = threading.Thread(target=publish, name="publish", daemon=True)
    publisher.start()
    stopper = threading.Thread(target=estops, name="estop", daemon=True)
    stopper.start()
    try:
        while True:
            try:
                request, command = requests.recv()
            except (EOFError, OSError):
                break
            if command == SHUTDOWN:
                send(("reply", request, True, None))
                break
            future = loop.dispatch(command)  # an unknown command fails its future

            def done(f: Future[Any], request: int = request) -> None:
                error = f.exception()
                send(("reply", request, error is None, f.result() if error is None else error))

            future.add_done_callback(done)
    finally:
        running = False
        loop.stop()
        link.close()
        if recorder is not None:
            recorder.close()
        publisher.join(1.0)
        stopper.join(1.0)  # (it ends with its pipe: the parent closes it once this is asked)
