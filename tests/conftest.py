"""Shared fixtures; every random number comes from a seeded generator passed in explicitly."""

import os

import numpy as np
import pytest
from hypothesis import settings
from threadpoolctl import threadpool_limits

os.environ.setdefault("MPLBACKEND", "Agg")
settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)



@pytest.fixture(scope="session", autouse=True)
def one_blas_thread():
    """BLAS on one thread, as the ``resonance`` command runs it (see :mod:`sim.cli`)."""
    with threadpool_limits(limits=1, user_api="blas"):
        yield
