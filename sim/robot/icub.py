"""The iCub from ``icub-models`` in PyBullet: fixed base, torso locked, the right arm driven.

Two bodies share one interface (:class:`ICubBody`): :class:`ICubSim`, the physics simulation
(position-controlled joints, gravity, contacts), and :class:`ICubKinematics`, a physics-free
stand-in whose joints are set exactly (forward kinematics and Jacobians only), which the IK
solvers use as their model and most tests use instead of the physics. Each owns its own
PyBullet client (``physicsClientId`` on every call), DIRECT unless a GUI is asked for, and is a
context manager. The URDF is resolved through the installed ``icub-models`` package.

Frames: the robot's *root frame* is iCub's: x backward (the robot faces -x,
:data:`ROOT_FORWARD`), y to the robot's right, z up, metres. Positions here are in the
simulation's world frame, in which the root sits at ``base_position`` with the orientation
``base_orientation`` (xyzw quaternion, PyBullet's order).
"""

from __future__ import annotations

import numpy as np

from dynamics.errors import MotorResonanceError

from ._bullet import pybullet, quiet_stdout
from .config import RIGHT_ARM_JOINTS, TORSO_JOINTS, RobotConfig

__all__ = ["ROOT_FORWARD", "ICubBody", "ICubSim", "ICubKinematics", "model_file"]

#: The direction the iCub faces in its own root frame (its x axis points backward).
ROOT_FORWARD = np.array([-1.0, 0.0, 0.0])
#: The cover colour (RGBA) given to shapes whose material PyBullet shows black.
_COVER_RGBA = (0.86, 0.86, 0.84, 1.0)


def _urdf(path: str):
    import xml.etree.ElementTree as ElementTree

    return ElementTree.parse(path).getroot()


def declared_inertias(urdf: str) -> dict[str, tuple[float, tuple[float, float, float]]]:
    """The mass (kg) and principal inertia diagonal (``ixx, iyy, izz``, kg m^2) each URDF link
    declares; links without an inertial are left out (PyBullet gives those 1 kg and a unit
    inertia, and URDF_MERGE_FIXED_LINKS adds them to their parent: the iCub's skin and sensor
    frames made its forearm weigh 26 kg)."""
    declared = {}
    for link in _urdf(urdf).iter("link"):
        mass, inertia = link.find("inertial/mass"), link.find("inertial/inertia")
        if mass is not None and inertia is not None:
            declared[link.get("name")] = (float(mass.get("value")), tuple(
                float(inertia.get(axis, "0")) for axis in ("ixx", "iyy", "izz")))
    return declared


def fixed_frame_offset(urdf: str, frame: str, parent: str) -> tuple[float, float, float]:
    """Position (m) of the URDF link ``frame``, fixed to ``parent``, in ``parent``'s frame
    (read from the fixed joint's origin: URDF_MERGE_FIXED_LINKS merges such links away)."""
    for joint in _urdf(urdf).iter("joint"):
        child, owner = joint.find("child"), joint.find("parent")
        if (joint.get("type") == "fixed" and child is not None and owner is not None
                and child.get("link") == frame and owner.get("link") == parent):
            origin = joint.find("origin")
            xyz = (origin.get("xyz") if origin is not None else None) or "0 0 0"
            return tuple(float(v) for v in xyz.split())
    raise MotorResonanceError(f"{urdf}: no fixed frame {frame!r} on link {parent!r}")


def model_file(name: str) -> str:
    """The URDF of an ``icub-models`` robot, from the installed package."""
    import icub_models

    if name not in icub_models.get_robot_names():
        raise MotorResonanceError(f"unknown iCub model {name!r}; icub-models has "
                                  f"{', '.join(sorted(icub_models.get_robot_names()))}")
    return str(icub_models.get_model_file(name))


class ICubBody:
    """The iCub loaded in a PyBullet client of its own; base fixed, torso locked at zero, every
    joint but the right arm's at zero or the limit nearest it.

    Parameters
    ----------
    config : RobotConfig
    base_position : array_like (3,)
        Where the root frame is (m, world).
    base_orientation : array_like (4,)
        Its orientation, xyzw quaternion.
    gui : bool
        Open PyBullet's GUI instead of DIRECT (needs a display).

    Attributes
    ----------
    client : int
        The PyBullet client id.
    robot : int
        The robot's body id.
    arm : ndarray (7,) of int
        Joint indices of ``RIGHT_ARM_JOINTS``.
    lower, upper : ndarray (7,)
        Their limits (rad).
    """

    def __init__(self, config: RobotConfig, base_position=(0.0, 0.0, 0.0),
                 base_orientation=(0.0, 0.0, 0.0, 1.0), gui: bool = False):
        self.config = config
        self.client = pybullet.connect(pybullet.GUI if gui else pybullet.DIRECT)
        try:
            with quiet_stdout():
                self.robot = pybullet.loadURDF(
                    model_file(config.model), basePosition=list(base_position),
                    baseOrientation=list(base_orientation), useFixedBase=True,
                    flags=pybullet.URDF_MERGE_FIXED_LINKS, physicsClientId=self.client)
        except BaseException:
            pybullet.disconnect(self.client)
            raise
        self.n_joints = pybullet.getNumJoints(self.robot, physicsClientId=self.client)
        infos = [pybullet.getJointInfo(self.robot, j, physicsClientId=self.client)
                 for j in range(self.n_joints)]
        self.joint_index = {info[1].decode(): info[0] for info in infos}
        self.link_index = {info[12].decode(): info[0] for info in infos}
        self.movable = np.array([info[0] for info in infos if info[2] != pybullet.JOINT_FIXED])
        self.arm = np.array([self.joint_index[name] for name in RIGHT_ARM_JOINTS])
        self.torso = np.array([self.joint_index[name] for name in TORSO_JOINTS])
        self.lower = np.array([infos[j][8] for j in self.arm])
        self.upper = np.array([infos[j][9] for j in self.arm])
        # Every other joint stays at zero, or at the limit nearest it (the elbows' is 15 deg).
        self.held = np.array([j for j in self.movable if j not in self.arm])
        self.held_positions = np.array([min(max(0.0, infos[j][8]), infos[j][9])
                                        for j in self.held])
        for j, value in zip(self.held, self.held_positions, strict=True):
            pybullet.resetJointState(self.robot, int(j), float(value),
                                     physicsClientId=self.client)
        self.hand = self.link_index[config.hand_link]
        self.hand_point = fixed_frame_offset(model_file(config.model), config.hand_frame,
                                             config.hand_link)
        self._arm_in_movable = np.searchsorted(self.movable, self.arm)
        self._arm_list = self.arm.tolist()
        self._q_all = np.zeros(self.movable.size)
        self._q_all[np.searchsorted(self.movable, self.held)] = self.held_positions
        self.set_arm(np.asarray(config.rest_pose_rad, dtype=float))
        self._paint_black_shapes()
        self._restore_masses()
        # The first Jacobian builds Bullet's inverse-dynamics tree, which warns on stdout.
        with quiet_stdout():
            self.hand_jacobian()

    def _restore_masses(self) -> None:
        """Give every link the mass and inertia its URDF declares (see
        :func:`declared_inertias`)."""
        declared = declared_inertias(model_file(self.config.model))
        # Not the base: a mass would unfix it.
        for name, index in self.link_index.items():
            if name in declared:
                mass, diagonal = declared[name]
                pybullet.changeDynamics(self.robot, index, mass=max(mass, 1e-3),
                                        localInertiaDiagonal=[max(v, 1e-6) for v in diagonal],
                                        physicsClientId=self.client)

    def _paint_black_shapes(self) -> None:
        """Give black visual shapes a cover colour: iCubLisboa01's COLLADA materials come out
        black in PyBullet's TinyRenderer."""
        for shape in pybullet.getVisualShapeData(self.robot, physicsClientId=self.client):
            if tuple(shape[7][:3]) == (0.0, 0.0, 0.0):
                pybullet.changeVisualShape(self.robot, shape[1], rgbaColor=_COVER_RGBA,
                                           physicsClientId=self.client)

    # Context manager and lifetime ---------------------------------------------------------
    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if self.client is not None and pybullet.isConnected(self.client):
            pybullet.disconnect(self.client)
        self.client = None

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # Joint space ---------------------------------------------------------------------------
    def set_arm(self, q) -> None:
        """Put the right arm at ``q (7,)`` (rad) at once, at rest (the other joints stay
        where they are held)."""
        q = np.asarray(q, dtype=float)
        pybullet.resetJointStatesMultiDof(self.robot, self._arm_list, [[v] for v in q.tolist()],
                                          [[0.0]] * 7, physicsClientId=self.client)
        self._q_all[self._arm_in_movable] = q

    def arm_positions(self) -> np.ndarray:
        """The right arm's joint angles (rad), ``(7,)``."""
        states = pybullet.getJointStates(self.robot, self.arm.tolist(),
                                         physicsClientId=self.client)
        return np.array([s[0] for s in states])

    def clip_to_limits(self, q) -> np.ndarray:
        """``q (7,)`` clipped into the arm's joint limits (rad)."""
        return np.clip(q, self.lower, self.upper)

    # Cartesian space -----------------------------------------------------------------------
    def hand_position(self) -> np.ndarray:
        """The hand point (m, world), ``(3,)``, at the current joint angles."""
        state = pybullet.getLinkState(self.robot, self.hand, computeForwardKinematics=True,
                                      physicsClientId=self.client)
        point, _ = pybullet.multiplyTransforms(state[4], state[5], self.hand_point,
                                               (0.0, 0.0, 0.0, 1.0))
        return np.array(point)

    def hand_jacobian(self) -> np.ndarray:
        """``d hand_position / d q_arm`` (m/rad), ``(3, 7)``, at the current joint angles."""
        return self._jacobian(self.hand_point)

    def hand_extent_jacobians(self) -> np.ndarray:
        """``d hand_extent / d q_arm`` (m/rad), ``(2, 3, 7)``: of the hand point and of the
        fingertips, at the current joint angles."""
        tip = (np.asarray(self.hand_point)
               + self.config.finger_reach_m * np.asarray(self.config.finger_axis))
        return np.stack([self._jacobian(self.hand_point), self._jacobian(tip)])

    def _jacobian(self, point) -> np.ndarray:
        """``(3, 7)`` (m/rad): of the point ``point (3,)`` (m) fixed in the hand link's URDF
        frame (a test checks it against finite differences) with respect to the arm's joints."""
        q = self._q_all.tolist()
        zeros = [0.0] * len(q)
        linear, _ = pybullet.calculateJacobian(self.robot, self.hand, list(point), q,
                                               zeros, zeros, physicsClientId=self.client)
        return np.asarray(linear)[:, self._arm_in_movable]

    def hand_extent(self) -> np.ndarray:
        """Points (m, world) that outline the hand: the hand point and the fingertips
        (``finger_reach_m`` along :meth:`finger_direction`), ``(2, 3)``."""
        palm = self.hand_position()
        return np.vstack([palm, palm + self.config.finger_reach_m * self.finger_direction()])

    def finger_direction(self) -> np.ndarray:
        """Unit vector (world) from the palm toward the fingertips, ``(3,)``."""
        state = pybullet.getLinkState(self.robot, self.hand, computeForwardKinematics=True,
                                      physicsClientId=self.client)
        rotation = np.asarray(pybullet.getMatrixFromQuaternion(state[5])).reshape(3, 3)
        return rotation @ np.asarray(self.config.finger_axis)

    def link_poses(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """World pose of every link's URDF frame: ``{name: (position (3,), xyzw (4,))}``,
        the base (root link) included; for tracing."""
        base = pybullet.getBasePositionAndOrientation(self.robot, physicsClientId=self.client)
        poses = {"root_link": (np.array(base[0]), np.array(base[1]))}
        states = pybullet.getLinkStates(self.robot, list(range(self.n_joints)),
                                        computeForwardKinematics=True,
                                        physicsClientId=self.client)
        for name, index in self.link_index.items():
            poses[name] = (np.array(states[index][4]), np.array(states[index][5]))
        return poses


#: Radius (m) of the probe :meth:`ICubKinematics.hand_shape_nearest` measures from.
_PROBE_RADIUS_M = 1e-4


class ICubKinematics(ICubBody):
    """Physics-free stand-in: :meth:`command_arm` sets the joints exactly; :meth:`step` does
    nothing. Forward kinematics and Jacobians are PyBullet's, as in :class:`ICubSim`."""

    _probe: int | None = None

    def command_arm(self, q) -> None:
        """Move the arm to ``q (7,)`` (rad) at once (clipped into the limits)."""
        self.set_arm(self.clip_to_limits(np.asarray(q, dtype=float)))

    def step(self) -> None:
        """Nothing moves by itself here."""

    def hand_shape_nearest(self, point, within_m: float = 1.0):
        """The point of the hand's collision shape nearest ``point (3,)`` (m, world) at the
        current joint angles, as ``(nearest (3,), normal (3,), distance)``: the point (m,
        world), the unit direction in which moving it takes it away from ``point``, and the
        signed distance (m; negative where ``point`` is inside the shape, the normal then
        the way out); ``None`` when the shape is further than ``within_m`` (m). (A probe
        sphere of no size stands at ``point``; this stand-in has no physics for it to
        disturb.)"""
        if self._probe is None:
            shape = pybullet.createCollisionShape(pybullet.GEOM_SPHERE, radius=_PROBE_RADIUS_M,
                                                  physicsClientId=self.client)
            self._probe = pybullet.createMultiBody(0.0, shape, physicsClientId=self.client)
        pybullet.resetBasePositionAndOrientation(self._probe, [float(v) for v in point],
                                                 (0.0, 0.0, 0.0, 1.0),
                                                 physicsClientId=self.client)
        found = pybullet.getClosestPoints(self.robot, self._probe, within_m, self.hand, -1,
                                          physicsClientId=self.client)
        if not found:
            return None
        # positionOnA (the hand), contactNormalOnB (from the probe toward the hand), distance.
        nearest = min(found, key=lambda contact: contact[8])
        return np.array(nearest[5]), np.array(nearest[7]), nearest[8] + _PROBE_RADIUS_M

    def hand_jacobian_at(self, point) -> np.ndarray:
        """``(3, 7)`` (m/rad): of the point ``point (3,)`` (m, world) taken as fixed to the hand
        link, at the current joint angles."""
        state = pybullet.getLinkState(self.robot, self.hand, computeForwardKinematics=True,
                                      physicsClientId=self.client)
        position, orientation = pybullet.invertTransform(state[4], state[5])
        local, _ = pybullet.multiplyTransforms(position, orientation, [float(v) for v in point],
                                               (0.0, 0.0, 0.0, 1.0))
        return self._jacobian(local)


class ICubSim(ICubBody):
    """The physics simulation: gravity, contacts, position-controlled joints at
    ``config.physics_hz``.

    The torso and every joint but the right arm's are held at zero by stiff position control
    (the paper's handover point is defined without torso motion); the arm's joints track the
    targets :meth:`command_arm` sets, with ``config.joint_force_nm`` and
    ``config.position_gain``.
    """

    def __init__(self, config: RobotConfig, base_position=(0.0, 0.0, 0.0),
                 base_orientation=(0.0, 0.0, 0.0, 1.0), gui: bool = False):
        super().__init__(config, base_position, base_orientation, gui)
        c = self.client
        pybullet.setGravity(0.0, 0.0, -9.81, physicsClientId=c)
        pybullet.setTimeStep(1.0 / config.physics_hz, physicsClientId=c)
        pybullet.setJointMotorControlArray(
            self.robot, self.held.tolist(), pybullet.POSITION_CONTROL,
            targetPositions=self.held_positions.tolist(), forces=[500.0] * self.held.size,
            physicsClientId=c)
        self.command_arm(np.asarray(config.rest_pose_rad, dtype=float))

    def command_arm(self, q) -> None:
        """Joint position targets ``q (7,)`` (rad, clipped into the limits) for the arm."""
        q = self.clip_to_limits(np.asarray(q, dtype=float))
        pybullet.setJointMotorControlArray(
            self.robot, self.arm.tolist(), pybullet.POSITION_CONTROL,
            targetPositions=q.tolist(), forces=[self.config.joint_force_nm] * 7,
            positionGains=[self.config.position_gain] * 7, physicsClientId=self.client)

    def step(self) -> None:
        """One physics step of ``1 / physics_hz`` s."""
        pybullet.stepSimulation(physicsClientId=self.client)
        self._q_all[self._arm_in_movable] = self.arm_positions()
