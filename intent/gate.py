"""The coupling gate: a small explicit state machine over the leader's movement.

::

    idle      --(hand starts moving)------------------------------> observing
    observing --(decision handover, hand approaching)-------------> handover (engaged)
    observing --(decision place)----------------------------------> place
    handover  --(decision place)----------------------------------> place
    handover  --(hand no longer approaching)----------------------> observing
    place     --(decision handover, hand approaching)-------------> handover (engaged)
    place     --(decision handover, hand not approaching)---------> observing
    any       --(hand back at rest where the movement began, or stream lost)--> idle (reset)

Only the ``handover`` phase engages the coupling: the robot never reaches out while the decision
is ``undecided`` or ``place``, nor while the hand is no nearer the handover point than where its
movement began (``approaching`` false: a hand drawn back toward the person, whatever the
evidence says, is not handing anything over). The recognizer's two thresholds give the
hysteresis (a decision flips only when the evidence crosses the *other* threshold); the gate
adds that a movement ends, and the evidence is reset, only when the hand has been still for
``rest_time_s`` within ``rest_radius_m`` of the point where the movement began, or when no
measurement has arrived for ``stream_timeout_s`` (missing samples, or a gap with none at all
before the next). A hand that stops at the handover point therefore
stays engaged. A movement that is not engaged and comes to rest elsewhere (a placement, done) is
*settled*: the evidence is frozen until the hand is back where the movement began, so that the
person bringing the object back from the tower cannot add up to a handover, or until it goes
on, more than :data:`REACH_ON_M` further from where the movement began than where it came to
rest: a reach paused on the way (a person who hesitates mid-reach, then hands the object over).

*Still* is judged on where the filtered hand goes, not on its speed: it has stayed within
``rest_speed * rest_time_s`` of one point for ``rest_time_s`` (slower than ``rest_speed`` on
average over that time). The filtered speed of a wrist at rest is the marker noise's (with the
0.77 mm fitted to the shipped dataset, above ``rest_speed`` on 19 % of the samples, the longest
run below it 0.36 s in 19 s), so a test of each sample's speed hardly ever saw a hand at rest: a
placement was not settled, the return from it added up to a handover, and the movement did not
end where it began, its decision and evidence carried into the next.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamics._checks import finite_number

__all__ = ["PHASES", "GateConfig", "GateState", "gate_initial_state", "gate_step"]

PHASES = ("idle", "observing", "handover", "place")


#: Largest value each setting may take (SI units): a gate that waits longer, or counts a
#: faster hand as still, would keep a robot engaged on a hand it no longer follows.
MAX_MOVING_SPEED_M_S = 5.0
MAX_REST_TIME_S = 10.0
MAX_REST_RADIUS_M = 2.0
MAX_STREAM_TIMEOUT_S = 2.0
#: A settled movement goes on (its evidence counts again) once the hand is this much (m)
#: further from where the movement began than where it came to rest: a reach paused on the
#: way, not the hand bringing a placed object back (lifted off the tower, it comes no more
#: than a few centimetres further out).
REACH_ON_M = 0.05


@dataclass(frozen=True, eq=False)
class GateConfig:
    """Attributes: ``moving_speed`` (m/s, in ``(0, MAX_MOVING_SPEED_M_S]``) and ``rest_speed``
    (m/s, in ``(0, moving_speed)``), ``rest_time_s``, ``rest_radius_m`` and
    ``stream_timeout_s``, each finite, positive and at most its ``MAX_*`` bound; anything else
    raises ValueError."""

    moving_speed: float
    rest_speed: float
    rest_time_s: float = 0.3
    rest_radius_m: float = 0.10
    stream_timeout_s: float = 0.5

    def __post_init__(self):
        bounds = {"moving_speed": MAX_MOVING_SPEED_M_S, "rest_time_s": MAX_REST_TIME_S,
                  "rest_radius_m": MAX_REST_RADIUS_M, "stream_timeout_s": MAX_STREAM_TIMEOUT_S}
        for name, bound in bounds.items():
            object.__setattr__(self, name, finite_number(name, getattr(self, name), 0.0, bound,
                                                         low_open=True))
        object.__setattr__(self, "rest_speed", finite_number(
            "rest_speed", self.rest_speed, 0.0, self.moving_speed, low_open=True,
            high_open=True))


@dataclass(frozen=True, eq=False)
class GateState:
    """Attributes: ``phase``; ``origin`` (3,) where the movement began (m, NaN when idle);
    ``still_since`` (s) and ``still_at`` (3,) (m): since when the hand has stayed within
    ``rest_speed * rest_time_s`` of ``still_at`` (NaN when idle); ``settled_reach_m`` (m): how
    far from where the movement began the hand came to rest, away from there and not engaged
    (NaN while the movement is not :attr:`settled`)."""

    phase: str = "idle"
    origin: np.ndarray = None
    still_since: float = float("nan")
    still_at: np.ndarray = None
    settled_reach_m: float = float("nan")

    def __post_init__(self):
        if self.phase not in PHASES:
            raise ValueError(f"unknown gate phase {self.phase!r}")
        for name in ("origin", "still_at"):
            value = getattr(self, name)
            point = np.full(3, np.nan) if value is None else np.array(value, float)
            point.setflags(write=False)
            object.__setattr__(self, name, point)

    @property
    def settled(self) -> bool:
        """The movement has come to rest away from where it began (the reach is over: no more
        evidence while the hand comes no further from where the movement began than
        ``settled_reach_m`` and :data:`REACH_ON_M`)."""
        return not np.isnan(self.settled_reach_m)

    @property
    def engaged(self) -> bool:
        """Whether the coupling drives the robot."""
        return self.phase == "handover"


def gate_initial_state() -> GateState:
    return GateState()


def gate_step(config: GateConfig, state: GateState, t: float, position, speed: float,
              decision: str, time_since_sample: float,
              approaching: bool = True) -> tuple[GateState, bool]:
    """Advance the gate by one sample.

    Parameters
    ----------
    t : float
        Time (s).
    position : ndarray, shape (3,)
        Filtered hand position (m); may be NaN before the filter is initialised.
    speed : float
        Filtered hand speed (m/s): above ``moving_speed``, an idle hand starts a movement.
    decision : {"undecided", "handover", "place"}
        The recognizer's current decision.
    time_since_sample : float
        Time (s) since the last accepted measurement before this sample (a gap in the stream,
        missing samples or none at all, longer than ``stream_timeout_s`` ends the movement).
    approaching : bool
        Whether the hand is nearer the handover point than where the movement began (the
        caller's test); a ``handover`` decision engages only while it is.

    Returns
    -------
    state : GateState
    reset : bool
        True when the movement just ended: the caller resets the recognizer's evidence.
    """
    position = np.asarray(position, dtype=float)
    # Written so that a NaN time since the last sample also counts as a lost stream.
    if not time_since_sample <= config.stream_timeout_s or not np.all(np.isfinite(position)):
        return GateState(), state.phase != "idle"
    if state.phase == "idle":
        if speed > config.moving_speed:
            return GateState("observing", position), False
        return state, False
    still_since, still_at = state.still_since, state.still_at
    if (np.isnan(still_since)
            or np.linalg.norm(position - still_at) > config.rest_speed * config.rest_time_s):
        still_since, still_at = t, position
    reach = float(np.linalg.norm(position - state.origin))
    rested = t - still_since >= config.rest_time_s
    if reach < config.rest_radius_m and rested:
        return GateState(), True
    phase = ("observing" if decision == "undecided" or (decision == "handover"
                                                        and not approaching) else decision)
    # A movement that is not a handover and has come to rest away from where it began is
    # over: what the hand does next (bringing a placed object back, say) is not more of it,
    # unless it goes on further from where the movement began (a reach paused on the way).
    settled_reach = state.settled_reach_m
    if reach > settled_reach + REACH_ON_M:  # false while not settled (NaN)
        settled_reach = float("nan")
    if np.isnan(settled_reach) and rested and phase != "handover":
        settled_reach = reach
    return GateState(phase, state.origin, still_since, still_at, settled_reach), False
