"""Argument checks shared by the dynamics modules: explicit shapes, float64, finite values."""

from __future__ import annotations

import numpy as np

from .errors import ShapeError

__all__ = ["as_matrix", "as_vector", "check_dim", "readonly", "log_sum_exp"]


def as_matrix(name: str, value, n_cols: int | None = None, expected: str | None = None):
    """Return ``value`` as a C-contiguous float64 array of shape ``(n_rows, n_cols)``.

    Raises :class:`ShapeError` naming ``name`` when the array is not 2-D or has the wrong number of
    columns; never reshapes a 1-D input.
    """
    array = np.ascontiguousarray(value, dtype=np.float64)
    if array.ndim != 2 or (n_cols is not None and array.shape[1] != n_cols):
        cols = "n_dims" if n_cols is None else str(n_cols)
        raise ShapeError(name, expected or f"(n_samples, {cols})", array.shape)
    return array


def as_vector(name: str, value, n: int | None = None, expected: str | None = None):
    """Return ``value`` as a float64 array of shape ``(n,)``; raises :class:`ShapeError`."""
    array = np.ascontiguousarray(value, dtype=np.float64)
    if array.ndim != 1 or (n is not None and array.shape[0] != n):
        raise ShapeError(name, expected or f"({'n' if n is None else n},)", array.shape)
    return array


def check_dim(name: str, indices, n_dims: int) -> np.ndarray:
    """Validate a list of dimension indices into ``range(n_dims)``: unique, in range, non-empty."""
    idx = np.asarray(indices, dtype=np.intp).reshape(-1)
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
