"""The meeting coupling: a coupled DS whose follower goes to meet the leader's hand.

The paper's coupling (:mod:`dynamics.cds`) learns where the follower's hand is, in the world,
as a function of where the leader's hand is. That map also learns the training partners' seats:
a follower who sits 8 cm further back, or a handover 4 cm off the mean point, is pulled toward
the training follower's path. Here the coupling GMM learns only *how far along* its reach the
follower is, and how far its path rises above the straight line, as a function of the leader's
phase, and the geometry comes from the two hands:

    Psi(x_L, xd_L, o)  = [1 - |x_L - h| / |o - h|,  |xd_L|]        (progress, speed)
    [lambda, mu]       = E[lambda, mu | Psi]                        (GMR, 2 -> 2)
    c                  = x_L + delta - x_F0                         (the meeting line)
    x_F^d              = x_F0 + lambda c + mu |c| u_c
    xd_F               = alpha f_F(beta (x_F - x_F^d))              (as the paper's eq. 4)

with ``h`` the handover point, ``o`` where the leader's movement began, ``x_F0`` where the
follower's hand was then, ``delta`` the mean offset of the follower's hand from the leader's at
the exchange (the grip: both hold the same object) and ``u_c`` the unit vector of world up
(+z) made orthogonal to ``c``. Progress is 0 at the origin and 1 at the handover point; the
speed tells the accelerating from the decelerating half of the reach, so ``(progress, speed)``
is the phase of the leader's reach whatever its length. ``lambda`` is the follower's fraction
of the way along the meeting line and ``mu`` its rise above it, both in units of ``|c|``: a
reaching hand lifts off the table and heads for where the exchange will be, above the
leader's hand early in its reach (on the shipped dataset, the rise alone lowers the held-out
coupling RMSE of dyad07/08 from 3.1 to 2.7 cm, the robot moving once the gate engages). Once
the leader stops, ``lambda -> 1`` and ``mu -> 0``: the follower converges to the leader's hand
plus ``delta``, wherever the exchange happens.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ._checks import finite_point, readonly
from .cds import checked_gains
from .gmr import GMRConditioner, gmr_mean, gmr_mean_one
from .seds import SEDSParams, seds_velocity_one

__all__ = ["LeaderPhase", "MeetingDS", "meeting_line", "meeting_fractions", "meeting_path",
           "meeting_desired",
           "meeting_desired_one", "meeting_command", "meeting_step", "MeetingStep",
           "meeting_rollout"]

#: Progress is measured against at least this origin-to-handover-point distance (m), so that a
#: movement beginning at the handover point does not divide by zero.
MIN_REACH_M = 0.05
#: World up, the direction the follower's path rises in (the capture frame is z up).
UP = readonly(np.array([0.0, 0.0, 1.0]))


@dataclass(frozen=True, eq=False)
class LeaderPhase:
    """``Psi = [progress, speed]`` of the leader's reach toward the handover point ``center``
    ``(3,)`` (m, world)."""

    center: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "center", finite_point("handover point", self.center, 3))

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
        ``E[lambda, mu | Psi]``: 2 inputs, 2 outputs.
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
        object.__setattr__(self, "offset", finite_point("grip offset", self.offset, 3))
        if self.coupling.n_in != 2 or self.coupling.n_out != 2:
            raise ValueError(f"the meeting coupling maps 2 inputs to 2 outputs, got "
                             f"{self.coupling.n_in} -> {self.coupling.n_out}")
        if self.slave.n_dims != 3:
            raise ValueError(f"the follower DS must be 3-D, got {self.slave.n_dims}")
        alpha, beta = checked_gains(self.alpha, self.beta)
        object.__setattr__(self, "alpha", alpha)
        object.__setattr__(self, "beta", beta)


def meeting_line(leader, follower_start, offset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The meeting line ``c = x_L + offset - x_F0`` ``(n, 3)`` (m) for leader positions ``leader
    (n, 3)``, its length ``(n,)`` and ``u_c (n, 3)``: world up (+z) made orthogonal to ``c``,
    unit length (zero where ``c`` is vertical)."""
    line = (np.atleast_2d(np.asarray(leader, dtype=float)) + np.asarray(offset, dtype=float)
            - np.asarray(follower_start, dtype=float))
    length = np.linalg.norm(line, axis=1)
    along = line / np.maximum(length, 1e-12)[:, None]
    up = UP - along[:, 2:3] * along
    norm = np.linalg.norm(up, axis=1)
    up = np.where((norm > 1e-9)[:, None], up / np.maximum(norm, 1e-12)[:, None], 0.0)
    return line, length, up


def meeting_fractions(leader, follower, follower_start, offset) -> np.ndarray:
    """Training targets ``(n, 2)``: ``[lambda, mu]`` of ``follower (n, 3)`` on the meeting line
    from ``follower_start (3,)`` to the leader's hand ``leader (n, 3)`` plus ``offset`` (all m):
    ``lambda = (x_F - x_F0) . c / |c|^2``, ``mu = (x_F - x_F0) . u_c / |c|``
    (:func:`meeting_line`)."""
    line, length, up = meeting_line(leader, follower_start, offset)
    moved = np.atleast_2d(np.asarray(follower, dtype=float)) - np.asarray(follower_start, float)
    scale = np.maximum(length, 1e-6)
    return np.column_stack([np.sum(moved * line, axis=1) / scale ** 2,
                            np.sum(moved * up, axis=1) / scale])


def _desired(fractions, line, length, up, follower_start) -> np.ndarray:
    """``x_F^d = x_F0 + lambda c + mu |c| u_c`` ``(n, 3)`` from ``fractions (n, 2)``."""
    return (np.asarray(follower_start, dtype=float) + fractions[:, :1] * line
            + (fractions[:, 1] * length)[:, None] * up)


def meeting_path(fractions, leader, follower_start, offset) -> np.ndarray:
    """The follower path ``(n, 3)`` (m) with the meeting fractions ``fractions (n, 2)``
    (``[lambda, mu]``, :func:`meeting_fractions`) on the meeting line from ``follower_start
    (3,)`` to ``leader (n, 3)`` plus ``offset``: the inverse of :func:`meeting_fractions`, and
    the way one follower's path is carried onto another's (a robot's shorter arm, say)."""
    return _desired(np.atleast_2d(np.asarray(fractions, dtype=float)),
                    *meeting_line(leader, follower_start, offset), follower_start)


def meeting_desired(mds: MeetingDS, positions, velocities, origin, follower_start
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Batched ``Psi (n, 2)`` and ``x_F^d (n, 3)`` along a leader movement ``positions,
    velocities (n, 3)`` that began at ``origin (3,)`` with the follower at ``follower_start``."""
    psi = mds.phase(positions, velocities, origin)
    fractions = gmr_mean(mds.coupling, psi)
    return psi, _desired(fractions, *meeting_line(positions, follower_start, mds.offset),
                         follower_start)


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
    fractions = gmr_mean_one(mds.coupling, psi)[None, :]
    return psi, _desired(fractions, *meeting_line(position, follower_start, mds.offset),
                         follower_start)[0]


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
