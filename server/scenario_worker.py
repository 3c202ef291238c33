"""The process one scenario run of the server's takes (server/scenarios.py starts it):
`python -m server.scenario_worker FILE OUT FOLDER SERVER_PID`.

It runs at the machine's lowest CPU priority (SCHED_IDLE, its threads too: the lockstep's
emulator, loop and cell), so the live twin's processes and the server's own, whatever their
policy, always come first: the run takes what they leave. It prints a line on stdout as each
piece is done ("3/20"), ends with the server that started it, and exits 0 once the report is
written (whatever its verdict), 2 when the scenario cannot run (the reason on stderr)."""

from __future__ import annotations

import os
import re
import sys
import threading
from pathlib import Path


def _progress(line: str) -> None:
    done = re.match(r"(\d+)/(\d+) pieces", line)
    if done:
        print(f"{done.group(1)}/{done.group(2)}", flush=True)


def main(argv: list[str]) -> int:
    path, out, folder, server_pid = Path(argv[0]), Path(argv[1]), Path(argv[2]), int(argv[3])
    # a policy is a thread's own: set before the imports start any (numpy's BLAS pool), and
    # inherited by every thread started since
    os.sched_setscheduler(0, os.SCHED_IDLE, os.sched_param(0))
    from twin.errors import ArmtwinError
    from twin.scenario import run

    from .offload import end_with

    threading.Thread(target=end_with, args=(server_pid,), daemon=True,
                     name="scenario-orphan-watch").start()
    try:
        run(path, out, _progress, folder=folder)
    except (ArmtwinError, OSError) as exc:
        print(f"{exc}", file=sys.stderr, flush=True)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
