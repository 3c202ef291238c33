"""Heavy request work in a process of its own: planning, and sampling and encoding stored
plans (a page of 10,000 samples, a CSV chunk).

In the server's process such work holds the interpreter lock in long C calls (pydantic's
validation and JSON encoding of 160,000 floats held it for up to 240 ms): the event loop that
serves stop and e-stop waited that long. Here the event loop only awaits the result and
writes the bytes. One worker: heavy requests queue behind each other instead of taking
the machine from the emulator and the control loop.
"""

from __future__ import annotations

import asyncio
import json
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any, TypeVar

import numpy as np

from twin.arm.line import plan_line
from twin.arm.model import ArmModel
from twin.arm.trajectory import JointTrajectory, plan_joint

T = TypeVar("T")
#: how often a worker checks that the server that started it is still its parent (s)
PARENT_CHECK_S = 0.5


class Offload:
    """A pool of one worker process (spawned, so it shares nothing with the server)."""

    def __init__(self, workers: int = 1) -> None:
        self._pool = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                         initializer=_worker_start, initargs=(os.getpid(),))
        self._pool.submit(_ready).result(60)  # imports done before the first request

    async def run(self, function: Callable[..., T], *args: Any) -> T:
        return await asyncio.wrap_future(self._pool.submit(function, *args))

    def close(self) -> None:
        self._pool.shutdown(cancel_futures=True)


def _ready() -> bool:
    return True


def _worker_start(server_pid: int) -> None:
    """Ctrl-C reaches the whole process group: the server shuts the pool down itself. A
    server killed outright (kill -9) cannot: the worker, which holds its own end of the
    pool's queues and so never reads their end, watches its parent and ends with it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    threading.Thread(target=end_with, args=(server_pid,), name="offload-orphan-watch",
                     daemon=True).start()


def end_with(server_pid: int) -> None:
    """End this process (a worker) once the server `server_pid` is no longer its parent."""
    while os.getppid() == server_pid:
        time.sleep(PARENT_CHECK_S)
    os._exit(1)


def plan(model: ArmModel, kind: str, start: np.ndarray, goal: np.ndarray, options: dict[str, Any]
         ) -> JointTrajectory:
    """A joint plan between joint vectors, or a line between points (options: profile or
    timing, pitch, duration, near, dt): what POST /trajectories asks for."""
    if kind == "joint":
        return plan_joint(model, start, goal, options["profile"], options["duration"])
    return plan_line(model, start, goal, options["pitch"], options["timing"],
                     options["duration"], near=options["near"], dt=options["dt"])


def page_json(trajectory: JointTrajectory, dt: float, first: int, count: int,
              summary: dict[str, Any]) -> bytes:
    """A stored plan's detail with samples [first, first + count) as JSON bytes."""
    s = trajectory.sample(dt, first, count)
    data = {"t": s.t.tolist(), "q": s.q.tolist(), "qd": s.qd.tolist(), "qdd": s.qdd.tolist(),
            "tool": s.tool.tolist(), "pitch": s.pitch.tolist()}
    return json.dumps({**summary, "offset": first, "data": data}, allow_nan=False).encode()


def csv_chunk(trajectory: JointTrajectory, dt: float, first: int, count: int) -> bytes:
    """Samples [first, first + count) as CSV lines, with the header for the first chunk."""
    return trajectory.sample(dt, first, count).to_csv(first == 0).encode()
