"""Shared fixtures: the arm model from urdf/ and random configurations inside its limits."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import settings

from twin.description import load_model
from twin.model import ArmModel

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
