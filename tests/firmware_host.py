"""Test helper: a program of the firmware's tests (firmware/test/NAME.cpp) built with the
host's g++ from the firmware's portable core, and a way to run a script through it."""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable
from pathlib import Path

import pytest

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"


def host_program(folder: Path, name: str) -> Callable[[list[str]], list[str]]:
    """Build firmware/test/`name`.cpp with the core; returns run(lines) -> answer lines."""
    compiler = shutil.which("g++")
    if compiler is None:
        pytest.fail("g++ is needed to build the firmware's core for the host (apt-get "
                    "install g++)")
    binary = folder / name
    subprocess.run([compiler, "-std=c++17", "-O2", "-Wall", "-Wextra", "-Werror", "-o",
                    str(binary), str(FIRMWARE / "test" / f"{name}.cpp"),
                    *(str(p) for p in sorted((FIRMWARE / "core").glob("*.cpp")))], check=True)

    def run(lines: list[str]) -> list[str]:
        done = subprocess.run([str(binary)], input="\n".join(lines) + "\n", text=True,
                              capture_output=True, check=True, timeout=120)
        return done.stdout.splitlines()

    return run
