"""Argument checks shared by the dynamics modules: explicit shapes, float64, finite values.

Arrays and numbers are taken only if they are real numbers already: strings, booleans and
complex values are refused rather than converted (``np.asarray(["1"], float)`` parses strings
and complex-to-float conversion drops the imaginary part), because these checks also guard what
is read from model files.
"""

from __future__ import annotations

import math
import numbers

import numpy as np

from .errors import ShapeError

__all__ = ["as_matrix", "as_vector", "check_dim", "real_array", "finite_number", "finite_point",
           "count", "readonly", "log_sum_exp"]


def real_array(name: str, value) -> np.ndarray:
    """``value`` as a float64 array, refusing anything that is not real numbers (ValueError)."""
    array = np.asarray(value)
    if array.dtype.kind not in "fiu":
        raise ValueError(f"{name} must be real numbers, got {array.dtype} values")
    return array.astype(np.float64, copy=False)


def finite_number(name: str, value, low: float = -math.inf, high: float = math.inf, *,
                  low_open: bool = False, high_open: bool = False) -> float:
    """``value`` as a finite float within ``[low, high]`` (an open end with ``*_open``).

    Raises ValueError for NaN, infinities, out-of-range values, booleans and non-numbers
    (strings are not parsed).
    """
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    value = float(value)
    below = value <= low if low_open else value < low
    above = value >= high if high_open else value > high
    if not math.isfinite(value) or below or above:
        bounds = f"{'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
        raise ValueError(f"{name} must be finite and in {bounds}, got {value!r}")
    return value


def count(name: str, value, low: int = 0) -> int:
    """``value`` as an int ``>= low``; floats (even integral ones), booleans and strings are
    refused, so that a fractional count is never truncated."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral) or value < low:
        raise ValueError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def as_matrix(name: str, value, n_cols: int | None = None, expected: str | None = None):
    """Return ``value`` as a C-contiguous float64 array of shape ``(n_rows, n_cols)``.

    Raises :class:`ShapeError` naming ``name`` when the array is not 2-D or has the wrong number of
    columns; never reshapes a 1-D input.
    """
    array = np.ascontiguousarray(real_array(name, value))
    if array.ndim != 2 or (n_cols is not None and array.shape[1] != n_cols):
        cols = "n_dims" if n_cols is None else str(n_cols)
        raise ShapeError(name, expected or f"(n_samples, {cols})", array.shape)
    return array


def as_vector(name: str, value, n: int | None = None, expected: str | None = None):
    """Return ``value`` as a float64 array of shape ``(n,)``; raises :class:`ShapeError`."""
    array = np.ascontiguousarray(real_array(name, value))
    if array.ndim != 1 or (n is not None and array.shape[0] != n):
        raise ShapeError(name, expected or f"({'n' if n is None else n},)", array.shape)
    return array


def finite_point(name: str, value, n: int | None = None) -> np.ndarray:
    """A read-only finite float64 copy of a point ``(n,)``: ShapeError for a wrong shape,
    ValueError for NaN or infinities."""
    point = as_vector(name, value, n)
    if not np.all(np.isfinite(point)):
        raise ValueError(f"{name} must be finite, got {point.tolist()}")
    return readonly(point)


def check_dim(name: str, indices, n_dims: int) -> np.ndarray:
    """Validate a list of dimension indices into ``range(n_dims)``: integers (a fractional
    index is refused, not truncated), unique, in range, non-empty; one index or a flat list
    (a nested list is refused, not flattened)."""
    values = np.asarray(indices)
    if values.ndim > 1:
        raise ValueError(f"{name}: expected a flat list of indices, got shape {values.shape}")
    values = values.reshape(-1)
    if values.dtype.kind not in "iu" and not (
            values.dtype.kind == "f" and np.all(np.isfinite(values))
            and np.all(values == np.round(values))):
        raise ValueError(f"{name}: expected integer indices, got {values.tolist()}")
    idx = values.astype(np.intp)
    if idx.size == 0 or len(set(idx.tolist())) != idx.size or idx.min() < 0 or idx.max() >= n_dims:
        raise ValueError(f"{name}: expected unique indices in [0, {n_dims}), got {idx.tolist()}")
    return idx


def readonly(value, dtype=np.float64) -> np.ndarray:
    """A read-only copy of ``value`` as ``dtype``: what frozen parameter records hold."""
    array = np.array(value, dtype=dtype, copy=True)
    array.setflags(write=False)
    return array


def log_sum_exp(values: np.ndarray) -> float:
    """``log sum exp(values)`` of a 1-D array, shifted by its max (``-inf`` if all are).

    The single-query paths use this instead of ``scipy.special.logsumexp``, whose per-call
    overhead (about 100 us) dominated a 30 us GMR query.
    """
    peak = values.max()
    if not np.isfinite(peak):
        return float(peak)
    return float(peak + np.log(np.exp(values - peak).sum()))
