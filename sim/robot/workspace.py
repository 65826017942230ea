"""The right hand's reachable workspace with the torso still, mapped once by sampling.

``config.workspace_samples`` arm configurations drawn uniformly within the joint limits (seeded)
give hand points (forward kinematics, root frame); a hand target further than
``config.workspace_tolerance_m`` from every one of them is outside what the arm reaches and is
moved onto the nearest (:meth:`Workspace.clip`). The robot's *handover point*, as in the paper,
is the furthest point the hand reaches without moving the torso in the direction of the person,
at a given height: the reachable point of largest reach along ``direction`` in the slab
``|z - height| <= config.handover_height_band_m``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from dynamics.errors import MotorResonanceError

from .config import RobotConfig
from .icub import ICubKinematics

__all__ = ["Workspace", "map_workspace"]


@dataclass(frozen=True, eq=False)
class Workspace:
    """Sampled reachable hand points ``points (n, 3)`` (m, root frame), the configurations
    ``joints (n, 7)`` (rad) that reach them, the clip tolerance (m) and, derived, their k-d
    tree."""

    points: np.ndarray
    joints: np.ndarray
    tolerance_m: float
    tree: cKDTree = field(init=False, repr=False)

    def __post_init__(self):
        object.__setattr__(self, "tree", cKDTree(self.points))

    def distance(self, target) -> float:
        """Distance (m) from ``target (3,)`` to the nearest sampled reachable hand point."""
        return float(self.tree.query(np.asarray(target, dtype=float))[0])

    def contains(self, target) -> bool:
        """Whether ``target (3,)`` (m, root frame) is within the tolerance of the samples."""
        return self.distance(target) <= self.tolerance_m

    def clip(self, target) -> np.ndarray:
        """``target (3,)`` if reachable, else the nearest sampled reachable point (m)."""
        target = np.asarray(target, dtype=float)
        distance, index = self.tree.query(target)
        return target if distance <= self.tolerance_m else self.points[index].copy()

    def nearest_joints(self, target) -> np.ndarray:
        """The sampled configuration whose hand point is nearest ``target (3,)`` (rad)."""
        return self.joints[self.tree.query(np.asarray(target, dtype=float))[1]].copy()

    def furthest_reach(self, direction, height: float, band_m: float) -> np.ndarray:
        """The robot's handover point (m, root frame): see the module docstring.

        Parameters
        ----------
        direction : array_like (3,)
            Horizontal direction toward the person (root frame; normalised here).
        height : float
            Height (m, root frame) of the slab searched.
        band_m : float
            Half-height of the slab (m).
        """
        direction = np.asarray(direction, dtype=float)
        direction = direction / np.linalg.norm(direction)
        slab = np.abs(self.points[:, 2] - height) <= band_m
        if not slab.any():
            raise MotorResonanceError(f"the hand reaches no point at height {height:.3f} m "
                                      f"(root frame)")
        candidates = self.points[slab]
        return candidates[np.argmax(candidates @ direction)].copy()


def map_workspace(config: RobotConfig, rng: np.random.Generator,
                  body: ICubKinematics | None = None) -> Workspace:
    """Sample the reachable workspace (see the module docstring); ``body`` is reused if given
    (its arm is left at the rest pose)."""
    own = body is None
    body = ICubKinematics(config) if own else body
    try:
        joints = rng.uniform(body.lower, body.upper, (config.workspace_samples, 7))
        points = np.empty((joints.shape[0], 3))
        for i, q in enumerate(joints):
            body.set_arm(q)
            points[i] = body.hand_position()
        body.set_arm(np.asarray(config.rest_pose_rad, dtype=float))
    finally:
        if own:
            body.close()
    return Workspace(points, joints, config.workspace_tolerance_m)
