"""The meeting coupling: a coupled DS whose follower goes to meet the leader's hand.

The paper's coupling (:mod:`dynamics.cds`) learns where the follower's hand is, in the world,
as a function of where the leader's hand is. That map also learns the training partners' seats:
a follower who sits 8 cm further back, or a handover 4 cm off the mean point, is pulled toward
the training follower's path. Here the coupling GMM learns only *how far along* its reach the
follower is, as a function of the leader's phase, and the geometry comes from the two hands:

    Psi(x_L, xd_L, o)  = [1 - |x_L - h| / |o - h|,  |xd_L|]        (progress, speed)
    lambda             = E[lambda | Psi]                            (GMR, 2 -> 1)
    x_F^d              = x_F0 + lambda (x_L + delta - x_F0)
    xd_F               = alpha f_F(beta (x_F - x_F^d))              (as the paper's eq. 4)

with ``h`` the handover point, ``o`` where the leader's movement began, ``x_F0`` where the
follower's hand was then, and ``delta`` the mean offset of the follower's hand from the
leader's at the exchange (the grip: both hold the same object). Progress is 0 at the origin and
1 at the handover point; the speed tells the accelerating from the decelerating half of the
reach, so ``(progress, speed)`` is the phase of the leader's reach whatever its length. Once the
leader stops, ``lambda -> 1`` and the follower converges to the leader's hand plus ``delta``,
wherever the exchange happens.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import as_vector, readonly
from .gmr import GMRConditioner, gmr_mean, gmr_mean_one
from .seds import SEDSParams, seds_velocity_one

__all__ = ["LeaderPhase", "MeetingDS", "meeting_fractions", "meeting_desired",
           "meeting_desired_one", "meeting_command", "meeting_step", "MeetingStep",
           "meeting_rollout"]

#: Progress is measured against at least this origin-to-handover-point distance (m), so that a
#: movement beginning at the handover point does not divide by zero.
MIN_REACH_M = 0.05


@dataclass(frozen=True, eq=False)
class LeaderPhase:
    """``Psi = [progress, speed]`` of the leader's reach toward the handover point ``center``
    ``(3,)`` (m, world)."""

    center: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "center", readonly(as_vector("center", self.center, 3)))

    def __call__(self, positions, velocities, origin) -> np.ndarray:
        """``positions, velocities (n, 3)`` (m, m/s) of a movement that began at ``origin (3,)``
        -> ``(n, 2)``: progress (dimensionless) and speed (m/s)."""
        positions = np.atleast_2d(np.asarray(positions, dtype=float))
        velocities = np.atleast_2d(np.asarray(velocities, dtype=float))
        reach = max(float(np.linalg.norm(np.asarray(origin, float) - self.center)), MIN_REACH_M)
        progress = 1.0 - np.linalg.norm(positions - self.center, axis=1) / reach
        return np.column_stack([progress, np.linalg.norm(velocities, axis=1)])


@dataclass(frozen=True, eq=False)
class MeetingDS:
    """The meeting coupling (see the module docstring).

    Attributes
    ----------
    phase : LeaderPhase
    coupling : GMRConditioner
        ``E[lambda | Psi]``: 2 inputs, 1 output.
    slave : SEDSParams
        Follower DS over 3 dimensions; only its shape (in its attractor frame) is used.
    offset : ndarray, shape (3,)
        ``delta`` (m): follower's hand minus leader's hand at the exchange.
    alpha, beta : float
        Speed gain and coupling strength (> 0), as in :class:`dynamics.cds.CoupledDS`.
    """

    phase: LeaderPhase
    coupling: GMRConditioner
    slave: SEDSParams
    offset: np.ndarray
    alpha: float = 1.0
    beta: float = 1.0

    def __post_init__(self):
        object.__setattr__(self, "offset", readonly(as_vector("offset", self.offset, 3)))
        if self.coupling.n_in != 2 or self.coupling.n_out != 1:
            raise ValueError(f"the meeting coupling maps 2 inputs to 1 output, got "
                             f"{self.coupling.n_in} -> {self.coupling.n_out}")
        if self.slave.n_dims != 3:
            raise ValueError(f"the follower DS must be 3-D, got {self.slave.n_dims}")
        if not (self.alpha > 0.0 and self.beta > 0.0):
            raise ValueError(f"alpha and beta must be > 0, got {self.alpha}, {self.beta}")


def meeting_fractions(leader, follower, follower_start, offset) -> np.ndarray:
    """Training targets: how far along ``follower (n, 3)`` is from ``follower_start (3,)``
    toward the leader's hand plus ``offset``, ``leader (n, 3)`` (all m): ``(n,)``, the
    projection ``(x_F - x_F0) . (m - x_F0) / |m - x_F0|^2`` with ``m = x_L + offset``."""
    start = np.asarray(follower_start, dtype=float)
    towards = np.asarray(leader, dtype=float) + np.asarray(offset, dtype=float) - start
    along = np.sum((np.asarray(follower, dtype=float) - start) * towards, axis=1)
    return along / np.maximum(np.sum(towards * towards, axis=1), 1e-12)


def meeting_desired(mds: MeetingDS, positions, velocities, origin, follower_start
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Batched ``Psi (n, 2)`` and ``x_F^d (n, 3)`` along a leader movement ``positions,
    velocities (n, 3)`` that began at ``origin (3,)`` with the follower at ``follower_start``."""
    psi = mds.phase(positions, velocities, origin)
    fraction = gmr_mean(mds.coupling, psi)
    start = np.asarray(follower_start, dtype=float)
    return psi, start + fraction * (np.asarray(positions, float) + mds.offset - start)


@dataclass(frozen=True, eq=False)
class MeetingStep:
    """One streaming step: ``psi (2,)``, ``desired (3,)``, ``velocity (3,)`` (m/s) and
    ``slave_next (3,)`` (explicit Euler, m)."""

    psi: np.ndarray
    desired: np.ndarray
    velocity: np.ndarray
    slave_next: np.ndarray


def meeting_desired_one(mds: MeetingDS, position, velocity, origin, follower_start
                        ) -> tuple[np.ndarray, np.ndarray]:
    """Single-query :func:`meeting_desired`: ``Psi (2,)`` and ``x_F^d (3,)`` for one leader
    ``position, velocity (3,)`` (the live loop's path)."""
    position = np.asarray(position, dtype=float)
    psi = mds.phase(position[None, :], np.asarray(velocity, float)[None, :], origin)[0]
    fraction = float(gmr_mean_one(mds.coupling, psi)[0])
    start = np.asarray(follower_start, dtype=float)
    return psi, start + fraction * (position + mds.offset - start)


def meeting_command(mds: MeetingDS, x_slave, desired) -> np.ndarray:
    """The follower velocity ``alpha f_F(beta (x_F - x_F^d))`` ``(3,)`` (m/s) at ``x_slave``."""
    error = mds.beta * (np.asarray(x_slave, dtype=float) - desired) + mds.slave.attractor
    return mds.alpha * seds_velocity_one(mds.slave, error)


def meeting_step(mds: MeetingDS, position, velocity, origin, follower_start, x_slave,
                 dt: float) -> MeetingStep:
    """Advance the follower hand ``x_slave (3,)`` by ``dt`` (s) given the observed leader
    ``position, velocity (3,)``, its movement's ``origin`` and ``follower_start`` (m, m/s)."""
    psi, desired = meeting_desired_one(mds, position, velocity, origin, follower_start)
    command = meeting_command(mds, x_slave, desired)
    return MeetingStep(psi, desired, command, np.asarray(x_slave, dtype=float) + dt * command)


def meeting_rollout(mds: MeetingDS, t, positions, velocities, origin, follower_start
                    ) -> np.ndarray:
    """The follower hand ``(n, 3)`` (m) driven from ``follower_start`` along a leader movement
    sampled at ``t (n,)`` (s), ``positions, velocities (n, 3)``, begun at ``origin`` (explicit
    Euler; rows with a non-finite leader state hold the hand still)."""
    t = np.asarray(t, dtype=float)
    x = np.array(follower_start, dtype=float)
    out = np.empty((t.size, 3))
    for i in range(t.size):
        out[i] = x
        if i + 1 < t.size and np.all(np.isfinite(positions[i])) and np.all(
                np.isfinite(velocities[i])):
            x = meeting_step(mds, positions[i], velocities[i], origin, follower_start, x,
                             t[i + 1] - t[i]).slave_next
    return out
