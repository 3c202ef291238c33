"""The end-to-end tests (server, cell over REST, dashboard, cell, the link to the emulator, the
cell on the firmware's simulated chip) with the machine busy: two busy-loop processes beside
them, as another job on a shared controller PC would be. Each busy loop ends by itself after
--limit seconds (and when this runner ends).

Run: `make test-load` (or `.venv/bin/python tests/under_load.py [pytest args]`).
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
END_TO_END = ["tests/test_server.py", "tests/test_server_cell.py", "tests/test_dashboard.py",
              "tests/test_dashboard_offline.py", "tests/test_cell.py", "tests/test_emulator.py",
              "tests/test_firmware_cell.py"]
BUSY = "import time\nend = time.monotonic() + {limit}\nwhile time.monotonic() < end:\n    pass\n"


def busy_loops(count: int, limit: float) -> list[subprocess.Popen[bytes]]:
    """`count` busy-loop processes, each ending by itself after `limit` s (kill them sooner)."""
    return [subprocess.Popen([sys.executable, "-c", BUSY.format(limit=limit)])
            for _ in range(count)]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--busy", type=int, default=2, help="busy-loop processes (2)")
    parser.add_argument("--limit", type=float, default=3600.0,
                        help="seconds after which each busy loop stops by itself (3600)")
    args, pytest_args = parser.parse_known_args()
    loops = busy_loops(args.busy, args.limit)
    try:
        # (a scenario run is SCHED_IDLE: beside the busy loops it waits; marked background)
        return subprocess.call([sys.executable, "-m", "pytest", "-q",
                                *(pytest_args or [*END_TO_END, "-m", "not background"])],
                               cwd=ROOT)
    finally:
        for loop in loops:
            loop.kill()
            loop.wait()


if __name__ == "__main__":
    sys.exit(main())
