"""The model's task frame and the robot's root frame: one rigid transform, ``root2task``.

The task frame is the frame the model was trained in (the capture frame of the recordings: z
up, +y from the leader toward the follower, metres); the simulation's world frame is the task
frame, and the robot's root sits in it at ``root2task``. Positions map with rotation and
translation, velocities with the rotation only.

The default calibration does what the paper did: the robot takes the follower's place facing
the leader (its forward axis along -y of the task frame) and is placed so that its own
handover point, the furthest point its hand reaches without moving the torso, toward the leader
and at ``RobotConfig.handover_height_m`` above its root, coincides with the learned handover
point (the leader's mean hand position at the exchange). The iCub's arm is much shorter than an
adult's: standing where the follower sat would leave the person's hand out of reach.

A calibration file (``--frame CALIB.json``) gives the transform explicitly, and for a live
session the lab's capture frame to the task frame (the paper referenced the wrist to a rigid
body on the iCub's torso)::

    {"root2task": {"rotation_xyzw": [qx, qy, qz, qw], "translation_m": [x, y, z]},
     "capture2task": {"rotation_xyzw": [...], "translation_m": [...]}}
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from dynamics._checks import finite_point
from dynamics.errors import DataError
from sim.data.recordings import (
    FRAME_DIRECTION_TOLERANCE_DEG,
    MILLIMETRE_SUSPICION_M,
    horizontal_angle_from_y,
)

from .config import RobotConfig
from .icub import ROOT_FORWARD
from .workspace import Workspace

__all__ = ["RootToTask", "check_default_frame", "default_calibration", "read_calibration",
           "write_calibration"]

#: What a calibration file holds: its transforms, and each transform's two fields.
CALIBRATION_KEYS = ("root2task", "capture2task")
TRANSFORM_FIELDS = ("rotation_xyzw", "translation_m")

#: The direction from the follower toward the leader in the task frame.
TOWARD_LEADER = np.array([0.0, -1.0, 0.0])


@dataclass(frozen=True, eq=False)
class RootToTask:
    """``x_task = R x_root + t``: ``rotation`` (3, 3), orthonormal, and ``translation`` (3,)
    (m)."""

    rotation: np.ndarray
    translation: np.ndarray

    def __post_init__(self):
        rotation = np.array(self.rotation, dtype=float)
        if rotation.shape != (3, 3) or not np.allclose(rotation @ rotation.T, np.eye(3),
                                                        atol=1e-9) or np.linalg.det(rotation) < 0:
            raise ValueError(f"rotation must be a proper 3 x 3 rotation, got {rotation.tolist()}")
        rotation.setflags(write=False)
        object.__setattr__(self, "rotation", rotation)
        object.__setattr__(self, "translation", finite_point("translation", self.translation, 3))

    @property
    def quaternion_xyzw(self) -> np.ndarray:
        """The rotation as an xyzw quaternion (PyBullet's order)."""
        return Rotation.from_matrix(self.rotation).as_quat()

    def to_task(self, points) -> np.ndarray:
        """Root-frame positions ``(..., 3)`` (m) in the task frame."""
        return np.asarray(points, dtype=float) @ self.rotation.T + self.translation

    def to_root(self, points) -> np.ndarray:
        """Task-frame positions ``(..., 3)`` (m) in the root frame."""
        return (np.asarray(points, dtype=float) - self.translation) @ self.rotation

    def vector_to_task(self, vectors) -> np.ndarray:
        """Root-frame velocities or directions ``(..., 3)`` in the task frame."""
        return np.asarray(vectors, dtype=float) @ self.rotation.T

    def vector_to_root(self, vectors) -> np.ndarray:
        """Task-frame velocities or directions ``(..., 3)`` in the root frame."""
        return np.asarray(vectors, dtype=float) @ self.rotation


def facing_leader() -> np.ndarray:
    """The rotation that turns the robot's forward axis toward the leader, z up, (3, 3)."""
    forward, target = ROOT_FORWARD, TOWARD_LEADER
    angle = np.arctan2(target[1], target[0]) - np.arctan2(forward[1], forward[0])
    return Rotation.from_euler("z", angle).as_matrix()


def check_default_frame(handover_point, follower_end) -> None:
    """Refuse a model whose frame the default placement does not fit: its follower's hand at
    the exchange, ``follower_end (3,)`` (m, task frame: the follower DS's attractor), further
    than :data:`sim.data.recordings.FRAME_DIRECTION_TOLERANCE_DEG` from +y of its
    ``handover_point (3,)`` (the leader's hand there; 1 degree in the shipped models, both
    hands holding the object side by side along +y). The robot would stand beside the person
    or where they are: in a reviewer's replays of a model trained in a frame turned by 180
    degrees, 6 of 12 handovers were contacts.

    Raises
    ------
    DataError
        Naming the angle and the ``--frame`` that places the robot instead."""
    toward = np.asarray(follower_end, dtype=float)[:2] - np.asarray(handover_point, float)[:2]
    angle = horizontal_angle_from_y(toward)
    if np.linalg.norm(toward) > 0.0 and angle > FRAME_DIRECTION_TOLERANCE_DEG:
        raise DataError(
            f"the model's frame is not the one the default robot placement takes (z up, +y "
            f"from the leader toward the follower): its follower's hand at the exchange is "
            f"{angle:.0f} degrees from +y of the leader's; give --frame CALIB.json with the "
            "robot's root2task (see docs/simulation.md, frames)")


def default_calibration(config: RobotConfig, workspace: Workspace, handover_point,
                        follower_end=None) -> tuple[RootToTask, np.ndarray]:
    """The default ``root2task`` (see the module docstring) and the robot's handover point in
    its root frame (m); ``handover_point (3,)`` is the learned one (m, task frame), and
    ``follower_end (3,)``, where the follower's hand meets it (None: not checked), is checked
    against it (:func:`check_default_frame`)."""
    if follower_end is not None:
        check_default_frame(handover_point, follower_end)
    rotation = facing_leader()
    toward = rotation.T @ TOWARD_LEADER
    robot_point = workspace.furthest_reach(toward, config.handover_height_m,
                                           config.handover_height_band_m)
    translation = np.asarray(handover_point, dtype=float) - rotation @ robot_point
    return RootToTask(rotation, translation), robot_point


def read_calibration(path, key: str = "root2task") -> RootToTask:
    """A rigid transform from a calibration file (see the module docstring): ``root2task``
    (where the robot stands) or, for a live session, ``capture2task`` (the lab's capture frame
    to the model's task frame), each ``{"rotation_xyzw", "translation_m"}``.

    Anything else in the file is refused, not ignored: a key the file names twice (which one
    holds?), a transform other than those two (``root2Task`` would leave the robot where the
    default puts it), a field of a transform other than those two (a ``scale`` would make it
    non-rigid, and a rigid one is all this reads), a number written as text or a boolean; and
    a translation beyond :data:`sim.data.recordings.MILLIMETRE_SUSPICION_M` on an axis is read
    as millimetres or centimetres, as a recording's positions are (a robot hundreds of metres
    from the person never reaches them: every handover would time out without a word).

    Raises
    ------
    DataError
        Naming the file and the field.
    """
    path = Path(path)
    try:
        content = json.loads(path.read_text(encoding="utf-8"),
                             object_pairs_hook=_without_duplicates(path))
        spec = content[key] if isinstance(content, dict) else None
        if spec is None:
            raise KeyError(key)
        _only(content, CALIBRATION_KEYS, path, "")
        _only(spec, TRANSFORM_FIELDS, path, f"{key}.")
        for name in TRANSFORM_FIELDS:
            if not isinstance(spec[name], list) or not all(
                    isinstance(v, int | float) and not isinstance(v, bool) for v in spec[name]):
                raise DataError(f"expected a list of numbers, got {spec[name]!r}", path,
                                field=f"{key}.{name}")
        quaternion = np.asarray(spec["rotation_xyzw"], dtype=float)
        translation = spec["translation_m"]
    except DataError:
        raise
    except FileNotFoundError:
        raise DataError("no such calibration file", path) from None
    except (UnicodeDecodeError, json.JSONDecodeError) as error:
        raise DataError(f"not a JSON calibration ({error})", path) from None
    except (KeyError, TypeError, ValueError) as error:
        raise DataError(f"expected {key}.rotation_xyzw (4 numbers) and {key}.translation_m "
                        f"(3 numbers): {error}", path, field=key) from None
    norm = np.linalg.norm(quaternion) if quaternion.shape == (4,) else 0.0
    if not (np.isfinite(norm) and abs(norm - 1.0) < 1e-3):
        raise DataError(f"rotation_xyzw must be a unit quaternion, got {quaternion.tolist()}",
                        path, field=f"{key}.rotation_xyzw")
    try:
        transform = RootToTask(Rotation.from_quat(quaternion).as_matrix(), translation)
    except ValueError as error:
        raise DataError(str(error), path, field=f"{key}.translation_m") from None
    if np.abs(transform.translation).max() > MILLIMETRE_SUSPICION_M:
        raise DataError(f"{transform.translation.tolist()} is further than "
                        f"{MILLIMETRE_SUSPICION_M:g} m on an axis: millimetres or centimetres? "
                        "(the translation is in metres)", path, field=f"{key}.translation_m")
    return transform


def _without_duplicates(path: Path):
    """A ``json.loads`` hook refusing an object that names a key twice (json keeps the last)."""

    def pairs(items):
        names = [name for name, _ in items]
        for name in names:
            if names.count(name) > 1:
                raise DataError(f"{name!r} is given twice", path, field=name)
        return dict(items)

    return pairs


def _only(table, allowed, path: Path, prefix: str) -> None:
    if not isinstance(table, dict):
        raise TypeError(f"{prefix.rstrip('.') or 'the file'} is not a JSON object")
    for name in table:
        if name not in allowed:
            raise DataError(f"unknown field; expected only "
                            f"{', '.join(prefix + a for a in allowed)}"
                            + (" (a rigid transform)" if prefix else ""),
                            path, field=f"{prefix}{name}")


def write_calibration(path, calibration: RootToTask) -> Path:
    """Write ``calibration`` as a calibration file; returns its path."""
    path = Path(path)
    path.write_text(json.dumps({"root2task": {
        "rotation_xyzw": calibration.quaternion_xyzw.tolist(),
        "translation_m": calibration.translation.tolist()}}, indent=2) + "\n", encoding="utf-8")
    return path
