"""dynamics.errors: every error crosses a process boundary as it was raised (a spawned worker
raises it, the parent catches it: what the training, cv and replay workers do)."""

import multiprocessing
from concurrent.futures import ProcessPoolExecutor

import pytest

from dynamics.errors import (
    ConvergenceError,
    DataError,
    ModelFileError,
    NotFittedError,
    OutputError,
    ShapeError,
    StabilityError,
)


def _raise(error):
    raise error


@pytest.fixture(scope="module")
def worker():
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        yield pool


@pytest.mark.parametrize("error, attributes", [
    (ShapeError("X", "(n, 3)", (4, 2)), {"name": "X", "expected": "(n, 3)", "actual": (4, 2)}),
    (NotFittedError(object()), {"estimator_name": "object"}),
    (StabilityError("unstable", 0.5), {"max_eigenvalue": 0.5}),
    (ModelFileError("m.npz", "bad"), {"path": "m.npz", "reason": "bad"}),
    (DataError("no samples", path="a.csv", line=3, field="t"),
     {"path": "a.csv", "line": 3, "field": "t", "reason": "no samples"}),
    (ConvergenceError("too few samples"), {}),
    (OutputError("out", "not a folder"), {"path": "out", "reason": "not a folder"}),
])
def test_errors_cross_a_process_with_their_message_and_attributes(worker, error, attributes):
    with pytest.raises(type(error)) as caught:
        worker.submit(_raise, error).result()
    copy = caught.value
    assert type(copy) is type(error) and str(copy) == str(error)
    assert {name: getattr(copy, name) for name in attributes} == attributes
