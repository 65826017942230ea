"""The two couplings the handover stack can run, behind one interface.

- The meeting coupling, :class:`dynamics.meeting.MeetingDS` (the default): ``Psi = [progress,
  speed]`` of the leader's reach toward the handover point, ``[lambda, mu] = E[lambda, mu |
  Psi]``, the desired follower hand on the meeting line from where it was when the leader's
  movement began to the leader's hand plus the grip offset.
- The paper's coupling, :class:`dynamics.cds.CoupledDS` with
  :class:`dynamics.cds.ProximityHeight`: ``Psi = [proximity, height]`` of the leader's hand
  relative to the handover point, ``x_F^d = E[x_F | Psi]`` in the world frame.

Both are read from the leader's (filtered) position and velocity, where its movement began and
where the follower's hand was then (the paper's coupling uses only the position), and both
drive the follower with the same slave law ``xd_F = alpha f_F(beta (x_F - x_F^d))``
(:func:`dynamics.cds.slave_command`).
"""

from __future__ import annotations

import numpy as np

from .cds import CoupledDS, cds_desired, cds_desired_one, slave_gain_rollouts
from .meeting import MeetingDS, meeting_desired, meeting_desired_one

__all__ = ["COUPLING_KINDS", "coupling_kind", "coupling_desired", "coupling_desired_one",
           "coupled_rollout", "coupled_gain_rollouts"]

#: The couplings by name, as ``resonance train --coupling`` and the model bundle name them.
COUPLING_KINDS = ("meeting", "paper")


def coupling_kind(cds) -> str:
    """``"meeting"`` or ``"paper"``; TypeError for anything else."""
    if isinstance(cds, MeetingDS):
        return "meeting"
    if isinstance(cds, CoupledDS):
        return "paper"
    raise TypeError(f"not a coupling the handover stack runs: {type(cds).__name__}")


def coupling_desired(cds, positions, velocities, origin, follower_start
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Batched ``Psi (n, 2)`` and desired follower hand ``x_F^d (n, 3)`` (m) along a leader
    movement ``positions, velocities (n, 3)`` (m, m/s) begun at ``origin (3,)`` with the
    follower's hand at ``follower_start (3,)``."""
    if coupling_kind(cds) == "meeting":
        return meeting_desired(cds, positions, velocities, origin, follower_start)
    return cds_desired(cds, positions)


def coupling_desired_one(cds, position, velocity, origin, follower_start
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Single-query :func:`coupling_desired`: ``Psi (2,)`` and ``x_F^d (3,)`` for one leader
    ``position, velocity (3,)`` (the live loop's path)."""
    if coupling_kind(cds) == "meeting":
        return meeting_desired_one(cds, position, velocity, origin, follower_start)
    return cds_desired_one(cds, position)


def coupled_gain_rollouts(cds, t, positions, velocities, origin, follower_start, alphas
                          ) -> np.ndarray:
    """The follower hand driven from ``follower_start`` along a leader movement sampled at
    ``t (n,)`` (s), ``positions, velocities (n, 3)``, begun at ``origin``, once per speed gain
    in ``alphas``: ``(n_gains, n, 3)`` (m). Explicit Euler (:func:`dynamics.cds.
    slave_gain_rollouts`); over a step whose leader state is not finite the hand holds still."""
    positions = np.asarray(positions, dtype=float)
    velocities = np.asarray(velocities, dtype=float)
    moving = np.all(np.isfinite(positions), axis=1) & np.all(np.isfinite(velocities), axis=1)
    desired = np.zeros_like(positions)
    if moving.any():
        _, desired[moving] = coupling_desired(cds, positions[moving], velocities[moving], origin,
                                              follower_start)
    return slave_gain_rollouts(cds, t, desired, follower_start, alphas, moving)


def coupled_rollout(cds, t, positions, velocities, origin, follower_start) -> np.ndarray:
    """:func:`coupled_gain_rollouts` at the coupling's own ``alpha``: ``(n, 3)`` (m)."""
    return coupled_gain_rollouts(cds, t, positions, velocities, origin, follower_start,
                                 (cds.alpha,))[0]
