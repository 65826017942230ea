"""The package's exception hierarchy, shared by ``dynamics``, ``intent`` and ``sim``.

Every error carries the offending values as attributes so that callers (and the command line,
which turns any :class:`MotorResonanceError` into a one-line message and exit code 2) can report
them without parsing the message. Every error pickles with its attributes (``__reduce__``), so
that one raised in a worker process reaches the caller as it was raised.
"""

from __future__ import annotations

__all__ = [
    "MotorResonanceError",
    "ShapeError",
    "NotFittedError",
    "StabilityError",
    "ModelFileError",
    "DataError",
    "ConvergenceError",
    "OutputError",
]


class MotorResonanceError(Exception):
    """Base class of every error this project raises on purpose."""


class ShapeError(MotorResonanceError, ValueError):
    """An array argument has the wrong shape.

    Attributes
    ----------
    name : str
        The argument's name.
    expected : str
        The expected shape, e.g. ``"(n_samples, 2)"``.
    actual : tuple of int
        The shape that was passed.
    """

    def __init__(self, name: str, expected: str, actual: tuple[int, ...]):
        self.name, self.expected, self.actual = name, expected, tuple(actual)
        super().__init__(f"{name}: expected shape {expected}, got {self.actual}")

    def __reduce__(self):
        return type(self), (self.name, self.expected, self.actual)


class NotFittedError(MotorResonanceError, RuntimeError):
    """An estimator method that needs ``fit`` was called before it."""

    def __init__(self, estimator: object):
        self.estimator_name = (estimator if isinstance(estimator, str)
                               else type(estimator).__name__)
        super().__init__(f"this {self.estimator_name} is not fitted yet: call fit(...) first")

    def __reduce__(self):
        return type(self), (self.estimator_name,)


class StabilityError(MotorResonanceError, ValueError):
    """Dynamical-system parameters that violate the global-stability conditions.

    Attributes
    ----------
    max_eigenvalue : float
        The largest eigenvalue of any ``A_k + A_k^T`` (must be negative).
    """

    def __init__(self, message: str, max_eigenvalue: float):
        self.message, self.max_eigenvalue = message, float(max_eigenvalue)
        super().__init__(message)

    def __reduce__(self):
        return type(self), (self.message, self.max_eigenvalue)


class ModelFileError(MotorResonanceError, ValueError):
    """A model file that is missing, malformed, of an unknown kind or version, or invalid."""

    def __init__(self, path: object, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self):
        return type(self), (self.path, self.reason)


class DataError(MotorResonanceError, ValueError):
    """Malformed input data (a recording, a manifest, a dataset), located to file, line, field.

    Attributes
    ----------
    path : str or None
        The file.
    line : int or None
        1-based line number in that file.
    field : str or None
        The column or field name.
    """

    def __init__(self, reason: str, path: object = None, line: int | None = None,
                 field: str | None = None):
        self.reason, self.line, self.field = reason, line, field
        self.path = None if path is None else str(path)
        where = []
        if self.path is not None:
            where.append(self.path)
        if line is not None:
            where.append(f"line {line}")
        if field is not None:
            where.append(f"field '{field}'")
        super().__init__(f"{', '.join(where)}: {reason}" if where else reason)

    def __reduce__(self):
        return type(self), (self.reason, self.path, self.line, self.field)


class ConvergenceError(MotorResonanceError, RuntimeError):
    """An iterative fit that could not produce a valid result (e.g. too few samples for K)."""


class OutputError(MotorResonanceError):
    """An output path that cannot be written (a folder where a file is wanted, a file where a
    folder is wanted, no permission), found before any work is done.

    Attributes
    ----------
    path : str
    reason : str
    """

    def __init__(self, path: object, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{self.path}: {reason}")

    def __reduce__(self):
        return type(self), (self.path, self.reason)
