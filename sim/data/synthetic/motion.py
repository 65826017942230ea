"""Point-to-point wrist reaches with bell-shaped, possibly asymmetric speed profiles.

The path progress is the regularised incomplete beta function ``s(tau) = I_tau(a + 1, b + 1)``
with ``a = 4 p`` and ``b = 4 (1 - p)``: its derivative, the speed profile, is proportional to
``tau^a (1 - tau)^b`` and peaks at ``tau = p``. For ``p = 1/2`` it is exactly the minimum-jerk
profile ``s = 10 tau^3 - 15 tau^4 + 6 tau^5`` (Flash & Hogan 1985); ``p < 1/2`` gives the longer
deceleration of precise placements (Marteniuk et al. 1987). The path bows away from the straight
chord by a hump ``h(s) = 27/4 s (1 - s)^2`` (largest at one third of the way) that is zero, with
zero velocity, at both ends.
"""

from __future__ import annotations

import numpy as np
from scipy.special import betainc

__all__ = ["progress", "reach", "drift"]


def progress(t: np.ndarray, onset: float, duration: float, peak_fraction: float) -> np.ndarray:
    """Normalised path progress ``s(t)`` in [0, 1].

    Parameters
    ----------
    t : ndarray, shape (n_steps,)
        Times (s).
    onset, duration : float
        Start time and duration (s) of the motion.
    peak_fraction : float
        Where in (0, 1) of the duration the speed peaks.

    Returns
    -------
    ndarray, shape (n_steps,)
        0 before the onset, 1 after ``onset + duration``.
    """
    tau = np.clip((np.asarray(t, dtype=np.float64) - onset) / duration, 0.0, 1.0)
    a, b = 4.0 * peak_fraction, 4.0 * (1.0 - peak_fraction)
    return betainc(a + 1.0, b + 1.0, tau)


def reach(t: np.ndarray, start: np.ndarray, end: np.ndarray, onset: float, duration: float,
          peak_fraction: float, bow_up: float, bow_side: float) -> np.ndarray:
    """A curved point-to-point reach, at rest before the onset and after the arrival.

    Parameters
    ----------
    t : ndarray, shape (n_steps,)
        Times (s).
    start, end : ndarray, shape (3,)
        Rest and goal positions (m).
    onset, duration, peak_fraction : float
        See :func:`progress`.
    bow_up, bow_side : float
        Largest departure (m) of the path from the chord, upward (in the vertical plane of the
        chord) and sideways (horizontal, to the right of the direction of travel).

    Returns
    -------
    ndarray, shape (n_steps, 3)
        Positions (m).
    """
    chord = end - start
    direction = chord / np.linalg.norm(chord)
    up = np.array([0.0, 0.0, 1.0]) - direction[2] * direction
    up /= np.linalg.norm(up)
    side = np.cross(direction, up)
    s = progress(t, onset, duration, peak_fraction)
    hump = 6.75 * s * (1.0 - s) ** 2
    return (start + s[:, None] * chord
            + hump[:, None] * (bow_up * up + bow_side * side)[None, :])


def drift(rng: np.random.Generator, t: np.ndarray, sd: float, time_constant: float
          ) -> np.ndarray:
    """Slow postural sway: a stationary Ornstein-Uhlenbeck process per axis.

    Parameters
    ----------
    rng : numpy.random.Generator
    t : ndarray, shape (n_steps,)
        Times (s), increasing.
    sd : float
        Stationary standard deviation (m) per axis.
    time_constant : float
        Correlation time (s).

    Returns
    -------
    ndarray, shape (n_steps, 3)
        Offsets (m), zero mean.
    """
    t = np.asarray(t, dtype=np.float64)
    offsets = np.empty((t.size, 3))
    offsets[0] = rng.normal(0.0, sd, 3)
    decay = np.exp(-np.diff(t) / time_constant)
    shocks = rng.normal(0.0, 1.0, (t.size - 1, 3)) * (sd * np.sqrt(1.0 - decay**2))[:, None]
    # The exact discretisation of the OU process: x_{k+1} = e^{-dt/tau} x_k + shock.
    for k in range(t.size - 1):
        offsets[k + 1] = decay[k] * offsets[k] + shocks[k]
    return offsets
