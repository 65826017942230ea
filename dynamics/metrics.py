"""Accuracy metrics for learned dynamical systems, as the ds-opt LASA evaluation defines them.

* :func:`velocity_rmse` -- mean over samples of the per-sample RMS over dimensions,
  ``mean_n sqrt(mean_d (v_nd - f_nd)^2)`` (ds-opt ``rmse_error``; units of velocity).
* :func:`velocity_edot` -- ``mean_n |1 - cos(v_n, f_n)|`` (ds-opt ``edot_error``); samples where
  either velocity is (numerically) zero have no direction and are left out.
* :func:`dtw_distance` -- unnormalised dynamic time warping with Euclidean local cost, no window
  (the ``dtw(s, t)`` that ds-opt calls; units of position).
* :func:`swept_error_area` -- area swept between a reproduction, resampled by arc length to the
  demonstration's number of points, and the demonstration (2-D only; units of position squared).
* :func:`seds_error` -- the SEDS paper's combined error with ``r = 0.6``, ``q = 0.4``.

References: N. Figueroa and A. Billard, "A physically-consistent Bayesian non-parametric mixture
model for dynamical system learning", CoRL 2018; S. M. Khansari-Zadeh and A. Billard, IEEE T-RO
27(5), 2011, eq. (49).
"""

from __future__ import annotations

import numpy as np

from ._checks import as_matrix
from .errors import ShapeError

__all__ = ["velocity_rmse", "velocity_edot", "dtw_distance", "swept_error_area", "seds_error"]

#: Below this product of speeds ((units/s)^2) a velocity pair has no usable direction.
MIN_SPEED_PRODUCT = 1e-10


def _pair(V_true, V_pred):
    V_true = as_matrix("V_true", V_true)
    V_pred = as_matrix("V_pred", V_pred, V_true.shape[1])
    if V_pred.shape != V_true.shape:
        raise ShapeError("V_pred", str(V_true.shape), V_pred.shape)
    return V_true, V_pred


def velocity_rmse(V_true, V_pred) -> float:
    """``mean_n sqrt(mean_d (v_nd - f_nd)^2)`` for ``(n_samples, D)`` velocity arrays."""
    V_true, V_pred = _pair(V_true, V_pred)
    return float(np.sqrt(((V_true - V_pred) ** 2).mean(axis=1)).mean())


def _cosines(V_true, V_pred):
    norms = np.linalg.norm(V_true, axis=1) * np.linalg.norm(V_pred, axis=1)
    usable = norms > MIN_SPEED_PRODUCT
    return (V_true * V_pred).sum(axis=1)[usable] / norms[usable], usable


def velocity_edot(V_true, V_pred) -> float:
    """``mean_n |1 - cos(v_n, f_n)|`` over samples where both velocities are non-zero (0..2)."""
    V_true, V_pred = _pair(V_true, V_pred)
    cosines, usable = _cosines(V_true, V_pred)
    if not usable.any():
        return float("nan")
    return float(np.abs(1.0 - cosines).mean())


def seds_error(V_true, V_pred, r: float = 0.6, q: float = 0.4, eps: float = 1e-20) -> float:
    """The SEDS paper's error: ``mean_n sqrt(r (1 - cos_n)^2 + q ||v_n - f_n||^2 / (||v_n||^2
    + eps))``, with the true vector norms in both terms (dimensionless)."""
    V_true, V_pred = _pair(V_true, V_pred)
    speed_true = np.linalg.norm(V_true, axis=1)
    speed_pred = np.linalg.norm(V_pred, axis=1)
    cosine = (V_true * V_pred).sum(axis=1) / (speed_true * speed_pred + eps)
    relative = ((V_true - V_pred) ** 2).sum(axis=1) / (speed_true ** 2 + eps)
    return float(np.sqrt(r * (1.0 - cosine) ** 2 + q * relative).mean())


def dtw_distance(a, b) -> float:
    """Unnormalised DTW distance between trajectories ``a (n, D)`` and ``b (m, D)``.

    ``D(i, j) = ||a_i - b_j|| + min(D(i-1, j), D(i, j-1), D(i-1, j-1))``, ``D(0, 0) =
    ||a_0 - b_0||``; returns ``D(n-1, m-1)``. The recursion runs over anti-diagonals, each
    vectorised, so the cost is ``O(n m)`` arithmetic in ``n + m`` numpy steps.
    """
    a = as_matrix("a", a)
    b = as_matrix("b", b, a.shape[1])
    n, m = a.shape[0], b.shape[0]
    if n == 0 or m == 0:
        raise ShapeError("a, b", "at least one sample each", (n, m))
    cost = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(axis=2))
    # acc[i + 1, j + 1] holds D(i, j); the padded border is +inf except acc[0, 0] = 0.
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for diag in range(n + m - 1):
        i = np.arange(max(0, diag - m + 1), min(n, diag + 1))
        j = diag - i
        best = np.minimum(np.minimum(acc[i, j + 1], acc[i + 1, j]), acc[i, j])
        acc[i + 1, j + 1] = cost[i, j] + best
    return float(acc[n, m])


def _resample_by_arc_length(path: np.ndarray, n_points: int) -> np.ndarray:
    seg = np.linalg.norm(np.diff(path, axis=0), axis=1)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    if arc[-1] <= 0.0:
        return np.repeat(path[:1], n_points, axis=0)
    keep = np.concatenate([[True], seg > 0.0])
    targets = arc[-1] * np.arange(n_points) / max(n_points - 1, 1)
    return np.stack([np.interp(targets, arc[keep], path[keep, d])
                     for d in range(path.shape[1])], axis=1)


def _shoelace(*points):
    """Absolute area of the polygon through ``points`` (each (n, 2)), vectorised over n."""
    area = np.zeros(points[0].shape[0])
    for p, q in zip(points, points[1:] + points[:1], strict=True):
        area += p[:, 0] * q[:, 1] - q[:, 0] * p[:, 1]
    return 0.5 * np.abs(area)


def swept_error_area(reproduction, demonstration) -> float:
    """Area swept between a 2-D reproduction and a demonstration (units^2).

    The reproduction is resampled to the demonstration's ``m`` points, equally spaced in arc
    length; the error is the sum over ``i`` of the area of the convex hull of
    ``{r_i, r_{i+1}, d_{i+1}, d_i}``. For four points that hull is the largest of the three
    quadrilaterals through them and the four triangles they span.
    """
    demo = as_matrix("demonstration", demonstration, 2)
    repro = _resample_by_arc_length(as_matrix("reproduction", reproduction, 2), demo.shape[0])
    p, q, r, s = repro[:-1], repro[1:], demo[1:], demo[:-1]
    candidates = [_shoelace(p, q, r, s), _shoelace(p, r, q, s), _shoelace(p, q, s, r),
                  _shoelace(p, q, r), _shoelace(p, q, s), _shoelace(p, r, s), _shoelace(q, r, s)]
    return float(np.max(candidates, axis=0).sum())
