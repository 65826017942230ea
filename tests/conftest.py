"""Shared fixtures; every random number comes from a seeded generator passed in explicitly."""

import fcntl
import os

import numpy as np
import pytest
from hypothesis import settings

from sim.runtime import numeric_runtime

os.environ.setdefault("MPLBACKEND", "Agg")
# ``ci`` (make test): a few minutes, the same examples every run. ``robustness`` (make
# robustness, HYPOTHESIS_PROFILE=robustness): ten times the examples, new ones every run (a
# failure found is replayed from .hypothesis/ until fixed, then kept as an @example).
settings.register_profile("ci", deadline=None, max_examples=60, derandomize=True)
settings.register_profile("robustness", deadline=None, max_examples=600, derandomize=False,
                          print_blob=True)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


@pytest.fixture(scope="session", autouse=True)
def resonance_runtime():
    """The numerics set up as the ``resonance`` command runs them (:mod:`sim.runtime`)."""
    with numeric_runtime():
        yield


from _support import SMALL, TEST_SUBJECTS  # noqa: E402


@pytest.fixture(scope="session")
def dataset():
    from sim.commands.demo import SHIPPED_DATASET
    from sim.data.recordings import read_dataset

    return read_dataset(SHIPPED_DATASET)


def _train_on_the_training_split(dataset):
    from intent.training import train_handover_model
    from sim.commands.workers import available_cores, worker_pool
    from sim.data.recordings import split_by_subject

    train, _ = split_by_subject(dataset, TEST_SUBJECTS)
    with worker_pool(available_cores()) as pool:
        model, _ = train_handover_model(train.trials, np.random.default_rng(0), executor=pool)
    return model


@pytest.fixture(scope="session")
def trained_model(dataset, tmp_path_factory, worker_id):
    """The default training on the shipped training split (test dyads held out), on every core
    as ``resonance train`` runs it: ~30 s, once per run. Under pytest-xdist the first worker
    to ask trains it and saves it in the run's shared temporary folder, under a lock; the
    others load that file (a model file gives the same pipeline,
    ``tests/test_intent.py::test_bundle_round_trip_gives_the_same_pipeline``)."""
    from intent.bundle import load_handover_model, save_handover_model

    if worker_id == "master":
        return _train_on_the_training_split(dataset)
    shared = tmp_path_factory.getbasetemp().parent / "trained_model.npz"
    with open(shared.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not shared.is_file():
            save_handover_model(shared, _train_on_the_training_split(dataset))
    return load_handover_model(shared)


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
