"""Shared fixtures; every random number comes from a seeded generator passed in explicitly."""

import os

import numpy as np
import pytest
from hypothesis import settings

from sim.runtime import numeric_runtime

os.environ.setdefault("MPLBACKEND", "Agg")
settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)



@pytest.fixture(scope="session", autouse=True)
def resonance_runtime():
    """The numerics set up as the ``resonance`` command runs them (:mod:`sim.runtime`)."""
    with numeric_runtime():
        yield
