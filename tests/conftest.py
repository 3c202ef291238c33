"""Shared fixtures: the arm model from urdf/, random configurations inside its limits, a
small real filesystem to fill up, and a module's MQTT broker (Debian's mosquitto)."""

from __future__ import annotations

import contextlib
import os
import subprocess
from pathlib import Path

import numpy as np
import pytest
from hypothesis import settings

from twin.arm.model import ArmModel
from twin.description import load_model

from .broker import Broker

# the same examples on every run (CI included): a property test that fails, fails every time
settings.register_profile("armtwin", derandomize=True, deadline=None)
settings.load_profile("armtwin")


@pytest.fixture(scope="session")
def model() -> ArmModel:
    return load_model()


@pytest.fixture
def random_q(model: ArmModel):
    """rng-seeded (N, 4) configurations uniformly inside the joint limits."""

    def draw(n: int, seed: int = 0) -> np.ndarray:
        return np.random.default_rng(seed).uniform(model.limits.lower, model.limits.upper, (n, 4))

    return draw


@pytest.fixture
def small_disk(tmp_path):
    """A real 4 MB tmpfs and a way to fill it up and free it again (mounting needs root, as
    CI runs; elsewhere the test is skipped with the reason)."""
    mount = tmp_path / "disk"
    mount.mkdir()
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mount)],
                          capture_output=True, text=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.strip()}")
    yield Disk(mount)
    subprocess.run(["umount", "-l", str(mount)], check=False)


class Disk:
    """A small filesystem: `fill()` leaves no free block, `free()` gives the space back."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.filler = path / "filler"

    def fill(self) -> None:
        fd = os.open(self.filler, os.O_WRONLY | os.O_CREAT | os.O_APPEND)
        try:
            with contextlib.suppress(OSError):  # ENOSPC: full
                while True:
                    os.write(fd, b"\xff" * 4096)
        finally:
            os.close(fd)

    def free(self) -> None:
        self.filler.unlink(missing_ok=True)


@pytest.fixture(scope="module")
def broker(tmp_path_factory):
    """mosquitto with armtwin's test users for one test module, stopped after it."""
    broker = Broker(tmp_path_factory.mktemp("broker"))
    yield broker
    broker.stop()
