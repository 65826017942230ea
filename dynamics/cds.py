"""Coupled dynamical systems (Shukla & Billard 2012) as the paper uses them (its eqs. 2-4).

A *master* DS drives the leader's hand, ``xd_m = f_m(x_m)``; a coupling GMM over
``[Psi(x_m), x_s]``, read out by GMR, infers where the *slave* (follower) hand should be,
``x_s^d = E[x_s | Psi(x_m)]``; the slave DS moves toward it,

    xd_s = alpha * f_s(beta * (x_s - x_s^d)),

with ``alpha`` the reaction speed and ``beta`` the coupling strength (the paper: 1 and 1) and
``f_s`` evaluated in its own attractor frame (its attractor is replaced by ``x_s^d``). Because
``f_s`` is globally asymptotically stable at the origin and ``x_s^d`` stops moving once the master
has converged, the slave converges to ``E[x_s | Psi(x_m*)]``.

The paper's coupling functions are :class:`Proximity` (norm of the horizontal offset of the
leader's hand from the handover point) and :class:`Height` (its z coordinate); any callable
``(n, D_m) -> (n, D_psi)`` is accepted.

References
----------
A. Shukla and A. Billard, "Coupled dynamical system based arm-hand grasping model for learning
fast adaptation strategies", Robotics and Autonomous Systems 60(3), 2012.
N. F. Duarte, M. Rakovic and J. Santos-Victor, "Learning motor resonance in human-human and
human-robot interaction with coupled dynamical systems" (this project's paper).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ._checks import as_matrix, as_vector, finite_number, finite_point
from .errors import ShapeError
from .gmr import GMRConditioner, gmr_mean, gmr_mean_one
from .seds import SEDSParams, seds_velocity, seds_velocity_one

#: Largest speed gain ``alpha`` or coupling strength ``beta`` a coupled DS may have (training
#: considers gains up to 12; the paper uses 1 and 1).
MAX_GAIN = 100.0


def checked_gains(alpha, beta) -> tuple[float, float]:
    """``(alpha, beta)`` as floats in ``(0, MAX_GAIN]``; ValueError otherwise (NaN included)."""
    return (finite_number("alpha", alpha, 0.0, MAX_GAIN, low_open=True),
            finite_number("beta", beta, 0.0, MAX_GAIN, low_open=True))

__all__ = [
    "Proximity",
    "Height",
    "ProximityHeight",
    "CoupledDS",
    "CDSStep",
    "CDSRollout",
    "cds_slave_velocity",
    "cds_step",
    "cds_rollout",
]

CouplingFunction = Callable[[np.ndarray], np.ndarray]


@dataclass(frozen=True, eq=False)
class Proximity:
    """``Psi(x) = ||x[dims] - center[dims]||``: horizontal distance to the handover point.

    Attributes
    ----------
    center : ndarray, shape (D,)
        The handover point (m), world frame.
    dims : tuple of int
        The horizontal axes (default x and y of a z-up frame).
    """

    center: np.ndarray
    dims: tuple = (0, 1)

    def __post_init__(self):
        object.__setattr__(self, "center", finite_point("center", self.center))
        object.__setattr__(self, "dims", tuple(int(d) for d in self.dims))

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``(n, D) -> (n, 1)`` distances (m)."""
        X = as_matrix("X", X, self.center.shape[0])
        offset = X[:, self.dims] - self.center[list(self.dims)]
        return np.linalg.norm(offset, axis=1, keepdims=True)


@dataclass(frozen=True, eq=False)
class Height:
    """``Psi(x) = x[dim]``: the hand's height (m) in a z-up frame."""

    dim: int = 2

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``(n, D) -> (n, 1)`` heights (m)."""
        X = np.asarray(X, dtype=np.float64)
        if X.ndim != 2 or X.shape[1] <= self.dim:
            raise ShapeError("X", f"(n_samples, > {self.dim})", X.shape)
        return X[:, [self.dim]]


@dataclass(frozen=True, eq=False)
class ProximityHeight:
    """Both of the paper's coupling functions at once: ``Psi(x) = [proximity, height]``.

    Attributes
    ----------
    center : ndarray, shape (3,)
        The handover point (m), world frame, z up.
    """

    center: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "proximity", Proximity(self.center))
        object.__setattr__(self, "center", self.proximity.center)

    def __call__(self, X: np.ndarray) -> np.ndarray:
        """``(n, 3) -> (n, 2)``: horizontal distance to the handover point and height (m)."""
        return np.hstack([self.proximity(X), Height()(X)])


@dataclass(frozen=True, eq=False)
class CoupledDS:
    """Master DS, coupling GMR and slave DS with gains (eqs. 2-4 of the paper).

    Attributes
    ----------
    master : SEDSParams
        Leader DS over ``D_m`` dimensions, world frame.
    coupling : GMRConditioner
        ``E[x_s | Psi]``: inputs ``D_psi`` coupling values, outputs ``D_s`` slave coordinates.
    slave : SEDSParams
        Follower DS over ``D_s`` dimensions; only its shape (in its attractor frame) is used.
    psi : callable, ``(n, D_m) -> (n, D_psi)``
        Coupling function.
    alpha : float
        Speed gain (dimensionless, > 0).
    beta : float
        Coupling strength (dimensionless, > 0).
    """

    master: SEDSParams
    coupling: GMRConditioner
    slave: SEDSParams
    psi: CouplingFunction
    alpha: float = 1.0
    beta: float = 1.0

    def __post_init__(self):
        if self.coupling.n_out != self.slave.n_dims:
            raise ValueError(f"coupling outputs {self.coupling.n_out} dimensions, the slave DS "
                             f"has {self.slave.n_dims}")
        probe = np.asarray(self.psi(self.master.attractor[None, :]))
        if probe.shape != (1, self.coupling.n_in):
            raise ShapeError("psi(x_master)", f"(1, {self.coupling.n_in})", probe.shape)
        alpha, beta = checked_gains(self.alpha, self.beta)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "beta", beta)


def cds_slave_velocity(cds: CoupledDS, X_master, X_slave):
    """Slave velocity command and desired slave position for paired states.

    Parameters
    ----------
    X_master : array_like, shape (n, D_m)
    X_slave : array_like, shape (n, D_s)

    Returns
    -------
    velocity : ndarray, shape (n, D_s)
        ``alpha * f_s(beta * (x_s - x_s^d))`` (m/s).
    desired : ndarray, shape (n, D_s)
        ``x_s^d = E[x_s | Psi(x_m)]`` (m).
    """
    X_master = as_matrix("X_master", X_master, cds.master.n_dims)
    X_slave = as_matrix("X_slave", X_slave, cds.slave.n_dims)
    if X_slave.shape[0] != X_master.shape[0]:
        raise ShapeError("X_slave", f"({X_master.shape[0]}, {cds.slave.n_dims})", X_slave.shape)
    desired = gmr_mean(cds.coupling, cds.psi(X_master))
    error = cds.beta * (X_slave - desired) + cds.slave.attractor
    return cds.alpha * seds_velocity(cds.slave, error), desired


@dataclass(frozen=True, eq=False)
class CDSStep:
    """One streaming step of the slave (all in m, m/s).

    Attributes
    ----------
    psi : ndarray, shape (D_psi,)
    desired : ndarray, shape (D_s,)
    velocity : ndarray, shape (D_s,)
    slave_next : ndarray, shape (D_s,)
        ``x_s + dt * velocity`` (explicit Euler).
    """

    psi: np.ndarray
    desired: np.ndarray
    velocity: np.ndarray
    slave_next: np.ndarray


def cds_step(cds: CoupledDS, x_master, x_slave, dt: float) -> CDSStep:
    """Advance the slave by ``dt`` (s) given the observed master position ``x_master (D_m,)``.

    The live loop's path: single-query GMR and SEDS fast paths, no batching overhead.
    """
    x_master = as_vector("x_master", x_master, cds.master.n_dims)
    x_slave = as_vector("x_slave", x_slave, cds.slave.n_dims)
    psi = np.asarray(cds.psi(x_master[None, :]), dtype=np.float64)[0]
    desired = gmr_mean_one(cds.coupling, psi)
    error = cds.beta * (x_slave - desired) + cds.slave.attractor
    velocity = cds.alpha * seds_velocity_one(cds.slave, error)
    return CDSStep(psi, desired, velocity, x_slave + dt * velocity)


@dataclass(frozen=True, eq=False)
class CDSRollout:
    """An offline coupled rollout, one row per time step ``t = dt * arange(n_steps)``.

    Attributes
    ----------
    master : ndarray, shape (n_steps, D_m)
    slave : ndarray, shape (n_steps, D_s)
    desired : ndarray, shape (n_steps, D_s)
    slave_velocity : ndarray, shape (n_steps, D_s)
    dt : float
    """

    master: np.ndarray
    slave: np.ndarray
    desired: np.ndarray
    slave_velocity: np.ndarray
    dt: float


def cds_rollout(cds: CoupledDS, x_slave0, dt: float, n_steps: int | None = None,
                x_master0=None, master_trajectory=None) -> CDSRollout:
    """Integrate the coupled system offline (explicit Euler, step ``dt`` s).

    Either integrate the master DS from ``x_master0 (D_m,)`` for ``n_steps`` steps, or follow a
    given ``master_trajectory (n_steps, D_m)`` sampled every ``dt`` (e.g. a recorded leader).
    The slave starts at ``x_slave0 (D_s,)``.
    """
    x_slave = as_vector("x_slave0", x_slave0, cds.slave.n_dims).copy()
    if master_trajectory is not None:
        master = as_matrix("master_trajectory", master_trajectory, cds.master.n_dims)
    else:
        if x_master0 is None or n_steps is None:
            raise ValueError("give either master_trajectory or both x_master0 and n_steps")
        master = np.empty((int(n_steps), cds.master.n_dims))
        x_master = as_vector("x_master0", x_master0, cds.master.n_dims).copy()
        for i in range(master.shape[0]):
            master[i] = x_master
            x_master = x_master + dt * seds_velocity_one(cds.master, x_master)
    slave = np.empty((master.shape[0], cds.slave.n_dims))
    desired = np.empty_like(slave)
    velocity = np.empty_like(slave)
    for i, x_master in enumerate(master):
        step = cds_step(cds, x_master, x_slave, dt)
        slave[i], desired[i], velocity[i] = x_slave, step.desired, step.velocity
        x_slave = step.slave_next
    return CDSRollout(master, slave, desired, velocity, float(dt))
