"""Shared fixtures; every random number comes from a seeded generator passed in explicitly."""

import os

import numpy as np
import pytest
from hypothesis import settings

os.environ.setdefault("MPLBACKEND", "Agg")
settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
settings.load_profile("ci")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


from _support import SMALL, TEST_SUBJECTS  # noqa: E402


@pytest.fixture(scope="session")
def dataset():
    from sim.commands.demo import SHIPPED_DATASET
    from sim.data.recordings import read_dataset

    return read_dataset(SHIPPED_DATASET)


@pytest.fixture(scope="session")
def trained_model(dataset):
    """The default training on the shipped training split (test dyads held out): ~1 min,
    shared by every module that asks for it."""
    from intent.training import train_handover_model
    from sim.data.recordings import split_by_subject

    train, _ = split_by_subject(dataset, TEST_SUBJECTS)
    model, _ = train_handover_model(train.trials, np.random.default_rng(0))
    return model


@pytest.fixture(scope="session")
def small_model(dataset):
    """Trained on 4 training dyads (the test dyads held out), small K: a few seconds."""
    from intent.training import train_handover_model
    from sim.data.recordings import split_by_subject

    train, _ = split_by_subject(dataset, TEST_SUBJECTS)
    subset = [tr for tr in train.trials if tr.subject in ("dyad01", "dyad02", "dyad03", "dyad04")]
    model, _ = train_handover_model(subset, np.random.default_rng(0), SMALL,
                                    provenance={"seed": 0})
    return model
