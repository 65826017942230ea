"""What happened in a trial, read from the physics (HandoverSim's failure taxonomy).

HandoverSim (Chao et al., ICRA 2022) judges a robot taking an object from a person by what the
simulation shows, not by what the controller meant: the person lets go once the robot's hand
has held the object for 0.1 s; **success** = the object then stays in the robot's hand while
the robot brings it back toward its body, held at the end; **contact** = the robot touches the
person's hand (not the object); **drop** = the object falls; **timeout** = the trial ends
without a transfer. In a placement the person puts the object down and the robot should not
move: **stayed** = its hand point never left a ball of ``OutcomeConfig.stayed_radius_m``
around its rest position, else **reached**. A hand that begins the trial outside that ball (a
replay's next trial: bringing back what it took in the one before) is judged by how far it
goes out again beyond its closest approach to rest, until it is back in the ball. A handover's
outcome is the first failure in time (contact or drop), else success if the object was
transferred and is held at the end, else timeout.

:class:`TrialMonitor` collects the events of one trial from the scene at every control tick;
:meth:`TrialMonitor.outcome` applies the rules above.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .config import OutcomeConfig

__all__ = ["OUTCOMES", "TrialMonitor"]

OUTCOMES = ("success", "contact", "drop", "timeout", "stayed", "reached")


@dataclass
class TrialMonitor:
    """Events of one trial (times in s on the session's clock, distances in m).

    Attributes
    ----------
    label : str
        ``handover`` or ``place``: which rules apply.
    rest_position : ndarray (3,)
        The robot's rest hand point.
    config : OutcomeConfig
    max_from_rest_m : float
        The hand's furthest distance from rest in the trial.
    back_offs : int
        How many times the robot's blocked hand backed off in the trial
        (:meth:`sim.robot.controller.ArmController.couple`).
    max_reach_m : float
        What a placement's outcome reads: the same for a hand that begins the trial within
        ``stayed_radius_m`` of rest; for one that begins further out (a replay's next trial),
        how far it goes out again beyond its closest approach to rest until it has come
        within that radius, its distance from rest after.
    """

    label: str
    rest_position: np.ndarray
    config: OutcomeConfig
    grasp_t: float = math.nan
    transfer_t: float = math.nan
    contact_t: float = math.nan
    drop_t: float = math.nan
    released_z: float = math.nan
    last_holder: str | None = None
    max_from_rest_m: float = 0.0
    max_reach_m: float = 0.0
    closest_m: float = math.inf
    closest_t: float = math.nan
    path_length_m: float = 0.0
    held_at_end: bool = False
    back_offs: int = 0
    keep_path: bool = True
    hand_t: list = field(default_factory=list)
    hand: list = field(default_factory=list)
    _last_hand: np.ndarray | None = None
    _nearest_rest_m: float = math.inf

    def tick(self, t: float, hand_position, hands_distance_m: float, touching: bool) -> None:
        """Record the robot's hand point ``(3,)`` (m), the distance between the robot's and
        the person's hands, and whether the robot touches the person, at time ``t``. The path
        itself (``hand_t``, ``hand``) is kept only with ``keep_path`` (a replay's figures
        need it; a live session of hours would grow without bound)."""
        hand_position = np.asarray(hand_position, dtype=float)
        if self._last_hand is not None:
            self.path_length_m += float(np.linalg.norm(hand_position - self._last_hand))
        self._last_hand = hand_position
        if self.keep_path:
            self.hand_t.append(float(t))
            self.hand.append(hand_position)
        from_rest = float(np.linalg.norm(hand_position - self.rest_position))
        self.max_from_rest_m = max(self.max_from_rest_m, from_rest)
        self._nearest_rest_m = min(self._nearest_rest_m, from_rest)
        # Until the hand has come within the stayed radius, what counts is how far it goes
        # out again from its closest approach; after, how far from rest it goes.
        back = self._nearest_rest_m if self._nearest_rest_m > self.config.stayed_radius_m \
            else 0.0
        self.max_reach_m = max(self.max_reach_m, from_rest - back)
        if hands_distance_m < self.closest_m:
            self.closest_m, self.closest_t = float(hands_distance_m), float(t)
        if touching:
            self.touched(t)

    def touched(self, t: float) -> None:
        """The robot touched the person at ``t`` (s): the first time is the contact's."""
        if math.isnan(self.contact_t):
            self.contact_t = float(t)

    def backed_off(self) -> None:
        """The robot's hand, blocked, began to back off (``back_offs`` counts them)."""
        self.back_offs += 1

    def grasped(self, t: float) -> None:
        if math.isnan(self.grasp_t):
            self.grasp_t = float(t)

    def transferred(self, t: float) -> None:
        if math.isnan(self.transfer_t):
            self.transfer_t = float(t)

    def object_state(self, t: float, object_z: float, holder: str | None) -> None:
        """Watch for a drop: an object the robot held, now held by no one, falling ``drop_m``
        below where it was let go. ``holder``: ``"person"``, ``"robot"`` or None (an object
        the person set down is not the robot's to drop)."""
        if holder is not None:
            self.released_z = math.nan
            self.last_holder = holder
            return
        if self.last_holder != "robot":
            return
        if math.isnan(self.released_z):
            self.released_z = float(object_z)
        elif self.released_z - object_z > self.config.drop_m and math.isnan(self.drop_t):
            self.drop_t = float(t)

    def outcome(self) -> str:
        """The trial's outcome, one of :data:`OUTCOMES` (see the module docstring)."""
        if self.label == "place":
            return "stayed" if self.max_reach_m <= self.config.stayed_radius_m else "reached"
        failures = [(t, name) for t, name in ((self.contact_t, "contact"),
                                              (self.drop_t, "drop")) if not math.isnan(t)]
        if failures:
            return min(failures)[1]
        if not math.isnan(self.transfer_t):
            return "success" if self.held_at_end else "drop"
        return "timeout"
