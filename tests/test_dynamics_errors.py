"""dynamics.errors: every error crosses a process boundary (pickles) as it was raised."""

import pickle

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
def test_errors_pickle_with_their_message_and_attributes(error, attributes):
    copy = pickle.loads(pickle.dumps(error))
    assert type(copy) is type(error) and str(copy) == str(error)
    assert {name: getattr(copy, name) for name in attributes} == attributes
