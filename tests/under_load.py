"""`make test`'s two runs (the lockstep half two at a time, then the rest one at a time) with
the machine busy: two busy-loop processes beside them, as another job on a shared controller
PC would be. Each busy loop ends by itself after --limit seconds (and when this runner ends).
A test that waits for work the product runs at a low CPU priority (a scenario at SCHED_IDLE)
is marked `background` and left out: beside the busy loops it barely progresses, by design.

Run: `make test-load`, or `.venv/bin/python tests/under_load.py [pytest args]` for one run of
the given tests only (`tests/test_cell.py -m "not background"`).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
#: `make test`'s runs, each without the `background` tests
RUNS = [["-m", "lockstep and not background", "-n", "2", "--durations=10"],
        ["-m", "not lockstep and not background", "--durations=15"]]
BUSY = "import time\nend = time.monotonic() + {limit}\nwhile time.monotonic() < end:\n    pass\n"


def busy_loops(count: int, limit: float) -> list[subprocess.Popen[bytes]]:
    """`count` busy-loop processes, each ending by itself after `limit` s (kill them sooner)."""
    return [subprocess.Popen([sys.executable, "-c", BUSY.format(limit=limit)])
            for _ in range(count)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--busy", type=int, default=2, help="busy-loop processes (2)")
    parser.add_argument("--limit", type=float, default=5400.0,
                        help="seconds after which each busy loop stops by itself (5400)")
    args, pytest_args = parser.parse_known_args()
    loops = busy_loops(args.busy, args.limit)
    failed = 0
    try:
        for run in [pytest_args] if pytest_args else RUNS:
            started = time.monotonic()
            code = subprocess.call([sys.executable, "-m", "pytest", "-q", *run], cwd=ROOT)
            print(f"under load: pytest {' '.join(run)}: exit {code} in "
                  f"{time.monotonic() - started:.0f} s", flush=True)
            failed = failed or code
        return failed
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()


if __name__ == "__main__":
    sys.exit(main())
