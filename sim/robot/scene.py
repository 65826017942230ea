"""The handover scene in PyBullet: the iCub, a table, a tower for placements, the person's hand
and the object the person carries.

The scene knows bodies, constraints and physics; what happened is read from it by
:mod:`sim.robot.outcome` (HandoverSim's split of ``HandoverEnv`` and its status layer). The
world frame is the model's task frame (z up, +y from the leader toward the robot, metres).

- The **person's hand** is a kinematic sphere (``SceneConfig.hand_radius_m``) driven by the
  leader's wrist: its centre ``hand_forward_m`` beyond the wrist toward the robot.
- The **object** is a small upright cylinder. The person holds it by a fixed constraint to the
  world moved with the wrist, so that its surface is ``palm_clearance_m`` short of where the
  learned grip offset ``delta`` puts the follower's hand (``x_L + delta``): that is where the
  robot's hand point meets it. The person's hand and the object do not collide with each other
  (the hand holds it).
- The **robot's grasp** is an honest rule, not finger physics (the iCub models of
  ``icub-models`` merge the hand into one rigid link): the hand closes, and a fixed constraint
  at the current relative pose attaches the object, once the hand's collision shape is within
  ``OutcomeConfig.grasp_distance_m`` of the object's (PyBullet's closest points) and the palm
  (the hand point) within ``grasp_palm_m`` of its surface.
- The **table** top is ``table_clearance_m`` below the lowest point the person's hand sphere
  reaches; the **tower** stands on it under where a placed object ends (where the person's
  wrist puts objects down plus the holding offset), its top ``tower_drop_m`` below the
  object's base.
- The **floor** is a static plane at ``SceneConfig.floor_z_m`` (the recordings' z = 0),
  lowered under the table and the robot should they reach below it: an object dropped beside
  the table comes to rest there instead of falling for ever. The robot does not collide with
  it: its base is fixed where the calibration puts it, not standing on the floor (the default
  calibration of the demo's model leaves its feet 26 cm above it; a lower handover point, a
  seated partner's, would put them through it), and its arm does not reach down that far.
"""

from __future__ import annotations

import numpy as np

from ._bullet import pybullet
from .config import OutcomeConfig, RobotConfig, SceneConfig
from .frames import RootToTask
from .icub import ICubSim

__all__ = ["HandoverScene", "holding_offset"]

_TABLE_RGBA = (0.55, 0.42, 0.30, 1.0)
_TOWER_RGBA = (0.35, 0.45, 0.60, 1.0)
_HAND_RGBA = (0.90, 0.70, 0.55, 1.0)
_OBJECT_RGBA = (0.85, 0.20, 0.15, 1.0)
_FLOOR_RGBA = (0.80, 0.80, 0.78, 1.0)
#: Half the side (m) of the floor's square drawn under the scene (the plane itself is
#: unbounded), and the drawn slab's thickness (m), below the plane.
FLOOR_DRAWN_HALF_M = 2.0
FLOOR_DRAWN_THICKNESS_M = 0.01


def holding_offset(grip_offset, scene: SceneConfig) -> tuple[np.ndarray, np.ndarray]:
    """Where the person holds the object and where the hand sphere is, relative to the wrist
    marker (m, task frame): ``(object centre, hand centre)``, both along the horizontal
    direction of the learned grip offset ``grip_offset (3,)`` (wrist to the follower's
    wrist)."""
    grip = np.asarray(grip_offset, dtype=float)
    horizontal = np.array([grip[0], grip[1], 0.0])
    toward = horizontal / max(np.linalg.norm(horizontal), 1e-9)
    short = scene.object_radius_m + scene.palm_clearance_m
    return grip - short * toward, scene.hand_forward_m * toward


def _box(client, half_extents, position, rgba) -> int:
    collision = pybullet.createCollisionShape(pybullet.GEOM_BOX, halfExtents=list(half_extents),
                                              physicsClientId=client)
    visual = pybullet.createVisualShape(pybullet.GEOM_BOX, halfExtents=list(half_extents),
                                        rgbaColor=list(rgba), physicsClientId=client)
    return pybullet.createMultiBody(0.0, collision, visual, list(position),
                                    physicsClientId=client)


class HandoverScene:
    """The iCub (:class:`sim.robot.icub.ICubSim`) and the scene around it.

    Parameters
    ----------
    robot_config, scene_config, outcome_config : RobotConfig, SceneConfig, OutcomeConfig
    calibration : RootToTask
        Where the robot stands (its root in the task frame).
    grip_offset : array_like (3,)
        The model's learned grip offset ``delta`` (m).
    place_point : array_like (3,)
        Where the person's wrist puts objects down (m): the tower goes under the object
        there.
    lowest_wrist_z : float
        The lowest height (m) the person's wrist reaches in the session (sets the table).
    wrist_start : array_like (3,)
        Where the person's wrist starts (m): the hand and the object are put there.
    gui : bool
        PyBullet's GUI instead of DIRECT.
    """

    def __init__(self, robot_config: RobotConfig, scene_config: SceneConfig,
                 outcome_config: OutcomeConfig, calibration: RootToTask, grip_offset,
                 place_point, lowest_wrist_z: float, wrist_start, gui: bool = False):
        self.config, self.outcome_config = scene_config, outcome_config
        self.calibration = calibration
        self.robot = ICubSim(robot_config, calibration.translation,
                             calibration.quaternion_xyzw, gui)
        c = self.client = self.robot.client
        self.object_offset, self.hand_offset = holding_offset(grip_offset, scene_config)
        wrist_start = np.asarray(wrist_start, dtype=float)
        # The table: under the whole session, up to the robot's front.
        self.table_top = (lowest_wrist_z + self.hand_offset[2] - scene_config.hand_radius_m
                          - scene_config.table_clearance_m)
        place = np.asarray(place_point, dtype=float) + self.object_offset
        tower_top = place[2] - 0.5 * scene_config.object_height_m - scene_config.tower_drop_m
        # Its edge toward the robot stops short of the robot's resting hand.
        rest_hand = self.robot.hand_position()
        front = rest_hand[1] - 0.08
        y_low = min(wrist_start[1], place[1]) - 0.25
        centre = np.array([place[0], 0.5 * (y_low + front), self.table_top - 0.02])
        self.table = _box(c, (0.45, 0.5 * (front - y_low), 0.02), centre, _TABLE_RGBA)
        half = scene_config.tower_half_extent_m
        height = max(tower_top - self.table_top, 0.005)
        self.tower = _box(c, (half, half, 0.5 * height),
                          (place[0], place[1], self.table_top + 0.5 * height), _TOWER_RGBA)
        self.tower_top = self.table_top + height
        self.tower_centre = np.array([place[0], place[1], self.tower_top])
        hand_visual = pybullet.createVisualShape(
            pybullet.GEOM_SPHERE, radius=scene_config.hand_radius_m, rgbaColor=list(_HAND_RGBA),
            physicsClientId=c)
        hand_collision = pybullet.createCollisionShape(
            pybullet.GEOM_SPHERE, radius=scene_config.hand_radius_m, physicsClientId=c)
        self.hand = pybullet.createMultiBody(0.0, hand_collision, hand_visual,
                                             (wrist_start + self.hand_offset).tolist(),
                                             physicsClientId=c)
        object_collision = pybullet.createCollisionShape(
            pybullet.GEOM_CYLINDER, radius=scene_config.object_radius_m,
            height=scene_config.object_height_m, physicsClientId=c)
        object_visual = pybullet.createVisualShape(
            pybullet.GEOM_CYLINDER, radius=scene_config.object_radius_m,
            length=scene_config.object_height_m, rgbaColor=list(_OBJECT_RGBA),
            physicsClientId=c)
        start = wrist_start + self.object_offset
        self.object = pybullet.createMultiBody(scene_config.object_mass_kg, object_collision,
                                               object_visual, start.tolist(),
                                               physicsClientId=c)
        pybullet.changeDynamics(self.object, -1, lateralFriction=1.0, physicsClientId=c)
        pybullet.setCollisionFilterPair(self.hand, self.object, -1, -1, 0, physicsClientId=c)
        # Made last, so that every other body keeps the id it had before the floor.
        self.floor_z = self._floor_height()
        self.floor_centre = np.array([place[0], 0.5 * (y_low + calibration.translation[1]),
                                      self.floor_z])
        self.floor = self._make_floor()
        self.person_grip = None
        self.robot_grip = None
        self.grab(start)

    def _floor_height(self) -> float:
        """``floor_z_m``, or the lowest point of the table and the robot's shapes if lower
        (m)."""
        c, robot = self.client, self.robot.robot
        lowest = [pybullet.getAABB(self.table, physicsClientId=c)[0][2]]
        lowest += [pybullet.getAABB(robot, link, physicsClientId=c)[0][2]
                   for link in range(-1, self.robot.n_joints)]
        return float(min(self.config.floor_z_m, *lowest))

    def _make_floor(self) -> int:
        """The floor: an unbounded static plane at ``floor_z`` (an object rolling along it
        never reaches an edge), drawn as a square slab under the scene; not colliding with
        the robot (see the module docstring)."""
        c = self.client
        collision = pybullet.createCollisionShape(pybullet.GEOM_PLANE, planeNormal=[0.0, 0.0, 1.0],
                                                  physicsClientId=c)
        half = FLOOR_DRAWN_HALF_M, FLOOR_DRAWN_HALF_M, 0.5 * FLOOR_DRAWN_THICKNESS_M
        visual = pybullet.createVisualShape(
            pybullet.GEOM_BOX, halfExtents=list(half), rgbaColor=list(_FLOOR_RGBA),
            visualFramePosition=[0.0, 0.0, -half[2]], physicsClientId=c)
        floor = pybullet.createMultiBody(0.0, collision, visual, self.floor_centre.tolist(),
                                         physicsClientId=c)
        for link in range(-1, self.robot.n_joints):
            pybullet.setCollisionFilterPair(self.robot.robot, floor, link, -1, 0,
                                            physicsClientId=c)
        return floor

    def floor_box(self) -> tuple[np.ndarray, np.ndarray]:
        """The floor as drawn: the centre ``(3,)`` and half sizes ``(3,)`` (m) of a slab
        whose top is the floor's plane (for tracing)."""
        half = np.array([FLOOR_DRAWN_HALF_M, FLOOR_DRAWN_HALF_M, 0.5 * FLOOR_DRAWN_THICKNESS_M])
        return self.floor_centre - np.array([0.0, 0.0, half[2]]), half

    # Lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        self.robot.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # The person ---------------------------------------------------------------------------
    def move_person(self, wrist) -> None:
        """Put the person's hand at the wrist position ``wrist (3,)`` (m); a held object goes
        with it."""
        wrist = np.asarray(wrist, dtype=float)
        pybullet.resetBasePositionAndOrientation(self.hand, (wrist + self.hand_offset).tolist(),
                                                 (0.0, 0.0, 0.0, 1.0),
                                                 physicsClientId=self.client)
        if self.person_grip is not None:
            pybullet.changeConstraint(self.person_grip, (wrist + self.object_offset).tolist(),
                                      maxForce=200.0, physicsClientId=self.client)

    def grab(self, object_position) -> None:
        """The person takes hold of the object, which is put at ``object_position (3,)``."""
        if self.person_grip is not None:
            return
        pybullet.resetBasePositionAndOrientation(self.object, list(object_position),
                                                 (0.0, 0.0, 0.0, 1.0),
                                                 physicsClientId=self.client)
        pybullet.resetBaseVelocity(self.object, [0.0] * 3, [0.0] * 3,
                                   physicsClientId=self.client)
        self.person_grip = pybullet.createConstraint(
            self.object, -1, -1, -1, pybullet.JOINT_FIXED, [0.0, 0.0, 0.0], [0.0, 0.0, 0.0],
            list(object_position), physicsClientId=self.client)

    def let_go(self) -> None:
        """The person releases the object."""
        if self.person_grip is not None:
            pybullet.removeConstraint(self.person_grip, physicsClientId=self.client)
            self.person_grip = None

    # The robot's hand ---------------------------------------------------------------------
    def hand_to_object_m(self) -> float:
        """Distance (m) between the robot hand's and the object's collision shapes (capped at
        0.1 m: further is reported as 0.1)."""
        points = pybullet.getClosestPoints(self.robot.robot, self.object, 0.1,
                                           self.robot.hand, -1, physicsClientId=self.client)
        return min((p[8] for p in points), default=0.1)

    def palm_to_object_surface_m(self) -> float:
        """Distance (m) from the robot's hand point to the object's surface (0 inside), for
        the upright cylinder."""
        offset = self.robot.hand_position() - self.object_position()
        radial = max(float(np.hypot(offset[0], offset[1])) - self.config.object_radius_m, 0.0)
        axial = max(abs(float(offset[2])) - 0.5 * self.config.object_height_m, 0.0)
        return float(np.hypot(radial, axial))

    def close_hand(self) -> bool:
        """Close the robot's hand: the object is attached (a fixed constraint at the current
        relative pose) if the hand's collision shape is within ``grasp_distance_m`` of it and
        the hand point within ``grasp_palm_m`` of its surface. Returns whether the hand holds
        the object."""
        if self.robot_grip is not None:
            return True
        if (self.palm_to_object_surface_m() > self.outcome_config.grasp_palm_m
                or self.hand_to_object_m() > self.outcome_config.grasp_distance_m):
            return False
        c = self.client
        link = pybullet.getLinkState(self.robot.robot, self.robot.hand, physicsClientId=c)
        obj = pybullet.getBasePositionAndOrientation(self.object, physicsClientId=c)
        inverse = pybullet.invertTransform(link[0], link[1])
        relative = pybullet.multiplyTransforms(inverse[0], inverse[1], obj[0], obj[1])
        self.robot_grip = pybullet.createConstraint(
            self.robot.robot, self.robot.hand, self.object, -1, pybullet.JOINT_FIXED,
            [0.0, 0.0, 0.0], relative[0], [0.0, 0.0, 0.0], relative[1], (0.0, 0.0, 0.0, 1.0),
            physicsClientId=c)
        pybullet.changeConstraint(self.robot_grip, maxForce=100.0, physicsClientId=c)
        return True

    def holder(self) -> str | None:
        """Who holds the object: ``"robot"`` (also while both do), ``"person"`` or None."""
        if self.robot_grip is not None:
            return "robot"
        return "person" if self.person_grip is not None else None

    def holds_object(self) -> bool:
        """Whether the robot's hand holds the object: attached, and its surface within
        ``held_distance_m`` of the hand point."""
        return bool(self.robot_grip is not None and self.palm_to_object_surface_m()
                    <= self.outcome_config.held_distance_m)

    def open_hand(self) -> None:
        """Open the robot's hand (a held object is released)."""
        if self.robot_grip is not None:
            pybullet.removeConstraint(self.robot_grip, physicsClientId=self.client)
            self.robot_grip = None

    # Reading the physics ------------------------------------------------------------------
    def object_position(self) -> np.ndarray:
        """The object's centre (m)."""
        return np.array(pybullet.getBasePositionAndOrientation(
            self.object, physicsClientId=self.client)[0])

    def hands_distance_m(self) -> float:
        """Distance (m) between the robot hand's collision shape and the person's hand
        (capped at 1 m)."""
        points = pybullet.getClosestPoints(self.robot.robot, self.hand, 1.0, self.robot.hand,
                                           -1, physicsClientId=self.client)
        return min((p[8] for p in points), default=1.0)

    def robot_touches_person(self) -> bool:
        """Whether any robot link is in contact with the person's hand (after the last step)."""
        return bool(pybullet.getContactPoints(self.robot.robot, self.hand,
                                              physicsClientId=self.client))

    def object_on_support(self) -> bool:
        """Whether the object rests on the table or the tower."""
        return bool(pybullet.getContactPoints(self.object, self.table,
                                              physicsClientId=self.client)
                    or pybullet.getContactPoints(self.object, self.tower,
                                                 physicsClientId=self.client))

    def object_on_floor(self) -> bool:
        """Whether the object lies on the floor (dropped beside the table)."""
        return bool(pybullet.getContactPoints(self.object, self.floor,
                                              physicsClientId=self.client))

    def object_in_tower_m(self) -> float:
        """How deep (m) the object's shape is in the tower's, 0 when apart: a held object
        carried into the tower's side is pushed into it, and let go there it would be thrown
        out."""
        points = pybullet.getClosestPoints(self.object, self.tower, 0.0,
                                           physicsClientId=self.client)
        return max((-p[8] for p in points), default=0.0)

    def step(self) -> None:
        """One physics step."""
        self.robot.step()

    def render(self, width: int = 640, height: int = 480, eye=None, target=None) -> np.ndarray:
        """An RGB image ``(height, width, 3)`` uint8 from PyBullet's TinyRenderer (headless),
        by default from beside the exchange, looking at the object."""
        target = self.object_position() if target is None else np.asarray(target, dtype=float)
        eye = (target + np.array([0.9, -0.2, 0.35])) if eye is None else np.asarray(eye)
        view = pybullet.computeViewMatrix(eye.tolist(), target.tolist(), [0.0, 0.0, 1.0])
        projection = pybullet.computeProjectionMatrixFOV(45.0, width / height, 0.05, 5.0)
        image = pybullet.getCameraImage(width, height, view, projection,
                                        renderer=pybullet.ER_TINY_RENDERER,
                                        physicsClientId=self.client)
        return np.reshape(np.asarray(image[2], dtype=np.uint8), (height, width, 4))[:, :, :3]
