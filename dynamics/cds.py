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
leader's hand from the handover point) and :class:`Height` (its z coordinate), both at once in
the paper's frame, relative to the handover point, :class:`ProximityHeight`; any callable
``(n, D_m) -> (n, D_psi)`` is accepted. The slave law is shared with the meeting coupling of
:mod:`dynamics.meeting`: :func:`slave_command` for one step, :func:`slave_rollout` and
:func:`slave_gain_rollouts` along a desired path.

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
    "cds_desired",
    "cds_desired_one",
    "cds_slave_velocity",
    "cds_step",
    "cds_rollout",
    "slave_command",
    "slave_rollout",
    "slave_gain_rollouts",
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
    """Both of the paper's coupling functions at once, in the paper's frame (relative to the
    handover point ``c``): ``Psi(x) = [||(x - c)_xy||, (x - c)_z]``, the proximity of the hand
    to the handover point and its height above it.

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
        """``(n, 3) -> (n, 2)``: horizontal distance to the handover point and height above it
        (m)."""
        return np.hstack([self.proximity(X), Height()(X) - self.center[2]])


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


def cds_desired(cds: CoupledDS, X_master) -> tuple[np.ndarray, np.ndarray]:
    """``Psi (n, D_psi)`` and the desired slave positions ``x_s^d = E[x_s | Psi(x_m)]``
    ``(n, D_s)`` (m) of master positions ``X_master (n, D_m)``."""
    psi = np.asarray(cds.psi(as_matrix("X_master", X_master, cds.master.n_dims)), np.float64)
    return psi, gmr_mean(cds.coupling, psi)


def cds_desired_one(cds: CoupledDS, x_master) -> tuple[np.ndarray, np.ndarray]:
    """Single-query :func:`cds_desired` for one master position ``x_master (D_m,)``: ``Psi
    (D_psi,)`` and ``x_s^d (D_s,)`` (the live loop's path)."""
    x_master = as_vector("x_master", x_master, cds.master.n_dims)
    psi = np.asarray(cds.psi(x_master[None, :]), dtype=np.float64)[0]
    return psi, gmr_mean_one(cds.coupling, psi)


def slave_command(cds, x_slave, desired) -> np.ndarray:
    """The slave velocity ``alpha f_s(beta (x_s - x_s^d))`` ``(D_s,)`` (m/s) at one slave
    position ``x_slave (D_s,)`` toward ``desired (D_s,)``: the slave law of both this module's
    :class:`CoupledDS` and :class:`dynamics.meeting.MeetingDS` (anything with ``slave``,
    ``alpha`` and ``beta``); ``f_s`` is read in its attractor frame."""
    error = cds.beta * (np.asarray(x_slave, dtype=np.float64) - desired) + cds.slave.attractor
    return cds.alpha * seds_velocity_one(cds.slave, error)


def slave_gain_rollouts(cds, t, desired, x_slave0, alphas, moving=None) -> np.ndarray:
    """The slave driven along a desired path once per speed gain, all in one pass.

    Explicit Euler: ``x_{i+1} = x_i + (t_{i+1} - t_i) alpha f_s(beta (x_i - x_s^d_i))``, the
    slave held still over the steps whose ``moving`` is False.

    Parameters
    ----------
    cds : CoupledDS or dynamics.meeting.MeetingDS
        Only its ``slave`` DS and ``beta`` are used; the gains come from ``alphas``.
    t : array_like, shape (n_steps,)
        Sample times (s).
    desired : array_like, shape (n_steps, D_s)
        ``x_s^d`` at each sample (m).
    x_slave0 : array_like, shape (D_s,)
        Where the slave starts (m).
    alphas : sequence of float
        The speed gains, ``n_gains`` of them.
    moving : array_like of bool, shape (n_steps,), optional
        Steps over which the slave moves (default: all).

    Returns
    -------
    ndarray, shape (n_gains, n_steps, D_s)
        The slave's position at each sample (m), one rollout per gain.
    """
    t = np.asarray(t, dtype=np.float64)
    desired = np.asarray(desired, dtype=np.float64)
    alphas = np.asarray(alphas, dtype=np.float64)
    moving = np.ones(t.size, bool) if moving is None else np.asarray(moving, dtype=bool)
    x = np.repeat(as_vector("x_slave0", x_slave0, cds.slave.n_dims)[None, :], alphas.size, 0)
    out = np.empty((alphas.size, t.size, x.shape[1]))
    steps = np.diff(t)
    for i in range(t.size):
        out[:, i] = x
        if i + 1 < t.size and moving[i]:
            error = cds.beta * (x - desired[i]) + cds.slave.attractor
            x = x + steps[i] * alphas[:, None] * seds_velocity(cds.slave, error)
    return out


def slave_rollout(cds, t, desired, x_slave0, moving=None) -> np.ndarray:
    """:func:`slave_gain_rollouts` at the coupled DS's own ``alpha``: ``(n_steps, D_s)``."""
    return slave_gain_rollouts(cds, t, desired, x_slave0, (cds.alpha,), moving)[0]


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
    _, desired = cds_desired(cds, X_master)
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
    x_slave = as_vector("x_slave", x_slave, cds.slave.n_dims)
    psi, desired = cds_desired_one(cds, x_master)
    velocity = slave_command(cds, x_slave, desired)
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
