"""The coupling gate: a small explicit state machine over the leader's movement.

::

    idle --(hand starts moving)--> observing --(decision handover)--> handover (coupling engaged)
                                       |  ^                              |
                                       |  +---(decision place)--- place <+ (decision place)
                                       +------(decision place)----> place
    any --(hand back at rest near where the movement began, or stream lost)--> idle (reset)

Only the ``handover`` phase engages the coupling: the robot never reaches out while the decision
is ``undecided`` or ``place``. The recognizer's two thresholds give the hysteresis (a decision
flips only when the evidence crosses the *other* threshold); the gate adds that a movement ends,
and the evidence is reset, only when the hand has been still for ``rest_time_s`` within
``rest_radius_m`` of the point where the movement began, or when no sample has arrived for
``stream_timeout_s``. A hand that stops at the handover point therefore stays engaged.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PHASES", "GateConfig", "GateState", "gate_initial_state", "gate_step"]

PHASES = ("idle", "observing", "handover", "place")


@dataclass(frozen=True, eq=False)
class GateConfig:
    """Attributes: ``moving_speed`` and ``rest_speed`` (m/s, rest < moving), ``rest_time_s``,
    ``rest_radius_m`` and ``stream_timeout_s``."""

    moving_speed: float
    rest_speed: float
    rest_time_s: float = 0.3
    rest_radius_m: float = 0.10
    stream_timeout_s: float = 0.5

    def __post_init__(self):
        if not 0.0 < self.rest_speed < self.moving_speed:
            raise ValueError(f"need 0 < rest_speed < moving_speed, got {self.rest_speed}, "
                             f"{self.moving_speed}")
        if min(self.rest_time_s, self.rest_radius_m, self.stream_timeout_s) <= 0.0:
            raise ValueError("rest_time_s, rest_radius_m and stream_timeout_s must be > 0")


@dataclass(frozen=True, eq=False)
class GateState:
    """Attributes: ``phase``; ``origin`` (3,) where the movement began (m, NaN when idle);
    ``still_since`` (s, NaN while moving)."""

    phase: str = "idle"
    origin: np.ndarray = None
    still_since: float = float("nan")

    def __post_init__(self):
        if self.phase not in PHASES:
            raise ValueError(f"unknown gate phase {self.phase!r}")
        origin = np.full(3, np.nan) if self.origin is None else np.array(self.origin, float)
        origin.setflags(write=False)
        object.__setattr__(self, "origin", origin)

    @property
    def engaged(self) -> bool:
        """Whether the coupling drives the robot."""
        return self.phase == "handover"


def gate_initial_state() -> GateState:
    return GateState()


def gate_step(config: GateConfig, state: GateState, t: float, position, speed: float,
              decision: str, time_since_sample: float) -> tuple[GateState, bool]:
    """Advance the gate by one sample.

    Parameters
    ----------
    t : float
        Time (s).
    position : ndarray, shape (3,)
        Filtered hand position (m); may be NaN before the filter is initialised.
    speed : float
        Filtered hand speed (m/s).
    decision : {"undecided", "handover", "place"}
        The recognizer's current decision.
    time_since_sample : float
        Time (s) since the last accepted measurement.

    Returns
    -------
    state : GateState
    reset : bool
        True when the movement just ended: the caller resets the recognizer's evidence.
    """
    position = np.asarray(position, dtype=float)
    if time_since_sample > config.stream_timeout_s or not np.all(np.isfinite(position)):
        return GateState(), state.phase != "idle"
    if state.phase == "idle":
        if speed > config.moving_speed:
            return GateState("observing", position), False
        return state, False
    still_since = state.still_since
    if speed < config.rest_speed:
        still_since = t if np.isnan(still_since) else still_since
    else:
        still_since = float("nan")
    near_origin = np.linalg.norm(position - state.origin) < config.rest_radius_m
    if near_origin and not np.isnan(still_since) and t - still_since >= config.rest_time_s:
        return GateState(), True
    phase = "observing" if decision == "undecided" else decision
    return GateState(phase, state.origin, still_since), False
