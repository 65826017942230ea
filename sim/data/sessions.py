"""Several recorded motions as one continuous wrist stream: the rest between them.

A person who places an object, then hands one over, does not teleport between the two: between
motions the hand rests where the first ended, moves to where the next starts along a
minimum-jerk path (Flash & Hogan 1985), and rests there. Used by the replay's sessions
(:mod:`sim.replay.session`) and the live publisher (:mod:`sim.live.publisher`).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rest_between"]


def rest_between(start, end, n_before: int, n_move: int, n_after: int) -> np.ndarray:
    """Positions ``(n_before + n_move + n_after, 3)`` (m): ``n_before`` samples still at
    ``start (3,)``, ``n_move`` along a minimum-jerk path to ``end (3,)`` (its last sample at
    ``end``), ``n_after`` still at ``end``."""
    start, end = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    s = np.arange(1, n_move + 1) / max(n_move, 1)
    blend = np.concatenate([np.zeros(n_before), 10 * s**3 - 15 * s**4 + 6 * s**5,
                            np.ones(n_after)])
    return start + blend[:, None] * (end - start)
