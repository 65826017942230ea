"""A 3-D kinematic Kalman filter for a streamed wrist marker, with outlier gating, re-initialisation
and gap handling, its offline Rauch-Tung-Striebel smoother, and noise parameters fitted from data.

Model (per axis, the three axes independent): a constant-acceleration state ``x = [p, v, a]``
(m, m/s, m/s^2) driven by continuous white-noise jerk of spectral density ``q = accel_sd**2``
(m^2/s^5), i.e. a Wiener-process acceleration. Over a step of ``dt`` seconds, taken from each
sample's own timestamp,

    F = [[1, dt, dt^2/2], [0, 1, dt], [0, 0, 1]],
    Q = q [[dt^5/20, dt^4/8, dt^3/6], [dt^4/8, dt^3/3, dt^2/2], [dt^3/6, dt^2/2, dt]],

and a sample measures the position with white noise of sd ``measurement_sd`` (m) per axis,
``z = H x + r``, ``H = [I, 0, 0]``, ``R = measurement_sd**2 I`` (Bar-Shalom, Li & Kirubarajan
2001, sec. 6.2.3). The state is stored by derivative: ``x = [p (3), v (3), a (3)]``.

The three axes share ``F``, ``Q``, ``H`` and ``R`` and every (re-)initialisation treats them
alike, so the 9 x 9 covariance is always ``kron(P_axis, I_3)``: the axes never correlate and
one axis's 3 x 3 covariance ``P_axis`` of ``[p, v, a]`` is the whole of it. The filter stores
and updates only ``P_axis``, with the textbook equations written out on its six distinct
entries in plain floats (a step costs about a quarter of the 9 x 9 matrix form's, which the
tests check it against).

Constant acceleration was chosen over constant velocity by measurement: on the noise-free truth
of the shipped synthetic dataset, with each model's noise fitted by :func:`fit_kalman_config`,
its causal velocity error during motion is lower (median over trials of the RMSE, 0.046 vs
0.057 m/s; 95th percentile 0.106 vs 0.113 m/s), its smoothed one much lower (0.014 vs
0.022 m/s), and over whole trials they are on a par (0.042 vs 0.045 m/s).

Notation (only inside the functions implementing the equations): ``F, Q, H, R, P, S`` as above,
``y = z - H x_pred`` the innovation, ``S = H P_pred H^T + R`` its covariance and
``d2 = y^T S^-1 y`` its squared Mahalanobis distance.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import NamedTuple

import numpy as np
from filterpy.kalman import rts_smoother
from scipy.optimize import minimize_scalar

from dynamics._checks import as_matrix, as_vector, count, finite_number, readonly
from dynamics.errors import DataError, ShapeError

__all__ = [
    "EVENTS",
    "KalmanConfig",
    "KalmanState",
    "KalmanOutput",
    "FilteredTrack",
    "kalman_initial_state",
    "kalman_step",
    "filter_track",
    "rts_smooth",
    "smooth_filtered",
    "estimate_measurement_sd",
    "fit_kalman_config",
]

#: What one :func:`kalman_step` did with its sample.
EVENTS = ("init", "update", "predict", "outlier", "reinit", "reset", "duplicate", "restart")
N_DIMS = 3
N_STATE = 3 * N_DIMS
_I3 = readonly(np.eye(N_DIMS))
_VELOCITY = slice(N_DIMS, 2 * N_DIMS)
#: Sum of squared coefficients of the third difference ``z[k+3] - 3 z[k+2] + 3 z[k+1] - z[k]``.
_THIRD_DIFFERENCE_GAIN = 20.0
#: Consecutive samples count as uniformly spaced when their intervals agree within this fraction.
_UNIFORM_TOLERANCE = 0.1
#: Percentile over tracks of their measurement-sd estimates that the filter is sized for.
_MEASUREMENT_SD_PERCENTILE = 90.0
#: ``log(2 pi)``, of every innovation's log-likelihood.
_LOG_2PI = math.log(2.0 * math.pi)
#: Search interval of ``log10(accel_sd)`` (accel_sd in m/s^3 sqrt(s)) for the likelihood fit.
_LOG10_ACCEL_SD_BOUNDS = (-1.0, 3.0)


#: Upper bounds of the settings (SI units): anything beyond is not a wrist filter.
_BOUNDS = {"accel_sd": 1e4, "measurement_sd": 0.5, "gate_chi2": 1e6, "max_gap_s": 10.0,
           "init_velocity_sd": 100.0, "init_accel_sd": 1e4, "clock_back_tolerance_s": 1.0}


@dataclass(frozen=True, eq=False)
class KalmanConfig:
    """Noise model and robustness settings of the wrist filter.

    Parameters
    ----------
    accel_sd : float
        Process-noise scale of the acceleration state: the square root of the spectral density
        of the white-noise jerk that drives it, ``sqrt(q)`` (m/s^3 sqrt(s)); the acceleration
        random-walks by ``accel_sd * sqrt(dt)`` (m/s^2) in ``dt`` seconds. Fitted by
        :func:`fit_kalman_config`.
    measurement_sd : float
        Marker noise sd per axis (m); fitted by :func:`fit_kalman_config`.
    gate_chi2 : float
        Gate on the squared Mahalanobis distance of the innovation; the default is the 0.999
        quantile of chi-square with 3 degrees of freedom.
    max_rejections : int
        Consecutive gated-out samples tolerated (a marker swap or a ghost); the next one
        re-initialises the filter at its measurement (the marker really moved).
    max_gap_s : float
        A measurement more than this (s) after the last accepted one resets the filter at it.
    clock_back_tolerance_s : float
        A sample up to this much (s) before the state's time is dropped as late or duplicated;
        one further back means the sender's clock restarted or jumped back, and restarts the
        filter at it (the pipeline then resets the gate).
    max_dropped_in_row : int
        Consecutive dropped samples after which the next one restarts the filter at its own
        time: a stream that keeps arriving but never moves forward in time is not trusted.
    init_velocity_sd : float
        Velocity sd (m/s) per axis of a state initialised from a single measurement.
    init_accel_sd : float
        Acceleration sd (m/s^2) per axis of a freshly initialised state; human reaches peak
        at a few m/s^2.

    Raises
    ------
    ValueError
        A value that is not a finite number in ``(0, bound]`` (the bounds are in ``_BOUNDS``),
        or a count that is not an integer >= 1.
    """

    accel_sd: float
    measurement_sd: float
    gate_chi2: float = 16.27
    max_rejections: int = 6
    max_gap_s: float = 0.5
    init_velocity_sd: float = 1.0
    init_accel_sd: float = 10.0
    clock_back_tolerance_s: float = 0.05
    max_dropped_in_row: int = 10

    def __post_init__(self):
        for name, bound in _BOUNDS.items():
            object.__setattr__(self, name, finite_number(name, getattr(self, name), 0.0, bound,
                                                         low_open=True))
        for name in ("max_rejections", "max_dropped_in_row"):
            object.__setattr__(self, name, count(name, getattr(self, name), 1))


@dataclass(frozen=True, eq=False)
class KalmanState:
    """The filter's complete streaming state; :func:`kalman_step` returns a new one.

    Parameters
    ----------
    x : ndarray, shape (9,)
        ``[p (3), v (3), a (3)]``: position (m), velocity (m/s), acceleration (m/s^2); NaN
        before initialisation. Read it through :meth:`position`, :meth:`velocity`,
        :meth:`acceleration`.
    P_axis : ndarray, shape (3, 3)
        Covariance of one axis's ``[p, v, a]`` (SI units), the same for every axis, symmetric
        positive definite once initialised; NaN before. :attr:`P` is the full covariance.
    t : float
        Time (s) of the state, the latest sample not dropped; NaN before initialisation.
    initialised : bool
    rejections_in_row : int
        Consecutive gated-out measurements up to ``t``.
    t_accepted : float
        Time (s) of the last measurement that was used; NaN before initialisation.
    z_rejected : ndarray, shape (3,), or None
        The latest gated-out measurement (m) while ``rejections_in_row > 0``, else None.
    t_rejected : float
        Its time (s); NaN when there is none.
    dropped_in_row : int
        Consecutive samples dropped as duplicate or late up to now.
    n_duplicates, n_outliers, n_resets, n_reinits, n_missing, n_restarts : int
        Running counts of dropped duplicate or out-of-order samples, gated-out samples, resets
        after a long gap, re-initialisations after too many rejections, missing samples, and
        restarts after the clock went back (or stood still for ``max_dropped_in_row`` samples).
    """

    x: np.ndarray
    P_axis: np.ndarray
    t: float
    initialised: bool
    rejections_in_row: int = 0
    t_accepted: float = math.nan
    z_rejected: np.ndarray | None = None
    t_rejected: float = math.nan
    dropped_in_row: int = 0
    n_duplicates: int = 0
    n_outliers: int = 0
    n_resets: int = 0
    n_reinits: int = 0
    n_missing: int = 0
    n_restarts: int = 0

    def __post_init__(self):
        x, P_axis = readonly(self.x), readonly(self.P_axis)
        if x.shape != (N_STATE,):
            raise ShapeError("x", f"({N_STATE},)", x.shape)
        if P_axis.shape != (N_DIMS, N_DIMS):
            raise ShapeError("P_axis", f"({N_DIMS}, {N_DIMS})", P_axis.shape)
        object.__setattr__(self, "x", x)
        object.__setattr__(self, "P_axis", P_axis)
        object.__setattr__(self, "t", float(self.t))
        object.__setattr__(self, "t_accepted", float(self.t_accepted))
        object.__setattr__(self, "t_rejected", float(self.t_rejected))
        if self.z_rejected is not None:
            z_rejected = readonly(self.z_rejected)
            if z_rejected.shape != (N_DIMS,):
                raise ShapeError("z_rejected", f"({N_DIMS},)", z_rejected.shape)
            object.__setattr__(self, "z_rejected", z_rejected)

    @property
    def P(self) -> np.ndarray:
        """The full state covariance ``kron(P_axis, I_3)`` ``(9, 9)`` in the order of ``x``
        (read-only)."""
        return readonly(_per_axis(self.P_axis))

    def position(self) -> np.ndarray:
        """Filtered position (m), shape (3,)."""
        return self.x[:N_DIMS]

    def velocity(self) -> np.ndarray:
        """Filtered velocity (m/s), shape (3,)."""
        return self.x[_VELOCITY]

    def acceleration(self) -> np.ndarray:
        """Filtered acceleration (m/s^2), shape (3,)."""
        return self.x[2 * N_DIMS:]


@dataclass(frozen=True, eq=False)
class KalmanOutput:
    """What one :func:`kalman_step` did, for the pipeline and the tracer.

    Parameters
    ----------
    event : str
        One of :data:`EVENTS`: ``"init"`` (first measurement), ``"update"`` (measurement used),
        ``"predict"`` (missing sample: prediction only; before initialisation nothing changes),
        ``"outlier"`` (gated out: prediction only), ``"reinit"`` (re-initialised after
        ``max_rejections`` rejections), ``"reset"`` (re-initialised after a gap longer than
        ``max_gap_s``), ``"duplicate"`` (timestamp not after the state's: dropped, state unchanged
        but for the counters), ``"restart"`` (the clock went back by more than
        ``clock_back_tolerance_s``, or ``max_dropped_in_row`` samples were dropped in a row:
        the filter starts afresh at this sample, uninitialised if it is missing).
    innovation : ndarray, shape (3,), or None
        ``z - H x_pred`` (m) when a measurement was compared with a prediction.
    mahalanobis2 : float
        ``y^T S^-1 y`` of that innovation; NaN when there is none.
    log_likelihood : float
        ``log N(y; 0, S)`` of that innovation (``y`` in m); NaN when there is none.
    predicted_position : ndarray, shape (3,), or None
        ``H x_pred`` (m) at the sample's time, when there was a state to predict from.
    """

    event: str
    innovation: np.ndarray | None = None
    mahalanobis2: float = math.nan
    log_likelihood: float = math.nan
    predicted_position: np.ndarray | None = None

    def __post_init__(self):
        if self.event not in EVENTS:
            raise ValueError(f"unknown event {self.event!r}; expected one of {EVENTS}")
        for name in ("innovation", "predicted_position"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, readonly(getattr(self, name)))
        object.__setattr__(self, "mahalanobis2", float(self.mahalanobis2))
        object.__setattr__(self, "log_likelihood", float(self.log_likelihood))


class _Plain(NamedTuple):
    """:class:`KalmanState` in plain Python values: what the recursion carries from sample to
    sample. A validated, read-only :class:`KalmanState` per sample cost more than the step
    itself; :func:`kalman_step` converts at its ends, the batch loops only once at the end.

    ``x`` is a sequence of 9 floats in the order of :attr:`KalmanState.x`, ``P`` the six distinct
    entries ``(P00, P01, P02, P11, P12, P22)`` of ``P_axis``, ``z_rejected`` a list of 3 floats
    or None; the other fields are :class:`KalmanState`'s.
    """

    x: list | tuple
    P: tuple
    t: float
    initialised: bool
    rejections_in_row: int
    t_accepted: float
    z_rejected: list | None
    t_rejected: float
    dropped_in_row: int
    n_duplicates: int
    n_outliers: int
    n_resets: int
    n_reinits: int
    n_missing: int
    n_restarts: int


class _Step(NamedTuple):
    """:class:`KalmanOutput` in plain Python values (``innovation`` and
    ``predicted_position`` lists of 3 floats, m, or None)."""

    event: str
    innovation: list | None = None
    mahalanobis2: float = math.nan
    log_likelihood: float = math.nan
    predicted_position: list | None = None


#: :func:`kalman_initial_state` as the recursion carries it.
_UNINITIALISED = _Plain((math.nan,) * N_STATE, (math.nan,) * 6, math.nan, False, 0, math.nan, None,
                        math.nan, 0, 0, 0, 0, 0, 0, 0)
#: Where each entry of ``P_axis`` (3, 3) is among the six of ``_Plain.P``.
_SYMMETRIC = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])


def _plain(state: KalmanState) -> _Plain:
    """``state`` as the recursion carries it (``P`` from the upper triangle of ``P_axis``)."""
    (P00, P01, P02), (_, P11, P12), (_, _, P22) = state.P_axis.tolist()
    z_rejected = None if state.z_rejected is None else state.z_rejected.tolist()
    return _Plain(state.x.tolist(), (P00, P01, P02, P11, P12, P22), state.t, state.initialised,
                  state.rejections_in_row, state.t_accepted, z_rejected, state.t_rejected,
                  state.dropped_in_row, state.n_duplicates, state.n_outliers, state.n_resets,
                  state.n_reinits, state.n_missing, state.n_restarts)


def _public(plain: _Plain, before: KalmanState | None = None,
            before_plain: _Plain | None = None) -> KalmanState:
    """``plain`` as a validated :class:`KalmanState`. Given the state ``before`` the step and
    its :func:`_plain`, arrays the step left as they were are taken from ``before`` as given."""
    kept = before_plain is not None
    x = before.x if kept and plain.x is before_plain.x else plain.x
    P_axis = before.P_axis if kept and plain.P is before_plain.P else _axis_rows(plain.P)
    z_rejected = (before.z_rejected if kept and plain.z_rejected is before_plain.z_rejected
                  else plain.z_rejected)
    return KalmanState(x, P_axis, plain.t, plain.initialised, plain.rejections_in_row,
                       plain.t_accepted, z_rejected, plain.t_rejected, plain.dropped_in_row,
                       plain.n_duplicates, plain.n_outliers, plain.n_resets, plain.n_reinits,
                       plain.n_missing, plain.n_restarts)


def kalman_initial_state() -> KalmanState:
    """The uninitialised state: the first measurement will initialise it."""
    return _public(_UNINITIALISED)


def _transition(config: KalmanConfig, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """``F`` and ``Q`` of the constant-acceleration model over ``dt`` (s), both (9, 9)."""
    F = np.array([[1.0, dt, dt**2 / 2.0], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
    Q = config.accel_sd**2 * np.array([[dt**5 / 20.0, dt**4 / 8.0, dt**3 / 6.0],
                                       [dt**4 / 8.0, dt**3 / 3.0, dt**2 / 2.0],
                                       [dt**3 / 6.0, dt**2 / 2.0, dt]])
    return _per_axis(F), _per_axis(Q)


def _per_axis(block: np.ndarray) -> np.ndarray:
    """``kron(block, I_3)``: the (3, 3) per-axis ``block`` applied to each axis alike, (9, 9)
    (a stack ``(..., 3, 3) -> (..., 9, 9)``)."""
    lead = block.shape[:-2]
    return (block[..., :, None, :, None] * _I3[:, None, :]).reshape(*lead, N_STATE, N_STATE)


def _axis_rows(P: tuple) -> list:
    """The rows of the symmetric (3, 3) ``P_axis`` from its six distinct entries ``P``."""
    P00, P01, P02, P11, P12, P22 = P
    return [[P00, P01, P02], [P01, P11, P12], [P02, P12, P22]]


def _predicted(config: KalmanConfig, state: _Plain, dt: float):
    """The prediction over ``dt`` (s): ``x = F x`` as a list of 9 floats and the six distinct
    entries of ``P_axis = F P_axis F^T + Q_axis``.

    With ``F = [[1, dt, h], [0, 1, dt], [0, 0, 1]]``, ``h = dt^2 / 2``: ``A = F P`` has rows
    ``A_0j = P_0j + dt P_1j + h P_2j``, ``A_1j = P_1j + dt P_2j``, ``A_2j = P_2j``, and
    ``(A F^T)_i0 = A_i0 + dt A_i1 + h A_i2``, ``(A F^T)_i1 = A_i1 + dt A_i2``,
    ``(A F^T)_i2 = A_i2``.
    """
    h = 0.5 * dt * dt
    p0, p1, p2, v0, v1, v2, a0, a1, a2 = state.x
    x = [p0 + dt * v0 + h * a0, p1 + dt * v1 + h * a1, p2 + dt * v2 + h * a2,
         v0 + dt * a0, v1 + dt * a1, v2 + dt * a2, a0, a1, a2]
    P00, P01, P02, P11, P12, P22 = state.P
    A00, A01, A02 = P00 + dt * P01 + h * P02, P01 + dt * P11 + h * P12, P02 + dt * P12 + h * P22
    A11, A12 = P11 + dt * P12, P12 + dt * P22
    q = config.accel_sd**2
    dt2 = dt * dt
    return x, (A00 + dt * A01 + h * A02 + q * dt2 * dt2 * dt / 20.0,
               A01 + dt * A02 + q * dt2 * dt2 / 8.0,
               A02 + q * dt2 * dt / 6.0,
               A11 + dt * A12 + q * dt2 * dt / 3.0,
               A12 + q * dt2 / 2.0,
               P22 + q * dt)


def _updated(x: list, P: tuple, y: list, r: float):
    """The measurement update of the predicted ``x`` (9 floats) and ``P_axis`` (six entries)
    with the innovation ``y`` (3 floats, m) and the marker variance ``r`` (m^2).

    Per axis ``S = P_00 + r`` and the gain ``k = P_:0 / S``; ``x_i += k_i y`` for each
    derivative ``i``; the Joseph form ``(I - k e_0^T) P (I - k e_0^T)^T + r k k^T`` expands to
    ``P_ij - k_i P_0j - k_j P_0i + S k_i k_j``, symmetric by construction.
    """
    P00, P01, P02, P11, P12, P22 = P
    s = P00 + r
    k0, k1, k2 = P00 / s, P01 / s, P02 / s
    # x is stored by derivative: x[3 i + j] is derivative i (p, v, a) of axis j.
    p0, p1, p2, v0, v1, v2, a0, a1, a2 = x
    y0, y1, y2 = y
    x = [p0 + k0 * y0, p1 + k0 * y1, p2 + k0 * y2, v0 + k1 * y0, v1 + k1 * y1, v2 + k1 * y2,
         a0 + k2 * y0, a1 + k2 * y1, a2 + k2 * y2]
    return x, (P00 - k0 * P00 - k0 * P00 + s * k0 * k0,
               P01 - k0 * P01 - k1 * P00 + s * k0 * k1,
               P02 - k0 * P02 - k2 * P00 + s * k0 * k2,
               P11 - k1 * P01 - k1 * P01 + s * k1 * k1,
               P12 - k1 * P02 - k2 * P01 + s * k1 * k2,
               P22 - k2 * P02 - k2 * P02 + s * k2 * k2)


def _initialised_at(config: KalmanConfig, state: _Plain, t: float, z: list, **counts) -> _Plain:
    """A state at the measurement ``z`` (m), at rest, with the prior uncertainty."""
    P = (config.measurement_sd**2, 0.0, 0.0, config.init_velocity_sd**2, 0.0,
         config.init_accel_sd**2)
    return state._replace(x=[*z] + [0.0] * (N_STATE - N_DIMS), P=P, t=t, initialised=True,
                          rejections_in_row=0, t_accepted=t, z_rejected=None,
                          t_rejected=math.nan, **counts)


def _initialised_from_two(config: KalmanConfig, state: _Plain, t: float, z: list) -> _Plain:
    """Two-point initialisation from the previous gated-out measurement and ``z``.

    ``p = z``, ``v = (z - z_prev) / dt``, hence per axis ``var p = R``, ``cov(p, v) = R / dt``,
    ``var v = 2 R / dt^2`` (Bar-Shalom, Li & Kirubarajan 2001, sec. 5.5.3); the acceleration
    starts at zero with the prior sd ``init_accel_sd``. Two measurements too close in time to
    tell a velocity (``2 R / dt^2 > init_velocity_sd^2``: 1 us apart, ``v`` would be noise
    divided by 1e-6) initialise at rest at ``z`` with the prior instead.
    """
    dt = t - state.t_rejected
    r = config.measurement_sd**2
    if 2.0 * r > (config.init_velocity_sd * dt) ** 2:
        return _initialised_at(config, state, t, z, n_reinits=state.n_reinits + 1)
    P = (r, r / dt, 0.0, 2.0 * r / dt**2, 0.0, config.init_accel_sd**2)
    x = ([*z] + [(z[i] - state.z_rejected[i]) / dt for i in range(N_DIMS)]
         + [0.0] * (N_STATE - 2 * N_DIMS))
    return state._replace(x=x, P=P, t=t, rejections_in_row=0, t_accepted=t, z_rejected=None,
                          t_rejected=math.nan, n_reinits=state.n_reinits + 1)


def _restarted(config: KalmanConfig, state: _Plain, t: float, z: list | None) -> _Plain:
    """The filter started afresh at time ``t`` (at ``z`` if it was measured, else
    uninitialised), its running counts kept."""
    fresh = _UNINITIALISED._replace(
        n_duplicates=state.n_duplicates, n_outliers=state.n_outliers, n_resets=state.n_resets,
        n_reinits=state.n_reinits, n_missing=state.n_missing, n_restarts=state.n_restarts + 1)
    return fresh if z is None else _initialised_at(config, fresh, t, z)


def _sample_time(t) -> float:
    """``t`` (s) as a float; ValueError unless finite."""
    t = float(t)
    if not math.isfinite(t):
        raise ValueError(f"t must be finite, got {t!r}")
    return t


def _measured(values: list) -> list | None:
    """The coordinates ``values`` (3 floats, m) of a sample, or None for a missing one (any
    NaN); ValueError for an infinite one."""
    # The sum of finite values is finite unless it overflows: one test for the common case.
    if math.isfinite(values[0] + values[1] + values[2]):
        return values
    if any(math.isnan(v) for v in values):
        return None
    if not all(math.isfinite(v) for v in values):
        raise ValueError(f"z must be finite or NaN (missing), got {values}")
    return values


def _measurement(z) -> list | None:
    """``z`` (array_like, shape (3,), m, or None) as :func:`_measured` coordinates."""
    if z is None:
        return None
    return _measured(as_vector("z", z, N_DIMS).tolist())


def kalman_step(config: KalmanConfig, state: KalmanState, t: float, z
                ) -> tuple[KalmanState, KalmanOutput]:
    """Advance the filter to the sample at time ``t``.

    The step length is ``t - state.t``, from the sample's own timestamp. In order of precedence:
    a sample more than ``clock_back_tolerance_s`` before ``state.t``, or the
    ``max_dropped_in_row``-th not after it in a row, restarts the filter at it (``"restart"``:
    the sender's clock restarted or stands still, so the state's time cannot be trusted); any
    other sample not after ``state.t`` is dropped (``"duplicate"``); before initialisation the first
    measurement initialises (``"init"``); a measurement more than ``max_gap_s`` after the last
    accepted one re-initialises at it (``"reset"``); a missing sample is a prediction to ``t``
    (``"predict"``); a measurement whose innovation has ``d2 > gate_chi2`` is gated out and only
    predicted over (``"outlier"``), unless ``max_rejections`` were gated out just before it, when
    the filter re-initialises at it (``"reinit"``); otherwise it is used (``"update"``).
    Initialisation and resets put the state at rest at the measurement, with ``P`` at
    ``diag(measurement_sd^2, init_velocity_sd^2, init_accel_sd^2)`` per axis; re-initialisation
    after rejections starts from the last two measurements (position and velocity, see
    :func:`_initialised_from_two`), since they are where the marker now is.

    Prediction ``x = F x``, ``P = F P F^T + Q`` and the update in Joseph form
    ``P = (I - K H) P (I - K H)^T + K R K^T`` run on one axis's covariance (see the module
    docstring), whose six distinct entries keep it exactly symmetric. The recursion itself is
    :func:`_advance`, which :func:`filter_track` and the noise fit run too.

    Parameters
    ----------
    config : KalmanConfig
    state : KalmanState
    t : float
        Sample time (s), finite.
    z : array_like, shape (3,), or None
        Measured position (m); None, or any NaN coordinate, is a missing sample.

    Returns
    -------
    state : KalmanState
    output : KalmanOutput

    Raises
    ------
    ShapeError
        ``z`` not of shape (3,).
    ValueError
        A non-finite ``t`` or an infinite coordinate in ``z``.
    """
    t = _sample_time(t)
    z = _measurement(z)
    before = _plain(state)
    after, step = _advance(config, before, t, z)
    return _public(after, state, before), KalmanOutput(*step)


def _advance(config: KalmanConfig, state: _Plain, t: float, z: list | None
             ) -> tuple[_Plain, _Step]:
    """:func:`kalman_step` on checked values: ``t`` (s) finite, ``z`` three finite
    coordinates (m) or None for a missing sample."""
    if state.initialised and t <= state.t:
        dropped = state.dropped_in_row + 1
        if (state.t - t > config.clock_back_tolerance_s
                or dropped >= config.max_dropped_in_row):
            return _restarted(config, state, t, z), _Step("restart")
        return (state._replace(dropped_in_row=dropped, n_duplicates=state.n_duplicates + 1),
                _Step("duplicate"))
    if state.dropped_in_row:
        state = state._replace(dropped_in_row=0)
    n_missing = state.n_missing + (z is None)
    if not state.initialised:
        if z is None:
            return state._replace(n_missing=n_missing), _Step("predict")
        return _initialised_at(config, state, t, z), _Step("init")
    if z is not None and t - state.t_accepted > config.max_gap_s:
        reset = _initialised_at(config, state, t, z, n_resets=state.n_resets + 1)
        return reset, _Step("reset")
    x, P = _predicted(config, state, t - state.t)
    predicted = x[:N_DIMS]
    if z is None:
        return (state._replace(x=x, P=P, t=t, n_missing=n_missing),
                _Step("predict", predicted_position=predicted))
    y = [z[i] - predicted[i] for i in range(N_DIMS)]
    # H = [I 0 0] and R = r I: S = (P_00 + r) I_3, so d2 = |y|^2 / S and log det S = 3 log S.
    r = config.measurement_sd**2
    s = P[0] + r
    d2 = (y[0] * y[0] + y[1] * y[1] + y[2] * y[2]) / s
    log_likelihood = -0.5 * (d2 + N_DIMS * math.log(s) + N_DIMS * _LOG_2PI)
    if d2 > config.gate_chi2:
        if state.rejections_in_row >= config.max_rejections:
            reinit = _initialised_from_two(config, state, t, z)
            return reinit, _Step("reinit", y, d2, log_likelihood, predicted)
        rejected = state._replace(x=x, P=P, t=t, rejections_in_row=state.rejections_in_row + 1,
                                  z_rejected=z, t_rejected=t,
                                  n_outliers=state.n_outliers + 1)
        return rejected, _Step("outlier", y, d2, log_likelihood, predicted)
    x, P = _updated(x, P, y, r)
    updated = state._replace(x=x, P=P, t=t, rejections_in_row=0, t_accepted=t, z_rejected=None,
                             t_rejected=math.nan)
    return updated, _Step("update", y, d2, log_likelihood, predicted)


@dataclass(frozen=True, eq=False)
class FilteredTrack:
    """The causal filter run over a whole track (see :func:`filter_track`).

    Parameters
    ----------
    positions : ndarray, shape (n_steps, 3)
        Filtered positions (m) after each sample; NaN before initialisation.
    velocities : ndarray, shape (n_steps, 3)
        Filtered velocities (m/s); NaN before initialisation.
    accelerations : ndarray, shape (n_steps, 3)
        Filtered accelerations (m/s^2); NaN before initialisation.
    covariances : ndarray, shape (n_steps, 9, 9)
        State covariances after each sample; NaN before initialisation.
    events : tuple of str
        The :class:`KalmanOutput` event of each sample.
    mahalanobis2 : ndarray, shape (n_steps,)
        Squared Mahalanobis distance of each sample's innovation; NaN where there is none.
    final_state : KalmanState
        Carries the counts (``n_outliers``, ``n_duplicates``, ...).
    """

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    covariances: np.ndarray
    events: tuple[str, ...]
    mahalanobis2: np.ndarray
    final_state: KalmanState = field(repr=False)

    def __post_init__(self):
        for name in ("positions", "velocities", "accelerations", "covariances", "mahalanobis2"):
            object.__setattr__(self, name, readonly(getattr(self, name)))
        object.__setattr__(self, "events", tuple(self.events))

    def count(self, event: str) -> int:
        """Number of samples with ``event``."""
        return self.events.count(event)


def _track(t, positions) -> tuple[np.ndarray, np.ndarray]:
    t = as_vector("t", t, expected="(n_steps,)")
    positions = as_matrix("positions", positions, N_DIMS, expected="(n_steps, 3)")
    if positions.shape[0] != t.size:
        raise ShapeError("positions", f"({t.size}, 3)", positions.shape)
    return t, positions


def _run(config: KalmanConfig, t: np.ndarray, positions: np.ndarray):
    """The filter over a checked track, ``t`` (n_steps,) in s and ``positions`` (n_steps, 3)
    in m: yields each sample's ``(_Plain, _Step)``."""
    state = _UNINITIALISED
    for t_k, z_k in zip(t.tolist(), positions.tolist(), strict=True):
        state, step = _advance(config, state, _sample_time(t_k), _measured(z_k))
        yield state, step


def filter_track(config: KalmanConfig, t, positions) -> FilteredTrack:
    """Run :func:`kalman_step` over a track, in the order given.

    Parameters
    ----------
    config : KalmanConfig
    t : array_like, shape (n_steps,)
        Sample times (s), finite; need not be increasing (late samples are dropped).
    positions : array_like, shape (n_steps, 3)
        Measured positions (m); NaN rows are missing samples.

    Returns
    -------
    FilteredTrack
    """
    t, positions = _track(t, positions)
    state, xs, Ps, events, mahalanobis2 = _UNINITIALISED, [], [], [], []
    for state, step in _run(config, t, positions):
        xs.append(state.x)
        Ps.append(state.P)
        events.append(step.event)
        mahalanobis2.append(step.mahalanobis2)
    x = np.array(xs, dtype=np.float64).reshape(t.size, N_STATE)
    P_axis = np.array(Ps, dtype=np.float64).reshape(t.size, 6)[:, _SYMMETRIC]
    return FilteredTrack(x[:, :N_DIMS], x[:, _VELOCITY], x[:, 2 * N_DIMS:], _per_axis(P_axis),
                         tuple(events), np.array(mahalanobis2, dtype=np.float64),
                         _public(state))


def rts_smooth(config: KalmanConfig, t, positions) -> tuple[np.ndarray, np.ndarray]:
    """Offline Rauch-Tung-Striebel smoothing of a whole track (Rauch, Tung & Striebel 1965):
    :func:`smooth_filtered` of its :func:`filter_track`.

    Parameters
    ----------
    config : KalmanConfig
    t : array_like, shape (n_steps,)
        Sample times (s).
    positions : array_like, shape (n_steps, 3)
        Measured positions (m); NaN rows are missing samples.

    Returns
    -------
    positions, velocities : ndarray, shape (n_steps, 3)
        See :func:`smooth_filtered`.
    """
    return smooth_filtered(config, t, filter_track(config, t, positions))


def smooth_filtered(config: KalmanConfig, t, track: FilteredTrack
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Rauch-Tung-Striebel smoothing of a track the causal filter has already run over.

    The causal pass ``track`` (:func:`filter_track` of the same ``t``), with its gating,
    resets, re-initialisations and restarts, is smoothed backwards, each stretch between two
    (re-)initialisations on its own, with filterpy's
    ``rts_smoother``, using the ``F`` and ``Q`` of every step's own ``dt``. Gated-out and
    missing samples are predicted over, so they are smoothed like any other sample; dropped
    duplicates take the value of the sample before them.

    Parameters
    ----------
    config : KalmanConfig
    t : array_like, shape (n_steps,)
        Sample times (s) the causal pass ran over.
    track : FilteredTrack

    Returns
    -------
    positions : ndarray, shape (n_steps, 3)
        Smoothed positions (m); NaN before the first measurement.
    velocities : ndarray, shape (n_steps, 3)
        Smoothed velocities (m/s); NaN before the first measurement.
    """
    t = as_vector("t", t, track.positions.shape[0], expected="(n_steps,)")
    states = np.hstack([track.positions, track.velocities, track.accelerations])
    events = track.events
    smoothed = np.full((t.size, N_STATE), np.nan)
    # Every initialised sample but a dropped duplicate carries a state at its own time.
    kept = [k for k, event in enumerate(events)
            if event != "duplicate" and np.isfinite(states[k, 0])]
    starts = [i for i, k in enumerate(kept)
              if events[k] in ("init", "reinit", "reset", "restart")] + [len(kept)]
    for begin, end in zip(starts[:-1], starts[1:], strict=True):
        chain = kept[begin:end]
        # rts_smoother's Fs[i], Qs[i] carry step i to step i + 1.
        steps = [_transition(config, t[b] - t[a]) for a, b in zip(chain[:-1], chain[1:],
                                                                   strict=True)]
        steps.append((np.eye(N_STATE), np.zeros((N_STATE, N_STATE))))
        xs, _, _, _ = rts_smoother(states[chain], track.covariances[chain],
                                   [F for F, _ in steps], [Q for _, Q in steps])
        smoothed[chain] = xs
    # A dropped duplicate keeps the state of the sample before it.
    for k, event in enumerate(events):
        if event == "duplicate" and k > 0:
            smoothed[k] = smoothed[k - 1]
    return smoothed[:, :N_DIMS].copy(), smoothed[:, _VELOCITY].copy()


def estimate_measurement_sd(t, positions) -> tuple[float, int]:
    """Robust marker-noise sd (m) of one track from its third differences.

    On a stretch of four consecutive valid samples at uniform spacing, the third difference
    ``z[k+3] - 3 z[k+2] + 3 z[k+1] - z[k]`` of white noise of sd ``sigma`` has sd
    ``sqrt(20) sigma``, while that of a smooth hand motion (jerk ``j``) is about ``j dt^3``:
    0.02 mm for 30 m/s^3 at 120 Hz, far below sub-millimetre marker noise. The sd is read off
    robustly as ``1.4826 MAD / sqrt(20)`` over all stretches and axes, so that outliers and
    jumps do not inflate it.

    Parameters
    ----------
    t : array_like, shape (n_steps,)
        Sample times (s), increasing.
    positions : array_like, shape (n_steps, 3)
        Measured positions (m); NaN rows are missing samples.

    Returns
    -------
    sd : float
        Estimated measurement sd (m); NaN when there are no usable stretches.
    n_differences : int
        Number of third differences (per axis) it rests on.
    """
    t, positions = _track(t, positions)
    valid = np.all(np.isfinite(positions), axis=1)
    dt = np.diff(t)
    if t.size < 4:
        return math.nan, 0
    # Four samples k..k+3, all valid, with their three intervals within tolerance of each other.
    window = np.lib.stride_tricks.sliding_window_view
    intervals = window(dt, 3)
    uniform = (np.all(window(valid, 4), axis=1) & (intervals.min(axis=1) > 0)
               & (intervals.max(axis=1) <= (1 + _UNIFORM_TOLERANCE) * intervals.min(axis=1)))
    third = np.diff(np.nan_to_num(positions), n=3, axis=0)[uniform]
    if third.shape[0] == 0:
        return math.nan, 0
    mad = np.median(np.abs(third - np.median(third, axis=0)))
    return float(1.4826 * mad / math.sqrt(_THIRD_DIFFERENCE_GAIN)), int(third.shape[0])


def _negative_log_likelihood(config: KalmanConfig, track) -> float:
    """Gate-truncated innovation negative log-likelihood of ``config`` over one ``(t,
    positions)`` track."""
    total = 0.0
    for _, step in _run(config, *track):
        if step.event in ("update", "outlier"):
            # A gated-out sample costs what one on the gate would: robust to outliers.
            excess = max(step.mahalanobis2 - config.gate_chi2, 0.0)
            total -= step.log_likelihood + 0.5 * excess
    return total


def fit_kalman_config(tracks: Sequence[tuple[np.ndarray, np.ndarray]], map_fn=map,
                      **settings) -> KalmanConfig:
    """Fit the filter's two noise parameters to training tracks.

    1. ``measurement_sd``: per track, the robust third-difference estimate of
       :func:`estimate_measurement_sd`; then their 90th percentile over tracks. Marker noise
       differs from session to session and one filter serves them all: sized for the noisier
       ones, the gate does not reject good samples of a noisy session (on the shipped dataset,
       the pooled root mean square instead triples the gated-out samples).
    2. ``accel_sd``: with ``measurement_sd`` fixed, the maximiser of the innovation
       (prediction-error decomposition) log-likelihood of the causal filter over all tracks,
       ``-1/2 sum (min(d2, gate_chi2) + log det S + 3 log 2 pi)``, a bounded scalar search over
       ``log10(accel_sd)`` in [-1, 3]. Truncating ``d2`` at the gate keeps marker swaps and
       ghosts from inflating the fitted process noise.

    Parameters
    ----------
    tracks : sequence of (t, positions)
        ``t`` shape (n_steps,) in s, ``positions`` shape (n_steps, 3) in m with NaN rows for
        missing samples; each track on its own clock.
    map_fn : callable
        How the tracks' likelihoods are computed at each step of the search: the builtin
        ``map``, or a parallel map with its semantics (``concurrent.futures.Executor.map``);
        the per-track values are added in track order either way, so the fit is the same.
    **settings
        The other :class:`KalmanConfig` fields (``gate_chi2``, ``max_rejections``, ...), used
        during the fit and in the result.

    Returns
    -------
    KalmanConfig

    Raises
    ------
    DataError
        No track has four consecutive, evenly spaced valid samples, or the tracks show no noise.
    ShapeError
        A track of the wrong shape.

    Notes
    -----
    The search runs the filter over all the tracks about 10 times (some 1.5-2 s for a third of
    the shipped dataset's tracks, as training gives it, on a loaded 2-core machine); a third of
    the tracks gives the same fit within 10%.
    """
    tracks = [_track(t, positions) for t, positions in tracks]
    estimates = [estimate_measurement_sd(t, positions) for t, positions in tracks]
    usable = [sd for sd, n in estimates if n > 0]
    if not usable:
        raise DataError("cannot fit the Kalman filter: no track has four consecutive, evenly "
                        "spaced valid samples")
    measurement_sd = float(np.percentile(usable, _MEASUREMENT_SD_PERCENTILE))
    if measurement_sd == 0.0:
        raise DataError("cannot fit the Kalman filter: the positions show no measurement noise "
                        "(noise-free or coarsely quantised data)")
    return _fit_accel_sd(tracks, measurement_sd, settings, map_fn)


def _fit_accel_sd(tracks, measurement_sd: float, settings: dict, map_fn) -> KalmanConfig:
    """The likelihood-maximising ``accel_sd`` for a given ``measurement_sd`` (step 2 above)."""

    def objective(log10_accel_sd: float) -> float:
        config = KalmanConfig(10.0**log10_accel_sd, measurement_sd, **settings)
        return math.fsum(map_fn(partial(_negative_log_likelihood, config), tracks))

    best = minimize_scalar(objective, bounds=_LOG10_ACCEL_SD_BOUNDS, method="bounded",
                           options={"xatol": 0.02})
    return KalmanConfig(10.0**best.x, measurement_sd, **settings)
