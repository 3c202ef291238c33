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


def firmware_elf() -> Path:
    """The firmware built for the board (firmware/build/armtwin.elf) and the simulated board
    beside it, by `make firmware` (Debian's avr toolchain and simavr, as `make test` installs);
    a missing toolchain is a failure, not a skip."""
    for tool in ("avr-gcc", "pkg-config"):
        if shutil.which(tool) is None:
            pytest.fail(f"{tool} is needed to build the firmware: `make firmware-deps`")
    done = subprocess.run(["make", "-s", "-C", str(FIRMWARE)], capture_output=True, text=True,
                          timeout=600)
    if done.returncode != 0:
        pytest.fail(f"make -C firmware failed:\n{done.stdout[-2000:]}\n{done.stderr[-2000:]}")
    return FIRMWARE / "build" / "armtwin.elf"
