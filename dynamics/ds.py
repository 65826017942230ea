"""Integration of first-order dynamical systems ``xdot = f(x)``: rollouts and velocity fields.

``f`` is any callable mapping positions ``(n, D)`` to velocities ``(n, D)`` (units/s), e.g.
``functools.partial(seds_velocity, params)``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ._checks import as_matrix, as_vector

__all__ = ["Rollout", "rollout", "velocity_grid", "METHODS"]

VelocityField = Callable[[np.ndarray], np.ndarray]

#: Supported integrators: explicit Euler (as the SEDS/ds-opt reference simulations) and RK4.
METHODS = ("euler", "rk4")


@dataclass(frozen=True, eq=False)
class Rollout:
    """Integrated trajectories from several start points.

    Attributes
    ----------
    trajectories : tuple of ndarray, each (n_steps_i + 1, D)
        Positions from the start point to where integration stopped (units).
    converged : ndarray of bool, shape (n_starts,)
        Whether each trajectory came within ``tol`` of the attractor.
    final_distance : ndarray, shape (n_starts,)
        Distance of each last point to the attractor (units).
    dt : float
        Integration step (s).
    """

    trajectories: tuple
    converged: np.ndarray
    final_distance: np.ndarray
    dt: float

    @property
    def durations(self) -> np.ndarray:
        """Time (s) each trajectory took, ``(n_starts,)``."""
        return self.dt * np.array([len(t) - 1 for t in self.trajectories], dtype=float)


def _euler(f, x, dt):
    return x + dt * f(x)


def _rk4(f, x, dt):
    k1 = f(x)
    k2 = f(x + 0.5 * dt * k1)
    k3 = f(x + 0.5 * dt * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rollout(f: VelocityField, x0, attractor, dt: float, tol: float, max_steps: int,
            method: str = "euler") -> Rollout:
    """Integrate ``xdot = f(x)`` from each start point until within ``tol`` of the attractor.

    Parameters
    ----------
    f : callable, ``(n, D) -> (n, D)``
        Velocity field (units/s); called on the still-moving start points only.
    x0 : array_like, shape (n_starts, D) or (D,)
        Start points (units); one point gives one trajectory.
    attractor : array_like, shape (D,)
        Target (units).
    dt : float
        Step (s), > 0.
    tol : float
        Stop a trajectory once ``||x - attractor|| <= tol`` (units).
    max_steps : int
        Step limit per trajectory.
    method : {"euler", "rk4"}
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if not dt > 0.0 or max_steps < 0 or not tol > 0.0:
        raise ValueError(f"need dt > 0, tol > 0, max_steps >= 0 (got {dt}, {tol}, {max_steps})")
    x0 = np.asarray(x0, dtype=np.float64)
    single = x0.ndim == 1
    x0 = as_matrix("x0", x0[None, :] if single else x0)
    attractor = as_vector("attractor", attractor, x0.shape[1])
    step = _euler if method == "euler" else _rk4
    n_starts = x0.shape[0]
    path = np.full((max_steps + 1, n_starts, x0.shape[1]), np.nan)
    path[0] = x0
    length = np.zeros(n_starts, dtype=np.intp)
    x = x0.copy()
    active = np.linalg.norm(x - attractor, axis=1) > tol
    for i in range(1, max_steps + 1):
        if not active.any():
            break
        idx = np.flatnonzero(active)
        x[idx] = step(f, x[idx], dt)
        path[i, idx] = x[idx]
        length[idx] = i
        active[idx] = np.linalg.norm(x[idx] - attractor, axis=1) > tol
    final = np.linalg.norm(x - attractor, axis=1)
    trajectories = tuple(path[: length[j] + 1, j].copy() for j in range(n_starts))
    return Rollout(trajectories, final <= tol, final, float(dt))


def velocity_grid(f: VelocityField, lower, upper, n_per_dim: int):
    """Evaluate ``f`` on a regular grid, for streamline and quiver plots.

    Parameters
    ----------
    lower, upper : array_like, shape (D,)
        Grid corners (units).
    n_per_dim : int
        Grid points along each axis.

    Returns
    -------
    axes : tuple of D ndarrays, each (n_per_dim,)
    velocities : ndarray, shape (n_per_dim,) * D + (D,)
        ``velocities[i, j, ...]`` is ``f`` at ``(axes[0][i], axes[1][j], ...)`` (``ij`` indexing).
    """
    lower = as_vector("lower", lower)
    upper = as_vector("upper", upper, lower.shape[0])
    steps = np.arange(n_per_dim) / max(n_per_dim - 1, 1)
    axes = tuple(lo + (hi - lo) * steps for lo, hi in zip(lower, upper, strict=True))
    mesh = np.meshgrid(*axes, indexing="ij")
    points = np.stack([m.ravel() for m in mesh], axis=1)
    velocities = np.asarray(f(points), dtype=np.float64)
    return axes, velocities.reshape(mesh[0].shape + (lower.shape[0],))
