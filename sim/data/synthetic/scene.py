"""The seated-dyad scene: per-dyad geometry of the table, the partners, the tower and the
handover point, sampled from documented population distributions.

World frame (m): origin on the floor under the table centre, z up, +y from the leader toward the
follower, +x to the leader's right. The leader sits at ``y = -distance / 2`` facing +y, the
follower at ``y = +distance / 2`` facing -y; both use their right hand, so the leader's rests at
``x > 0`` and the follower's at ``x < 0``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["SCENE_PARAMETERS", "Dyad", "sample_dyad"]

#: Population distributions of the scene (mean, sd), metres unless stated. Documented with their
#: sources in ``datasets/hhi/README.md``.
SCENE_PARAMETERS = {
    "partner_distance_m": (1.20, 0.08),
    "table_height_m": (0.74, 0.01),
    "rest_forward_m": (0.28, 0.03),
    "rest_lateral_m": (0.17, 0.03),
    "rest_height_above_table_m": (0.035, 0.005),
    "handover_height_above_table_m": (0.28, 0.03),
    "handover_offset_from_midpoint_y_m": (0.0, 0.03),
    "handover_offset_x_m": (0.0, 0.03),
    "grip_offset_m": (0.06, 0.008),
    "tower_toward_leader_m": (0.09, 0.02),
    "tower_offset_x_m": (0.04, 0.02),
    "tower_height_m": (0.08, 0.01),
    "place_wrist_above_object_m": (0.03, 0.005),
    "place_wrist_behind_object_m": (0.06, 0.008),
    "object_half_height_m": (0.03, 0.0),
}


@dataclass(frozen=True, eq=False)
class Dyad:
    """One pair of partners at the table; fixed for all of the dyad's trials.

    All positions are ``(3,)`` float64 read-only arrays in the world frame (m).

    Parameters
    ----------
    name : str
        The subject name used in the manifest, e.g. ``"dyad03"``.
    leader_rest, follower_rest : ndarray, shape (3,)
        Mean rest positions of the right wrists on the table.
    handover_point : ndarray, shape (3,)
        Mean position of the object at the exchange.
    place_point : ndarray, shape (3,)
        Position of the object when set on the tower.
    grip_offset : float
        Distance (m) along y from the object's centre to each wrist marker at the exchange.
    place_wrist_offset : ndarray, shape (3,)
        Leader wrist minus object centre when placing (behind and above it).
    duration_s : float
        The leader's typical reach duration (s) for a handover.
    lateral_bias_m : float
        The dyad's habitual sideways bow of the path (m).
    """

    name: str
    leader_rest: np.ndarray
    follower_rest: np.ndarray
    handover_point: np.ndarray
    place_point: np.ndarray
    grip_offset: float
    place_wrist_offset: np.ndarray
    duration_s: float
    lateral_bias_m: float

    def __post_init__(self):
        for name in ("leader_rest", "follower_rest", "handover_point", "place_point",
                     "place_wrist_offset"):
            value = np.array(getattr(self, name), dtype=np.float64)
            if value.shape != (3,):
                raise ValueError(f"{name}: expected shape (3,), got {value.shape}")
            value.setflags(write=False)
            object.__setattr__(self, name, value)


def _draw(rng: np.random.Generator, key: str) -> float:
    mean, sd = SCENE_PARAMETERS[key]
    return float(rng.normal(mean, sd))


def sample_dyad(rng: np.random.Generator, name: str) -> Dyad:
    """Draw one dyad's geometry and habits.

    Parameters
    ----------
    rng : numpy.random.Generator
    name : str
        Subject name.

    Returns
    -------
    Dyad
    """
    distance = _draw(rng, "partner_distance_m")
    table = _draw(rng, "table_height_m")
    leader_y, follower_y = -distance / 2.0, distance / 2.0
    leader_rest = [_draw(rng, "rest_lateral_m"), leader_y + _draw(rng, "rest_forward_m"),
                   table + _draw(rng, "rest_height_above_table_m")]
    follower_rest = [-_draw(rng, "rest_lateral_m"), follower_y - _draw(rng, "rest_forward_m"),
                     table + _draw(rng, "rest_height_above_table_m")]
    handover = [_draw(rng, "handover_offset_x_m"),
                _draw(rng, "handover_offset_from_midpoint_y_m"),
                table + _draw(rng, "handover_height_above_table_m")]
    tower_top = table + _draw(rng, "tower_height_m")
    place = [_draw(rng, "tower_offset_x_m"), -_draw(rng, "tower_toward_leader_m"),
             tower_top + SCENE_PARAMETERS["object_half_height_m"][0]]
    place_wrist_offset = [0.0, -_draw(rng, "place_wrist_behind_object_m"),
                          _draw(rng, "place_wrist_above_object_m")]
    # Reach durations around 1 s, person to person (see the README's sources).
    duration = float(np.clip(rng.normal(1.0, 0.10), 0.75, 1.3))
    return Dyad(name, np.array(leader_rest), np.array(follower_rest), np.array(handover),
                np.array(place), _draw(rng, "grip_offset_m"), np.array(place_wrist_offset),
                duration, float(rng.normal(0.0, 0.015)))
