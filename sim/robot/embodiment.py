"""The follower pipeline embodied: streamed wrist samples in, the simulated iCub acting.

:class:`EmbodiedFollower` owns the pipeline state, the scene (:mod:`sim.robot.scene`) and the
arm controller (:mod:`sim.robot.controller`), and runs them on one explicit clock, so that the
same object serves offline replay (simulated time, as fast as possible) and live sessions (the
wall clock):

- :meth:`sample` runs one pipeline step on a wrist sample (the follower's position given to
  the pipeline is the controller's hand target, the DS state);
- :meth:`advance` moves the person's hand and runs physics steps (``physics_hz``) and control
  ticks (``control_hz``) up to a time (replay);
- :meth:`live_command` runs one control tick at once and :meth:`catch_up` the physics up to a
  time within a budget (a live session: the command never waits for the simulated world).

At each control tick the robot does one of: hold the object while the person still holds it
too, then bring it back toward the robot once the person has let go; follow the coupling's
command while the gate is engaged (the hand closes on the object when it is within the grasp
distance), once per movement: a hand that has taken the object does not reach again before the
gate is idle, even if the object went back to the person (a replay's next trial) or was
dropped; hold still while the caller says the stream is stale (``hold=True`` in
:meth:`live_command`: the live watchdog), or, in a replay, while engaged on a command older
than :data:`~intent.pipeline.COMMAND_FRESH_S` (a gap with no samples); otherwise go back to
rest. Only an engaged handover moves the hand away from rest. On every path that moves it
the arm's joints keep the hand clear of the person's perceived wrist
(:meth:`sim.robot.controller.ArmController._kept_clear`). The person lets go of the object
once the robot has held it for ``release_after_s``, takes back an object set down on the
tower after resting at it ``pick_up_after_s`` more (the paper's place and pick-up), and puts
it down on the tower when resting with it just above the tower's top.
"""

from __future__ import annotations

import math
from collections import deque
from contextlib import nullcontext
from dataclasses import dataclass

import numpy as np

from intent.bundle import HandoverModel
from intent.pipeline import COMMAND_FRESH_S, StepRecord, pipeline_initial_state, pipeline_step

from .config import OutcomeConfig, RobotConfig, SceneConfig
from .controller import ArmController
from .frames import RootToTask, default_calibration
from .ik import DampedLeastSquaresIK
from .outcome import TrialMonitor
from .scene import HandoverScene
from .workspace import Workspace, map_workspace

__all__ = ["ArmKit", "EmbodiedFollower", "prepare_robot"]

_NAN3 = np.full(3, np.nan)
_NAN3.setflags(write=False)


@dataclass(frozen=True, eq=False)
class ArmKit:
    """What every trial with the same robot and model shares: the IK solver (and its
    kinematic model), the reachable workspace (root frame) and the calibration. Built once
    by :func:`prepare_robot` (loading the URDF and mapping the workspace take about a
    second); close it when done."""

    ik: DampedLeastSquaresIK
    workspace: Workspace
    calibration: RootToTask

    def close(self) -> None:
        self.ik.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def prepare_robot(model: HandoverModel, config: RobotConfig, rng: np.random.Generator,
                  calibration: RootToTask | None = None) -> ArmKit:
    """The :class:`ArmKit` of ``model``: ``calibration`` if given, else the default one
    (:func:`sim.robot.frames.default_calibration`)."""
    ik = DampedLeastSquaresIK(config)
    try:
        workspace = map_workspace(config, rng, ik.body)
        if calibration is None:
            calibration, _ = default_calibration(config, workspace, model.handover_point,
                                                 model.cds.slave.attractor)
    except BaseException:
        ik.close()
        raise
    return ArmKit(ik, workspace, calibration)


class EmbodiedFollower:
    """See the module docstring.

    Parameters
    ----------
    model : HandoverModel
    kit : ArmKit
        From :func:`prepare_robot` (not closed here).
    lowest_wrist_z : float
        Lowest wrist height (m) of the session (sets the table).
    wrist_start : array_like (3,)
        The person's wrist at the start (m).
    robot_config, scene_config, outcome_config : optional
    gui : bool
    tracer : object or tuple of objects, optional
        Observers with ``step(record)``, ``tick(t, follower)`` and/or ``trial_end(t,
        monitor)`` (see :mod:`sim.trace`); None costs nothing.
    place_point : array_like (3,), optional
        Where this person's wrist puts objects down (m): the tower goes under the object
        there. A replay knows it from the session's placements
        (:func:`sim.replay.session.placement_wrist`); by default (a live session, which does
        not) the model's learned place point, the training placements' end.
    """

    def __init__(self, model: HandoverModel, kit: ArmKit, lowest_wrist_z: float, wrist_start,
                 robot_config: RobotConfig | None = None,
                 scene_config: SceneConfig | None = None,
                 outcome_config: OutcomeConfig | None = None, gui: bool = False, tracer=None,
                 place_point=None):
        self.model = model
        self.robot_config = robot_config or RobotConfig()
        self.outcome_config = outcome_config or OutcomeConfig()
        self.scene = HandoverScene(self.robot_config, scene_config or SceneConfig(),
                                   self.outcome_config, kit.calibration, model.grip_offset,
                                   model.place_point if place_point is None else place_point,
                                   lowest_wrist_z, wrist_start, gui)
        self.controller = ArmController(self.robot_config, kit.calibration, kit.workspace,
                                        kit.ik)
        observers = () if tracer is None else (tracer if isinstance(tracer, tuple)
                                               else (tracer,))
        self._step_observers = [o.step for o in observers if hasattr(o, "step")]
        self._tick_observers = [o.tick for o in observers if hasattr(o, "tick")]
        self._end_observers = [o.trial_end for o in observers if hasattr(o, "trial_end")]
        self._command_observers = []
        self.state = pipeline_initial_state()
        self.record: StepRecord | None = None
        # The filtered wrist at the last accepted measurement: what going back to rest and
        # carrying keep clear of (_perceived_wrist).
        self._seen_wrist = _NAN3
        self.t = 0.0
        self.physics_steps = 0
        self._next_tick = 0.0
        self._wrist = np.asarray(wrist_start, dtype=float)
        self._wrist_history: deque[tuple[float, np.ndarray]] = deque()
        self._history_s = max(self.outcome_config.place_rest_s,
                              self.outcome_config.give_back_after_s or 0.0) + 1e-9
        self._set_down_at = math.nan
        self._picked_up_at: np.ndarray | None = None
        # The robot took the object in this movement (reset when the gate is idle).
        self._taken_in_movement = False
        # The robot touched the person in a physics step since the last control tick.
        self._touched_since_tick = False
        self.monitor: TrialMonitor | None = None

    def close(self) -> None:
        self.controller.close()
        self.scene.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # Trials -------------------------------------------------------------------------------
    def begin_trial(self, label: str, keep_path: bool = True) -> TrialMonitor:
        """Start judging a new trial (``handover`` or ``place``; ``keep_path``: see
        :class:`sim.robot.outcome.TrialMonitor`); the object goes back to the person's hand if
        no one holds it (the person picks it up, or the robot gives it back)."""
        if self.scene.person_grip is None:
            self.scene.open_hand()
            self.scene.grab(self._wrist + self.scene.object_offset)
        self.monitor = TrialMonitor(label, self.controller.rest_position, self.outcome_config,
                                    keep_path=keep_path)
        # A touch before the trial is not the trial's (end_trial clears the latch too; this
        # holds for a trial begun without the one before ended).
        self._touched_since_tick = False
        return self.monitor

    def end_trial(self) -> TrialMonitor:
        """Finish the current trial: whether the object is held at the end is read now, and a
        touch in the physics steps since the last control tick is the trial's."""
        monitor = self.monitor
        monitor.held_at_end = self.scene.holds_object()
        if self._touched_since_tick:
            monitor.touched(self.t)
        self._touched_since_tick = False
        self.monitor = None
        for observe in self._end_observers:
            observe(self.t, monitor)
        return monitor

    # The clock ----------------------------------------------------------------------------
    def start_clock(self, t: float) -> None:
        """Start the simulation's clock at ``t`` (s): a live session begins at its first
        sample, not at zero."""
        self.t = float(t)
        self._next_tick = float(t)

    def sample(self, t: float, wrist_sample) -> StepRecord:
        """One pipeline step on the wrist sample at ``t`` (s; ``wrist_sample (3,)`` m, or None
        when missing)."""
        self.state, self.record = pipeline_step(self.model, self.state, t, wrist_sample,
                                                self.controller.target)
        if self.state.last_measurement_t == t:  # this sample measured the wrist
            self._seen_wrist = self.record.position.copy()
        for observe in self._step_observers:
            observe(self.record)
        return self.record

    def advance(self, t: float, wrist) -> None:
        """Run physics and control up to ``t`` (s) with the person's wrist at ``wrist (3,)``
        (m): replay's clock, each control tick at its own time between the physics steps."""
        physics_dt = 1.0 / self.robot_config.physics_hz
        wrist = np.asarray(wrist, dtype=float)
        while self.t + physics_dt <= t + 1e-12:
            self._move_person(physics_dt, wrist)
            if self.t + 1e-12 >= self._next_tick:
                # An engaged hand holds once its command is older than COMMAND_FRESH_S (a
                # gap with no samples), as live; a disengaged one goes on to rest.
                record = self.record
                self._control_tick(hold=record is not None and record.engaged
                                   and self.t - record.t > COMMAND_FRESH_S)
                self._next_tick += 1.0 / self.robot_config.control_hz
            self._step_physics()

    def live_command(self, wrist, hold: bool = False, guard=None) -> None:
        """A live session's control tick, at once, on the simulated world as it stands, with
        the person's wrist at ``wrist (3,)`` (m). ``hold`` keeps the hand where it is instead
        of going back to rest when not engaged (the watchdog's hold); ``guard`` is held for it
        (it reads the pipeline's record and moves the target the pipeline reads: the
        receiver's thread steps the pipeline). The physics follows in :meth:`catch_up`."""
        self._wrist = np.asarray(wrist, dtype=float)
        self.scene.move_person(self._wrist)
        with guard if guard is not None else nullcontext():
            self._control_tick(hold)

    def catch_up(self, t: float, out_of_time=None) -> float:
        """The simulated world's physics up to ``t`` (s), the person's hand where
        :meth:`live_command` put it, for as long as ``out_of_time()`` is false (asked before
        each step): what is left is stepped next time, so that the world may lag the session's
        clock by a few steps but never delays a command. Returns the lag (s)."""
        physics_dt = 1.0 / self.robot_config.physics_hz
        while self.t + physics_dt <= t + 1e-12:
            if out_of_time is not None and out_of_time():
                break
            self._move_person(physics_dt, self._wrist)
            self._step_physics()
        return t - self.t

    def _move_person(self, dt: float, wrist: np.ndarray) -> None:
        """The world's clock ``dt`` (s) on, the person's hand at ``wrist (3,)`` (m)."""
        self.t += dt
        self._wrist = wrist
        self.scene.move_person(wrist)

    def _step_physics(self) -> None:
        """One physics step; a contact with the person is remembered until the next control
        tick, or the trial's end, reads it (2.4 steps a tick: one in an earlier step would go
        unseen)."""
        self.scene.step()
        self.physics_steps += 1
        if self.monitor is not None and self.scene.robot_touches_person():
            self._touched_since_tick = True

    def on_command(self, callback) -> None:
        """Call ``callback()`` each time a control tick has sent the arm its joint targets,
        before the tick's monitoring and the physics that follow it (the live session times the
        command by it)."""
        self._command_observers.append(callback)

    # One control tick ---------------------------------------------------------------------
    def _control_tick(self, hold: bool) -> None:
        scene, controller, monitor = self.scene, self.controller, self.monitor
        self._remember_wrist()
        self._person(scene, monitor)
        record = self.record
        wrist = self._perceived_wrist()
        if record is None or record.gate_phase == "idle":
            self._taken_in_movement = False
            controller.movement_over()
        if scene.robot_grip is not None:
            self._taken_in_movement = True
            q = controller.hold() if scene.person_grip is not None else controller.carry(wrist)
        elif hold:
            q = controller.hold()
        elif record is not None and record.engaged and not self._taken_in_movement:
            back_offs = controller.back_offs
            q = controller.couple(record.command, scene.robot.hand_position(),
                                  record.position, scene.robot.hand_extent())
            if monitor is not None and controller.back_offs > back_offs:
                monitor.backed_off()
            if scene.close_hand() and monitor is not None:
                monitor.grasped(self.t)
        else:
            q = controller.go_to_rest(wrist)
        scene.robot.command_arm(q)
        for observe in self._command_observers:
            observe()
        if monitor is not None:
            hand = scene.robot.hand_position()
            monitor.tick(self.t, hand, scene.hands_distance_m(), self._touched_since_tick)
            monitor.object_state(self.t, scene.object_position()[2], scene.holder())
        self._touched_since_tick = False
        for observe in self._tick_observers:
            observe(self.t, self)

    def _perceived_wrist(self) -> np.ndarray:
        """For the paths that are not coupled (going back to rest, carrying the object), the
        person's wrist to keep the hand clear of, ``(3,)`` (m): the filtered wrist at the
        pipeline's last accepted measurement, however long ago (an occluded hand is still
        there, and the filter's prediction over a gap drifts; after a lost stream or the
        session's end it is where the person was last seen: the hand goes back to rest as
        far as it can without passing through it); NaN before any, when the arm goes on.
        (The coupled reach keeps clear of the filtered leader itself, its command zero once
        the measurement is :data:`~intent.pipeline.COMMAND_FRESH_S` old.)"""
        return self._seen_wrist

    def _person(self, scene: HandoverScene, monitor: TrialMonitor | None) -> None:
        """The person's side: let go once the robot has held the object long enough; put it
        down when resting with it just above the tower; take a set-down object back after
        resting at it ``pick_up_after_s`` more."""
        if scene.person_grip is None:
            self._maybe_pick_up(scene)
            self._maybe_give_back(scene)
            return
        if scene.robot_grip is not None:
            if monitor is not None and math.isnan(monitor.grasp_t):
                monitor.grasped(self.t)
            grasped = monitor.grasp_t if monitor is not None else self.t
            if self.t - grasped >= self.outcome_config.release_after_s - 1e-9:
                scene.let_go()
                if monitor is not None:
                    monitor.transferred(self.t)
            return
        if self._picked_up_at is not None:
            # Just taken back from the tower: not set down again before the hand has left.
            if np.linalg.norm(self._wrist - self._picked_up_at) > self.outcome_config.pick_up_m:
                self._picked_up_at = None
            return
        if self._resting_above_tower(scene):
            scene.let_go()
            self._set_down_at = self.t

    def _maybe_give_back(self, scene: HandoverScene) -> None:
        """A session goes on after a handover: once the movement is over (the gate idle) and
        the person's hand has rested ``give_back_after_s`` (their next motion needs the
        object), the robot gives it back."""
        if scene.robot_grip is None or self.outcome_config.give_back_after_s is None:
            return
        # Only once the movement is over (the gate idle: the robot will not take it again).
        if self.record is not None and self.record.gate_phase != "idle":
            return
        if not self._rested_for(self.outcome_config.give_back_after_s):
            return
        scene.open_hand()
        scene.grab(self._wrist + scene.object_offset)

    def _maybe_pick_up(self, scene: HandoverScene) -> None:
        if scene.robot_grip is not None or math.isnan(self._set_down_at):
            return
        holding = self._wrist + scene.object_offset
        if np.linalg.norm(holding - scene.object_position()) > self.outcome_config.pick_up_m:
            self._set_down_at = math.nan  # the hand moved away: no pick-up of this one
            return
        if self.t - self._set_down_at >= self.outcome_config.pick_up_after_s:
            scene.grab(holding)
            self._set_down_at = math.nan
            self._picked_up_at = self._wrist.copy()

    def _remember_wrist(self) -> None:
        """The person's wrist over the last :meth:`_history_s` seconds (for the rest rules)."""
        self._wrist_history.append((self.t, self._wrist))
        while self._wrist_history and self._wrist_history[0][0] < self.t - self._history_s:
            self._wrist_history.popleft()

    def _rested_for(self, window: float) -> bool:
        """Whether the person's wrist has moved slower than ``rest_speed_m_s`` on average over
        the last ``window`` seconds."""
        recent = [(t, w) for t, w in self._wrist_history if t >= self.t - window - 1e-9]
        t0, w0 = recent[0]
        if self.t - t0 < window - 0.02:
            return False
        speed = np.linalg.norm(self._wrist - w0) / max(self.t - t0, 1e-9)
        return bool(speed < self.outcome_config.rest_speed_m_s)

    def _resting_above_tower(self, scene: HandoverScene) -> bool:
        if not self._rested_for(self.outcome_config.place_rest_s):
            return False
        base = scene.object_position() - np.array([0.0, 0.0, 0.5 * scene.config.object_height_m])
        over = np.all(np.abs(base[:2] - scene.tower_centre[:2])
                      <= scene.config.tower_half_extent_m - self.outcome_config.place_margin_m)
        above = 0.0 <= base[2] - scene.tower_top <= self.outcome_config.place_height_m
        return bool(over and above
                    and scene.object_in_tower_m() <= self.outcome_config.place_overlap_m)
