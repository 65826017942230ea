"""The tracer: an observer of a replay or live session that writes a Rerun ``.rrd`` file.

It only observes what the pipeline returns and what the scene shows; nothing the robot does
depends on it, and a session without one (``tracer=None``) pays nothing. Static geometry (the
iCub's meshes, the table, tower and floor) is logged once; every log sets both timelines (the
session's clock and the current trial's own clock, s). The robot is drawn from PyBullet's link
poses: each link's visual meshes (the URDF's STL files) under the link's entity, whose transform
is logged at every control tick for the right arm (the other joints are held still).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import rerun as rr

from intent.gate import PHASES
from intent.recognizer import DECISIONS
from sim.robot._bullet import pybullet

from . import paths
from .blueprint import replay_blueprint

__all__ = ["Tracer"]

_PERSON_RGB = (230, 180, 140)
_OBJECT_RGB = (215, 50, 40)
_TARGET_RGB = (40, 120, 220)
_DESIRED_RGB = (40, 190, 90)
_HAND_RGB = (250, 200, 40)
_RAW_RGB = (150, 150, 150)
_REJECTED_RGB = (230, 30, 30)

#: The filter's events (:data:`intent.kalman.EVENTS`) written to the event log, and how.
_FILTER_EVENTS = {
    "outlier": "filter: sample rejected (squared Mahalanobis distance {m2:.1f})",
    "reinit": "filter: re-initialised on this sample, the ones before it rejected",
    "reset": "filter: reset",
    "duplicate": "filter: a second sample at the same time, dropped",
    "restart": "filter restarted: the clock went back",
}


class Tracer:
    """Write a session to ``path`` (an ``.rrd`` file), with the default blueprint.

    Parameters
    ----------
    path : path-like
    application_id : str
        Rerun's application id (the viewer groups recordings by it).
    """

    def __init__(self, path, application_id: str = "motor-resonance"):
        self.path = Path(path)
        # Rerun does not create folders: an output path in a new folder is made here.
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.rec = rr.RecordingStream(application_id)
        # The two timelines of paths are the session's: Rerun's own log_time would be a
        # third, the wall clock of writing (a replay writes as fast as it computes).
        self.rec.set_log_time_enabled(False)
        self.rec.save(self.path, default_blueprint=replay_blueprint())
        # The task frame is z up, with or without the robot's scene.
        self.rec.log(paths.WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        self.offset = 0.0
        self._moving_links: list[tuple[str, int]] = []
        self._last_gate = None
        self._last_decision = None
        self._partner_movements = 0
        self._events_seen: dict[str, float] = {}
        self._back_offs_seen = 0
        self._arm_names: tuple[str, ...] = ()
        self._psi_names = paths.PSI_NAMES["meeting"]

    def close(self) -> None:
        """Flush and close the file."""
        self.rec.flush()
        self.rec.disconnect()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # Time ---------------------------------------------------------------------------------
    def _at(self, t: float) -> None:
        self.rec.set_time(paths.SESSION_TIME, duration=float(t))
        self.rec.set_time(paths.TRIAL_TIME, duration=float(t - self.offset))

    def event(self, t: float, text: str, level: str = "INFO") -> None:
        """One line in the event log at time ``t`` (s, session clock)."""
        self._at(t)
        self.rec.log(paths.EVENTS, rr.TextLog(text, level=level))

    # What the session calls ---------------------------------------------------------------
    def scene(self, follower) -> None:
        """Log the static geometry of ``follower``'s scene (an EmbodiedFollower)."""
        scene, robot = follower.scene, follower.scene.robot
        for entity, body in ((paths.TABLE, scene.table), (paths.TOWER, scene.tower)):
            low, high = (np.asarray(v) for v in pybullet.getAABB(body,
                                                                 physicsClientId=scene.client))
            self.rec.log(entity, rr.Boxes3D(centers=[(low + high) / 2],
                                            half_sizes=[(high - low) / 2]), static=True)
        # The floor's plane is unbounded: drawn as the square slab PyBullet draws.
        centre, half = scene.floor_box()
        self.rec.log(paths.FLOOR, rr.Boxes3D(centers=[centre], half_sizes=[half]), static=True)
        names = {index: name for name, index in robot.link_index.items()}
        arm_links = {pybullet.getJointInfo(robot.robot, int(j),
                                           physicsClientId=robot.client)[12].decode()
                     for j in robot.arm}
        # A link merged from fixed ones has several meshes: each its own entity, numbered in
        # the link's order (shape[2] is the geometry type, the same for every mesh).
        in_link: dict[int, int] = {}
        for shape in pybullet.getVisualShapeData(robot.robot, physicsClientId=robot.client):
            link, mesh = shape[1], shape[4].decode()
            index = in_link.get(link, 0)
            in_link[link] = index + 1
            if not mesh.endswith(".stl"):
                continue
            name = "root_link" if link == -1 else names[link]
            entity = paths.robot_visual(name, index)
            self.rec.log(entity, rr.Transform3D(translation=shape[5], quaternion=shape[6],
                                                scale=shape[3]), static=True)
            self.rec.log(entity, rr.Asset3D(path=mesh, albedo_factor=[
                int(255 * c) for c in shape[7]]), static=True)
        poses = robot.link_poses()
        for name, (position, orientation) in poses.items():
            moving = name in arm_links
            if moving:
                self._moving_links.append((name, robot.link_index[name]))
            else:
                self.rec.log(paths.robot_link(name), rr.Transform3D(
                    translation=position, quaternion=orientation), static=True)
        self._arm_names = tuple(pybullet.getJointInfo(robot.robot, int(j),
                                                      physicsClientId=robot.client)[1].decode()
                                for j in robot.arm)

    def coupling(self, kind: str) -> None:
        """Name Psi's series for the traced model's coupling (``meeting`` or ``paper``,
        :data:`sim.trace.paths.PSI_NAMES`); before this, the meeting coupling's."""
        self._psi_names = paths.PSI_NAMES[kind]

    def trial(self, trial, offset: float) -> None:
        """A new trial begins; ``offset`` (s) takes its clock to the session's."""
        self.offset = float(offset)
        self._events_seen = {}
        self.event(float(trial.t[0]) + offset, f"trial {trial.trial_id} ({trial.label}, "
                                               f"{trial.subject})")

    def step(self, record) -> None:
        """One pipeline step (:class:`intent.pipeline.StepRecord`)."""
        self._at(record.t)
        if np.all(np.isfinite(record.raw)):
            rejected = record.kalman_event == "outlier"
            self.rec.log(paths.PERSON_RAW, rr.Points3D(
                [record.raw], radii=0.006, colors=[_REJECTED_RGB if rejected else _RAW_RGB]))
        if np.all(np.isfinite(record.position)):
            self.rec.log(paths.PERSON_FILTERED, rr.Points3D([record.position], radii=0.008,
                                                            colors=[_PERSON_RGB]))
        if np.all(np.isfinite(record.desired)):
            self.rec.log(paths.DESIRED, rr.Points3D([record.desired], radii=0.01,
                                                    colors=[_DESIRED_RGB]))
        self.rec.log(paths.EVIDENCE, rr.Scalars(record.llr))
        self.rec.log(paths.EVIDENCE_TOTAL, rr.Scalars(record.llr_total))
        for entity, value in ((paths.INCREMENT, record.llr_increment),
                              (paths.LOG_LIK_HANDOVER, record.log_lik_handover),
                              (paths.LOG_LIK_PLACE, record.log_lik_place),
                              (paths.REACH_PHASE, record.reach_phase),
                              (paths.MAHALANOBIS2, record.mahalanobis2),
                              (paths.FILTER_SPEED, float(np.linalg.norm(record.velocity)))):
            if np.isfinite(value):  # NaN where it does not apply (no evidence at rest, ...)
                self.rec.log(entity, rr.Scalars(value))
        self.rec.log(paths.PARTNER_SHIFT, rr.Scalars(record.evidence_shift))
        if record.partner_movements > self._partner_movements:
            self.rec.log(paths.EVENTS, rr.TextLog(
                f"partner: {record.partner_movements} movements learnt from"))
        self._partner_movements = record.partner_movements
        self.rec.log(paths.DECISION, rr.Scalars(DECISIONS.index(record.decision)))
        self.rec.log(paths.FORCED, rr.Scalars(DECISIONS.index(record.forced)))
        self.rec.log(paths.GATE, rr.Scalars(PHASES.index(record.gate_phase)))
        self.rec.log(paths.ENGAGED, rr.Scalars(float(record.engaged)))
        if np.all(np.isfinite(record.psi)):
            for name, value in zip(self._psi_names, record.psi, strict=True):
                self.rec.log(paths.psi_series(name), rr.Scalars(value))
        for axis, value in zip("xyz", record.command, strict=True):
            self.rec.log(f"{paths.COMMAND}/{axis}", rr.Scalars(value))
        if record.gate_phase != self._last_gate:
            self.rec.log(paths.EVENTS, rr.TextLog(f"gate: {record.gate_phase}"))
            self._last_gate = record.gate_phase
        if record.decision != self._last_decision:
            self.rec.log(paths.EVENTS, rr.TextLog(f"decision: {record.decision}"))
            self._last_decision = record.decision
        if record.kalman_event in _FILTER_EVENTS:
            self.rec.log(paths.EVENTS, rr.TextLog(
                _FILTER_EVENTS[record.kalman_event].format(m2=record.mahalanobis2),
                level="WARN"))

    def thresholds(self, t: float, upper: float, lower: float) -> None:
        """The SPRT thresholds (nats), logged where the evidence is."""
        self._at(t)
        self.rec.log(paths.UPPER, rr.Scalars(upper))
        self.rec.log(paths.LOWER, rr.Scalars(lower))

    def tick(self, t: float, follower) -> None:
        """One control tick of an EmbodiedFollower: the robot, the person's hand, the
        object, the hand target, the joints and the trial's events."""
        self._at(t)
        scene, robot, controller = follower.scene, follower.scene.robot, follower.controller
        states = pybullet.getLinkStates(robot.robot, [i for _, i in self._moving_links],
                                        computeForwardKinematics=True,
                                        physicsClientId=robot.client)
        for (name, _), state in zip(self._moving_links, states, strict=True):
            self.rec.log(paths.robot_link(name), rr.Transform3D(translation=state[4],
                                                                quaternion=state[5]))
        hand = pybullet.getBasePositionAndOrientation(scene.hand, physicsClientId=scene.client)
        self.rec.log(paths.PERSON_HAND, rr.Points3D([hand[0]], radii=scene.config.hand_radius_m,
                                                    colors=[_PERSON_RGB]))
        position, orientation = pybullet.getBasePositionAndOrientation(
            scene.object, physicsClientId=scene.client)
        self.rec.log(paths.OBJECT, rr.Cylinders3D(
            lengths=[scene.config.object_height_m], radii=[scene.config.object_radius_m],
            centers=[position], quaternions=[orientation], colors=[_OBJECT_RGB]))
        self.rec.log(paths.HAND_POINT, rr.Points3D([robot.hand_position()], radii=0.008,
                                                   colors=[_HAND_RGB]))
        self.rec.log(paths.HAND_TARGET, rr.Points3D([controller.target], radii=0.008,
                                                    colors=[_TARGET_RGB]))
        for name, value in zip(self._arm_names, robot.arm_positions(), strict=True):
            self.rec.log(paths.joint_series(name), rr.Scalars(value))
        self._back_off_events(controller)
        if follower.monitor is not None:
            self._trial_events(follower.monitor)

    def _back_off_events(self, controller) -> None:
        """Log each back-off of a blocked hand as it starts (and the reach given up)."""
        count = controller.back_offs
        if count > self._back_offs_seen:
            self.rec.log(paths.EVENTS, rr.TextLog(
                "hand blocked again: reach given up, back to rest" if controller.given_up
                else "hand blocked: backing off", level="WARN"))
        self._back_offs_seen = count

    def trial_end(self, t: float, monitor) -> None:
        """A trial's monitor as the trial ends at ``t`` (s): an event it recorded then (a
        touch in the physics steps after the last tick) is logged too."""
        self._at(t)
        self._trial_events(monitor)

    def _trial_events(self, monitor) -> None:
        """Log the events of ``monitor`` (a TrialMonitor) not logged yet, each once."""
        for name, when in (("grasp", monitor.grasp_t), ("transfer", monitor.transfer_t),
                           ("contact with the person's hand", monitor.contact_t),
                           ("drop", monitor.drop_t)):
            if np.isfinite(when) and name not in self._events_seen:
                self._events_seen[name] = when
                level = "WARN" if name.startswith(("contact", "drop")) else "INFO"
                self.rec.log(paths.EVENTS, rr.TextLog(name, level=level))
