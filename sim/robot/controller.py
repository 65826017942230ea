"""The arm's Cartesian controller at ``RobotConfig.control_hz``: a hand target, then IK, then
joint position targets.

The hand target (task frame, m) is the follower DS's state: while the coupling is engaged the
pipeline's velocity command integrates into it, ``x <- x + v dt``, with ``|v|`` bounded by
``max_hand_speed_m_s``; otherwise it holds, or moves back to rest at ``rest_speed_m_s``.
Every joint target moves at most ``max_joint_speed_rad_s``. Every
target is kept where the arm reaches: a target far outside the sampled workspace
(:mod:`sim.robot.workspace`) is moved onto it, and one the damped least-squares IK
(:mod:`sim.robot.ik`, from the arm's previous solution) misses by more than
``reach_tolerance_m`` is moved to where the arm gets. The solved joint angles are the arm's
position targets (a target the joints cannot reach within their speed limit this tick also
moves to where the arm gets). The target, not the measured hand, is
what the pipeline is given as the follower's position: the DS generates the reference, the
joint controllers track it. Where the arm goes is the target shaped (a pre-grasp offset, a
clearance from the person's hand); what the arm falls short of that goal is charged to the
shaping first and to the target only for the rest, and never moves the target toward the
person's wrist (:meth:`ArmController._follow`). The joints' steps themselves keep the hand
(its hand point, fingertips and collision shape) out of balls around the person's wrist,
sliding along them (:meth:`ArmController._kept_clear`), on every path: coupled, carrying
the object, going back to rest. A hand that does not follow its
joint targets is blocked: it backs off and comes again, and blocked again gives the reach up
(:meth:`ArmController._backing_off`).
"""

from __future__ import annotations

import numpy as np

from .config import RobotConfig
from .frames import RootToTask
from .ik import DampedLeastSquaresIK, IKResult, nearest_step
from .workspace import Workspace

__all__ = ["ArmController"]

# The clearance's joint steps: aimed this far (m) outside the balls around the person's wrist
# (what the linearisation misses, at the arm's top speed under a millimetre, stays outside;
# 2 mm slid to far-side goals more often than 0 or 5 mm on the kinematic arm), and how often
# a step that the check at the new joints refuses is solved again, then halved, before the
# arm holds still.
CLEARANCE_MARGIN_M = 0.002
CLEARANCE_RESOLVES = 3
CLEARANCE_HALVINGS = 4
#: A carry whose hand target has come no nearer its point by this much (m) for this long (s)
#: has brought it as near as the arm gets (5 mm/s, against the carry's 0.25 m/s; at the edge
#: of the reach the target steps on and is drawn back to where the arm gets, a few mm).
CARRY_PROGRESS_M = 1e-3
CARRY_PROGRESS_S = 0.2


class ArmController:
    """Hand target, workspace limit and IK of the right arm (see the module docstring).

    Parameters
    ----------
    config : RobotConfig
    calibration : RootToTask
    workspace : Workspace
        In the root frame.
    ik : DampedLeastSquaresIK, optional
        Built from ``config`` if not given (the caller then need not close it: :meth:`close`
        does).

    Attributes
    ----------
    target : ndarray (3,)
        The hand target (m, task frame).
    q : ndarray (7,)
        The arm's joint targets (rad) solved for it.
    rest_position : ndarray (3,)
        The hand point at the rest pose (m, task frame).
    shoulder : ndarray (3,)
        The right shoulder (m, task frame).
    carry_position : ndarray (3,) or None
        Where a taken object is being brought (m, task frame), once the carry has begun.
    last_ik : IKResult
    clearances_m : ndarray (3,)
        How far (m) the hand point, the fingertips and the hand's collision shape are kept
        from the person's perceived wrist (:meth:`_kept_clear`).
    """

    def __init__(self, config: RobotConfig, calibration: RootToTask, workspace: Workspace,
                 ik: DampedLeastSquaresIK | None = None):
        self.config, self.calibration, self.workspace = config, calibration, workspace
        self._own_ik = ik is None
        self.ik = DampedLeastSquaresIK(config) if ik is None else ik
        self.dt = 1.0 / config.control_hz
        self.q = np.asarray(config.rest_pose_rad, dtype=float)
        self.rest_position = calibration.to_task(self.ik.forward(self.q))
        self.ik.body.set_arm(np.zeros(7))
        self.shoulder = calibration.to_task(self.ik.body.link_poses()["r_shoulder_1"][0])
        self.carry_position: np.ndarray | None = None
        # The carry's nearest approach to its point so far (m), and for how many ticks it
        # has come no nearer (carry_over).
        self._carry_nearest, self._carry_idle_ticks = np.inf, 0
        self._carry_idle_limit = round(CARRY_PROGRESS_S * config.control_hz)
        self.target = self.rest_position.copy()
        self.last_ik = IKResult(self.q, 0.0, 0)
        # Where a blocked hand is backing off to, for how many ticks more, how many times
        # it has backed off since the arm was last at rest, and for how many ticks in a
        # row the hand has lagged its joint targets.
        self._back_off: np.ndarray | None = None
        self._back_off_ticks = 0
        self._back_offs = 0
        self._lagging_ticks = 0
        # In control ticks: how long a lag makes a block, and how long a back-off lasts.
        self._blocked_ticks = round(config.blocked_s * config.control_hz)
        self._back_off_length = round(config.back_off_s * config.control_hz)
        self.clearances_m = np.array([config.person_clearance_m] * 2
                                     + [config.hand_shape_clearance_m])

    def close(self) -> None:
        if self._own_ik:
            self.ik.close()

    def _solve(self, target, wrist=None) -> np.ndarray:
        # Far outside the sampled workspace: the nearest sampled point. Then what the IK
        # reaches: a target the arm cannot reach is moved to where the arm gets, so that the
        # hand target never runs away from the hand.
        root = self.workspace.clip(self.calibration.to_root(target))
        self.last_ik = self.ik.solve(root, self.q, self.config.ik_iterations_per_tick)
        # The joints move at most max_joint_speed_rad_s toward the solution, and never take
        # the hand into the clearance around the person's wrist.
        solution = self.last_ik.q - self.q
        step = self._within_speed(solution)
        moved = step if wrist is None else self._kept_clear(step, wrist)
        self.q = self.ik.body.clip_to_limits(self.q + moved)
        if (moved is not solution
                or self.last_ik.error_m > self.config.reach_tolerance_m):
            root = self.ik.forward(self.q)
        self.target = self.calibration.to_task(root)
        return self.q

    def _within_speed(self, step) -> np.ndarray:
        """``step (7,)`` (rad) scaled down so that no joint moves faster than
        ``max_joint_speed_rad_s`` this tick (``step`` itself where none does)."""
        largest = float(np.abs(step).max())
        limit = self.config.max_joint_speed_rad_s * self.dt
        return step if largest <= limit else step * (limit / largest)

    def _kept_clear(self, step, wrist) -> np.ndarray:
        """The joint step ``(7,)`` (rad) nearest ``step (7,)`` that takes neither the hand
        point nor the fingertips into the ball of radius ``person_clearance_m`` around the
        person's perceived wrist ``wrist (3,)`` (m, task frame), nor the hand's collision
        shape within ``hand_shape_clearance_m`` of it, nor any of them deeper where the
        person has come nearer than that: the hand slides along the balls instead of cutting
        through them (a velocity constraint on the distances, linearised in the joints and
        aimed ``CLEARANCE_MARGIN_M`` outside the balls, the shape's nearest point taken as
        fixed to the hand for the tick; the joints kept within their limits,
        :meth:`_nearest_within_limits`), and each is pushed back out of its ball, at most
        ``CLEARANCE_MARGIN_M`` a tick: the hand backs away from a person who comes into
        them (the DS's state following it back, :meth:`_follow`). Checked at the new
        joints, since the linearisation may err: solved again with each distance short of
        its floor asked for 1.5 times what it fell short, then halved, and no step at all
        where nothing holds, nor where the wrist is not finite. ``step`` itself (the same
        object) where nothing constrains it."""
        wrist = np.asarray(wrist, dtype=float)
        if not np.all(np.isfinite(wrist)):
            return np.zeros(7)
        centre = self.calibration.to_root(wrist)
        self.ik.forward(self.q)
        distance, normals, jacobians = self._clearances(centre)
        radii = self.clearances_m
        floor = np.minimum(radii, distance)
        if distance[2] < 0.0:
            # The wrist inside the hand's shape: the way out may lead through the hand point
            # (a thin hand), so the hand goes the way its hand point and fingertips keep
            # clear, the shape's distance no bound on it.
            distance[2], normals[2], floor[2] = np.inf, 0.0, -np.inf
        rows = np.einsum("ki,kij->kj", normals, jacobians)
        # At most CLEARANCE_MARGIN_M outward a tick where a point is inside or near its
        # ball. (A shape out of range: no row.)
        bound = np.minimum(radii + CLEARANCE_MARGIN_M - distance, CLEARANCE_MARGIN_M)
        for _ in range(CLEARANCE_RESOLVES + 1):
            kept = self._nearest_within_limits(step, rows, bound)
            if np.any(rows @ kept < bound - 1e-12):
                # Pushes out of two balls that contradict each other: only none deeper.
                kept = self._nearest_within_limits(step, rows, np.minimum(bound, 0.0))
            kept = self._within_speed(kept)
            short = floor - self._distances_after(kept, centre)
            if np.all(short <= 0.0):
                return kept
            bound = bound + 1.5 * np.maximum(short, 0.0)
        for _ in range(CLEARANCE_HALVINGS):
            kept = 0.5 * kept
            if np.all(self._distances_after(kept, centre) >= floor):
                return kept
        return np.zeros(7)

    def _distances_after(self, step, centre) -> np.ndarray:
        """The clearance's distances ``(3,)`` (m, :meth:`_clearances`) from ``centre (3,)``
        (m, root frame) with the arm moved by ``step (7,)`` (rad)."""
        self.ik.forward(self.ik.body.clip_to_limits(self.q + step))
        return self._clearances(centre, jacobians=False)[0]

    def _nearest_within_limits(self, step, rows, bound) -> np.ndarray:
        """:func:`sim.robot.ik.nearest_step` for the joint step ``(7,)`` (rad) from
        ``self.q``, the joints kept within their limits: a joint the step would take past a
        limit is held at it and the rest solved again (joint clamping, as the IK does).
        ``step`` itself where it meets every row."""
        lower, upper = self.ik.body.lower - self.q, self.ik.body.upper - self.q
        held, value = np.zeros(7, dtype=bool), np.zeros(7)
        for _ in range(7):
            free = ~held
            kept = value.copy()
            kept[free] = nearest_step(step[free], rows[:, free],
                                      bound - rows[:, held] @ value[held])
            past = free & ((kept < lower) | (kept > upper))
            if not past.any():
                return step if np.array_equal(kept, step) else kept
            held |= past
            value[past] = np.clip(kept, lower, upper)[past]
        return value

    def _clearances(self, centre, jacobians: bool = True):
        """At the IK body's current joints, how far (m) the hand point, the fingertips and
        the hand's collision shape are from ``centre (3,)`` (m, root frame), ``(3,)`` (the
        shape's signed; infinite where it is a metre or more away), the unit directions
        ``(3, 3)`` in which moving each point takes it away from ``centre``, and the
        points' Jacobians ``(3, 3, 7)`` (m/rad; None without ``jacobians``)."""
        body = self.ik.body
        away = body.hand_extent() - centre
        distance = np.linalg.norm(away, axis=1)
        normals = away / np.maximum(distance, 1e-9)[:, None]
        shape = body.hand_shape_nearest(centre)
        if shape is None:
            point, normal, gap = None, np.zeros(3), np.inf
        else:
            point, normal, gap = shape
        blocks = None
        if jacobians:
            at = np.zeros((3, 7)) if point is None else body.hand_jacobian_at(point)
            blocks = np.concatenate([body.hand_extent_jacobians(), at[None]])
        return np.append(distance, gap), np.vstack([normals, normal]), blocks

    def couple(self, command, hand=None, wrist=None, extent=None) -> np.ndarray:
        """One tick driven by the pipeline's velocity command ``(3,)`` (m/s, task frame);
        returns the arm's joint targets (rad). With the measured hand point ``hand (3,)`` (m)
        the approach comes from the robot's side (:meth:`approach_offset`); with the person's
        perceived wrist ``wrist (3,)`` (m, the filtered leader) the arm's goal keeps the hand
        clear of it (:meth:`clear_of`; ``extent (k, 3)``: points outlining the hand, the hand
        point's motion applied to them). Both shape where the arm goes, not the DS's state,
        except in how what the arm falls short of is shared (:meth:`_follow`)."""
        command = np.asarray(command, dtype=float)
        if not np.all(np.isfinite(command)):
            return self.hold()
        speed = float(np.linalg.norm(command))
        if speed > self.config.max_hand_speed_m_s:
            command = command * (self.config.max_hand_speed_m_s / speed)
        target = self.target + self.dt * command
        blocked = hand is not None and self._backing_off(np.asarray(hand, dtype=float))
        if blocked and self.given_up:
            # Blocked again after its retries: the reach is given up, back to rest.
            return self._move_toward(self.rest_position, self.config.rest_speed_m_s, wrist)
        if blocked:
            goal = self._back_off
        else:
            goal = target if hand is None else target + self.approach_offset(target, hand)
        if wrist is not None:
            points = [goal] if extent is None or hand is None else list(
                np.asarray(extent, dtype=float) + (goal - np.asarray(hand, dtype=float)))
            goal = goal + self.clear_of(points, wrist)
        self._solve(goal, wrist)
        # Backing off, the DS's state is where the arm got: it starts again from there.
        if not blocked:
            self.target = self._follow(target, goal, wrist)
        return self.q

    def _backing_off(self, hand) -> bool:
        """Whether the hand is blocked this tick: the measured hand ``hand (3,)`` (m) has been
        ``blocked_m`` or more from where the joint targets put it for ``blocked_s`` (a
        back-off point is then set ``back_off_m`` from it the way it is held back, away from
        where its joint targets put it (down, under the raised object), and as far toward the
        robot), or a back-off set before is still under way (the hand not yet within 1 cm
        of its point, ``back_off_s`` not yet over). Past ``back_off_retries`` retries the
        reach is given up (:attr:`given_up`) until the arm is back at rest or the movement
        is over (:meth:`movement_over`)."""
        if self.given_up:
            return True
        if self._back_off is not None:
            self._back_off_ticks -= 1
            if self._back_off_ticks <= 0 or np.linalg.norm(hand - self._back_off) < 0.01:
                self._back_off = None
            return self._back_off is not None
        commanded = self.calibration.to_task(self.ik.forward(self.q))
        held = hand - commanded  # the way whatever blocks the hand holds it back
        lag = float(np.linalg.norm(held))
        self._lagging_ticks = self._lagging_ticks + 1 if lag > self.config.blocked_m else 0
        if self._lagging_ticks < self._blocked_ticks:
            return False
        self._lagging_ticks = 0
        self._back_off = hand + self.config.back_off_m * (self._toward_robot(hand) + held / lag)
        self._back_off_ticks = self._back_off_length
        self._back_offs += 1
        return True

    def _follow(self, state, goal, wrist=None) -> np.ndarray:
        """The DS's state ``(3,)`` (m) once the arm, sent toward ``goal (3,)`` (m: the state
        ``state (3,)`` plus the shaping), got to ``self.target``. What the arm fell short of
        its goal is charged to the shaping first (along it, up to its length), to the state
        only for the rest: a state the arm cannot follow slides along what the arm reaches,
        and a shaping it could not follow (a joint at its speed limit, the goal out of
        reach) does not push the state back. With the person's perceived wrist ``wrist
        (3,)`` (m), what is charged to the state never moves it toward the wrist (the
        command may: its own goal is the person's hand). The state stays within the
        shaping's length of where the arm got: the hand target never runs away from the
        hand."""
        shaping = np.asarray(goal, dtype=float) - state
        short = np.asarray(goal, dtype=float) - self.target
        length = float(np.linalg.norm(shaping))
        if length < 1e-12:
            return state - short
        along = shaping / length
        charged = short - along * min(max(float(short @ along), 0.0), length)
        if wrist is not None and np.all(np.isfinite(wrist)):
            toward = np.asarray(wrist, dtype=float) - state
            distance = float(np.linalg.norm(toward))
            if distance > 1e-9:
                toward = toward / distance
                charged = charged - toward * min(float(charged @ toward), 0.0)
        lead = state - charged - self.target
        spread = float(np.linalg.norm(lead))
        return self.target + (lead if spread <= length else lead * (length / spread))

    def clear_of(self, points, wrist) -> np.ndarray:
        """The shift ``(3,)`` (m) of the arm's goal that takes every one of ``points`` (each
        ``(3,)``, where the hand point and the fingertips would go) out of the ball of radius
        ``person_clearance_m`` around the person's wrist ``wrist (3,)`` (m), and
        ``CLEARANCE_MARGIN_M`` beyond, where the joint steps aim (:meth:`_kept_clear`), each
        pushed straight away from it; zero when none is inside. The hand never aims into the
        person's hand (the coupling's own target, the wrist plus the grip offset, lies
        outside the ball)."""
        wrist = np.asarray(wrist, dtype=float)
        shift = np.zeros(3)
        if not np.all(np.isfinite(wrist)):
            return shift
        radius = self.config.person_clearance_m + CLEARANCE_MARGIN_M
        for point in points:
            away = np.asarray(point, dtype=float) + shift - wrist
            distance = float(np.linalg.norm(away))
            if 1e-9 < distance < radius:
                shift = shift + away * (radius / distance - 1.0)
        return shift

    def approach_offset(self, target, hand) -> np.ndarray:
        """The pre-grasp offset ``(3,)`` (m) added to the hand target for the arm (not to the
        DS's state): ``approach_back_m`` horizontally toward the robot's shoulder while the
        hand is ``approach_band_m`` or more below the target, fading to none when level. The
        hand rises on the robot's side of the object and closes in from there, instead of
        meeting the held object from below."""
        below = float(target[2] - np.asarray(hand, dtype=float)[2])
        weight = min(max(below / self.config.approach_band_m, 0.0), 1.0)
        return weight * self.config.approach_back_m * self._toward_robot(target)

    def _toward_robot(self, point) -> np.ndarray:
        """The horizontal unit vector ``(3,)`` from ``point (3,)`` (m) toward the robot's
        shoulder."""
        back = self.shoulder - np.asarray(point, dtype=float)
        back[2] = 0.0
        return back / max(float(np.linalg.norm(back)), 1e-9)

    def move_toward(self, point, speed_m_s: float, wrist=None) -> np.ndarray:
        """One tick moving the target straight toward ``point (3,)`` (m) at ``speed_m_s``
        (not coupled: a back-off under way ends). With the person's perceived wrist ``wrist
        (3,)`` (m) the joints keep the hand clear of it as when coupled (:meth:`_kept_clear`:
        the hand slides along the balls, and backs out of them); a wrist that is not finite
        (none perceived, or not lately) does not hold the arm here, it goes on."""
        self._back_off, self._lagging_ticks = None, 0
        return self._move_toward(point, speed_m_s, wrist)

    def _move_toward(self, point, speed_m_s: float, wrist=None) -> np.ndarray:
        step = np.asarray(point, dtype=float) - self.target
        distance = float(np.linalg.norm(step))
        reach = speed_m_s * self.dt
        known = wrist is not None and bool(np.all(np.isfinite(wrist)))
        return self._solve(self.target + (step if distance <= reach else step * reach / distance),
                           wrist if known else None)

    def go_to_rest(self, wrist=None) -> np.ndarray:
        """One tick toward the rest position at ``rest_speed_m_s``, the hand kept clear of
        the person's perceived wrist ``wrist (3,)`` (m; :meth:`move_toward`); once there, a
        reach given up may begin again."""
        self.carry_position = None
        q = self.move_toward(self.rest_position, self.config.rest_speed_m_s, wrist)
        if self.at_rest:
            self._back_offs = 0
        return q

    def carry(self, wrist=None) -> np.ndarray:
        """One tick bringing the hand (and a taken object) back toward the robot at
        ``rest_speed_m_s``: ``carry_back_m`` from where it was when the carry began,
        horizontally toward the shoulder, or as near it as the arm gets (:attr:`carry_over`),
        the hand kept clear of the person's perceived wrist ``wrist (3,)`` (m;
        :meth:`move_toward`)."""
        if self.carry_position is None:
            self.carry_position = (self.target
                                   + self.config.carry_back_m * self._toward_robot(self.target))
            self._carry_nearest, self._carry_idle_ticks = np.inf, 0
        q = self.move_toward(self.carry_position, self.config.rest_speed_m_s, wrist)
        distance = float(np.linalg.norm(self.target - self.carry_position))
        if distance < self._carry_nearest - CARRY_PROGRESS_M:
            self._carry_nearest, self._carry_idle_ticks = distance, 0
        else:
            self._carry_idle_ticks += 1
        return q

    def hold(self) -> np.ndarray:
        """One tick holding the target where it is."""
        return self.q

    @property
    def back_offs(self) -> int:
        """How many times a blocked hand has backed off since the arm last went back to
        rest, or the last movement was over."""
        return self._back_offs

    @property
    def given_up(self) -> bool:
        """Whether the reach is given up: blocked again after ``back_off_retries`` retries
        (until the arm is back at rest or the movement is over)."""
        return self._back_offs > self.config.back_off_retries

    @property
    def carry_over(self) -> bool:
        """Whether the carry has brought the target to its point, or as near as the arm gets:
        within 1 mm of it, or no :data:`CARRY_PROGRESS_M` nearer for
        :data:`CARRY_PROGRESS_S` (the point, so close to the shoulder, is often out of the
        arm's reach). False before a carry has begun."""
        if self.carry_position is None:
            return False
        return (self._carry_idle_ticks >= self._carry_idle_limit
                or bool(np.linalg.norm(self.target - self.carry_position) < 1e-3))

    def movement_over(self) -> None:
        """The person's movement is over (the gate idle): a reach given up may begin again in
        the next, as it may once the arm is back at rest."""
        self._back_offs = 0

    @property
    def at_rest(self) -> bool:
        """Whether the target is at the rest position."""
        return bool(np.linalg.norm(self.target - self.rest_position) < 1e-6)
