"""Position inverse kinematics of the iCub's right arm, the torso still: two solvers, one interface.

PyBullet's ``calculateInverseKinematics`` moves every movable joint, torso included, and applying
only its arm values misses by centimetres; both solvers here move the seven arm joints only and
keep them within their limits:

- :class:`DampedLeastSquaresIK`: damped least squares on the hand point's Jacobian
  (``calculateJacobian``; Wampler 1986, Nakamura & Hanafusa 1986),
  ``dq = J^T (J J^T + lambda^2 I)^-1 e + (I - J^# J) k (q_rest - q)``, with the rest pose as a
  null-space term (``J^#`` the damped pseudo-inverse), joints clamped at their limits and each
  iterate clipped into them, warm-started from the current pose;
- :class:`PinkIK`: ``pink``'s differential IK, a QP on Pinocchio's model of the same URDF with
  the joint limits as constraints and a posture task toward the rest pose (S. Caron's
  ``pin-pink``; optional: ``pip install motor-resonance[ik]``).

Both solve for the hand point in the robot's root frame (m) and return an :class:`IKResult`.
``resonance bench ik`` compares them on the same grid of reachable targets.
"""

from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from dynamics.errors import MotorResonanceError

from .config import RIGHT_ARM_JOINTS, RobotConfig
from .icub import ICubKinematics, model_file

__all__ = ["IKResult", "nearest_step", "DampedLeastSquaresIK", "PinkIK", "make_ik", "IK_SOLVERS"]

IK_SOLVERS = ("dls", "pink")


@dataclass(frozen=True)
class IKResult:
    """``q (7,)`` (rad, within the limits), the remaining hand-point error ``error_m`` (m) and
    the ``iterations`` taken."""

    q: np.ndarray
    error_m: float
    iterations: int


def _damped_pinv(J: np.ndarray, damping: float) -> np.ndarray:
    """``J^T (J J^T + lambda^2 I)^-1``, the damped pseudo-inverse of ``J (m, 7)``, ``(7, m)``."""
    return np.linalg.solve(J @ J.T + damping**2 * np.eye(J.shape[0]), J).T


def nearest_step(step, A, b) -> np.ndarray:
    """The joint step ``(n,)`` nearest ``step (n,)`` (least squares) with ``A s >= b``
    (``A (k, n)``, ``b (k,)``, a few rows): the small QP solved exactly over every set of
    active rows (the one whose multipliers are all non-negative and that meets every row).
    The zero step where no active set does (rows that contradict each other)."""
    step = np.asarray(step, dtype=float)
    A, b = np.atleast_2d(np.asarray(A, dtype=float)), np.asarray(b, dtype=float)
    if np.all(A @ step >= b):
        return step
    best, best_cost = np.zeros_like(step), np.inf
    for size in range(1, len(b) + 1):
        for active in map(list, combinations(range(len(b)), size)):
            gram = A[active] @ A[active].T
            if np.linalg.cond(gram) > 1e10:
                continue
            multipliers = np.linalg.solve(gram, b[active] - A[active] @ step)
            candidate = step + A[active].T @ multipliers
            cost = float(np.sum((candidate - step) ** 2))
            if (np.all(multipliers >= 0.0) and np.all(A @ candidate >= b - 1e-12)
                    and cost < best_cost):
                best, best_cost = candidate, cost
    return best


class DampedLeastSquaresIK:
    """Damped least squares with a rest-pose null-space term (see the module docstring).

    Parameters
    ----------
    config : RobotConfig
    damping : float
        ``lambda`` (m): the damping of ``J J^T``; it bounds the step near singularities.
    null_gain : float
        ``k``: how strongly each iteration pulls the redundant motion toward the rest pose.
    max_step_rad : float
        Largest joint change of one iteration (rad).
    tolerance_m, max_iterations : float, int
        Stop once the hand point is within ``tolerance_m`` of the target.
    stall_m : float
        ... or once an iteration brings it less than this (m) closer: the target is out of
        reach (the joint limits hold) and further iterations would only repeat.
    """

    name = "dls"

    def __init__(self, config: RobotConfig, damping: float = 0.01, null_gain: float = 0.02,
                 max_step_rad: float = 0.2, tolerance_m: float = 5e-4,
                 max_iterations: int = 60, stall_m: float = 1e-6):
        self.config = config
        self.damping, self.null_gain, self.max_step_rad = damping, null_gain, max_step_rad
        self.tolerance_m, self.max_iterations = tolerance_m, max_iterations
        self.stall_m = stall_m
        self.body = ICubKinematics(config)
        self.rest = np.asarray(config.rest_pose_rad, dtype=float)

    @property
    def lower(self) -> np.ndarray:
        return self.body.lower

    @property
    def upper(self) -> np.ndarray:
        return self.body.upper

    def close(self) -> None:
        self.body.close()

    def forward(self, q) -> np.ndarray:
        """The hand point (m, root frame) at ``q (7,)``."""
        self.body.set_arm(q)
        return self.body.hand_position()

    def _step(self, J, error, q) -> np.ndarray:
        """One damped least-squares step ``(7,)`` (rad) with the rest pose in the null space;
        a joint at a limit that the step would push beyond it is taken out of the Jacobian
        and the step recomputed (joint clamping, Baerlocher & Boulic 2004), so that the other
        joints do the work."""
        free = np.ones(7, dtype=bool)
        for _ in range(7):
            Jf = J * free
            pinv = _damped_pinv(Jf, self.damping)
            null = np.eye(7) - pinv @ Jf
            step = pinv @ error + null @ (self.null_gain * (self.rest - q) * free)
            blocked = free & (((q <= self.body.lower) & (step < 0.0))
                              | ((q >= self.body.upper) & (step > 0.0)))
            if not blocked.any():
                return step
            free &= ~blocked
        return step

    def solve(self, target, q_start, max_iterations: int | None = None) -> IKResult:
        """Joint angles that put the hand point at ``target (3,)`` (m, root frame), from
        ``q_start (7,)`` (rad), in at most ``max_iterations`` (default: the solver's)."""
        target = np.asarray(target, dtype=float)
        q = self.body.clip_to_limits(np.asarray(q_start, dtype=float))
        limit = self.max_iterations if max_iterations is None else max_iterations
        previous = np.inf
        for iteration in range(limit + 1):
            error = target - self.forward(q)
            norm = float(np.linalg.norm(error))
            # Done, out of iterations, or stuck (an unreachable target: the limits hold).
            if (norm <= self.tolerance_m or iteration == limit
                    or previous - norm < self.stall_m):
                return IKResult(q, norm, iteration)
            previous = norm
            step = self._step(self.body.hand_jacobian(), error, q)
            largest = np.abs(step).max()
            if largest > self.max_step_rad:
                step *= self.max_step_rad / largest
            q = self.body.clip_to_limits(q + step)
        raise AssertionError("unreachable")


class PinkIK:
    """``pink`` differential IK on Pinocchio's model of the arm (see the module docstring).

    Parameters
    ----------
    config : RobotConfig
    posture_cost : float
        Weight of the posture task toward the rest pose (the hand task's position cost is 1).
    dt : float
        Integration step (s) of each differential-IK iteration.
    solver : str
        The ``qpsolvers`` backend.
    tolerance_m, max_iterations : float, int
        As :class:`DampedLeastSquaresIK`.
    """

    name = "pink"

    def __init__(self, config: RobotConfig, posture_cost: float = 1e-3, dt: float = 0.05,
                 solver: str = "daqp", tolerance_m: float = 5e-4, max_iterations: int = 60):
        try:
            import pink
            import pinocchio
            from pink.tasks import FrameTask, PostureTask
        except ImportError as error:
            raise MotorResonanceError(
                f"the pink IK needs the optional 'ik' extra (pin-pink, daqp): "
                f"pip install 'motor-resonance[ik]' ({error})") from None
        self._pink, self._pin = pink, pinocchio
        full = pinocchio.buildModelFromUrdf(model_file(config.model))
        locked = [full.getJointId(name) for name in full.names[1:]
                  if name not in RIGHT_ARM_JOINTS]
        self.model = pinocchio.buildReducedModel(full, locked, pinocchio.neutral(full))
        order = [self.model.names[i] for i in range(1, self.model.njoints)]
        if tuple(order) != RIGHT_ARM_JOINTS:
            raise MotorResonanceError(f"unexpected arm joints in the Pinocchio model: {order}")
        self.data = self.model.createData()
        self.lower = np.asarray(self.model.lowerPositionLimit, dtype=float)
        self.upper = np.asarray(self.model.upperPositionLimit, dtype=float)
        self.frame = config.hand_frame
        self._frame_id = self.model.getFrameId(self.frame)
        self.hand_task = FrameTask(self.frame, position_cost=1.0, orientation_cost=0.0)
        self.posture_task = PostureTask(cost=posture_cost)
        self.posture_task.set_target(np.asarray(config.rest_pose_rad, dtype=float))
        self.dt, self.solver = dt, solver
        self.tolerance_m, self.max_iterations = tolerance_m, max_iterations

    def close(self) -> None:
        """Nothing to release."""

    def forward(self, q) -> np.ndarray:
        """The hand point (m, root frame) at ``q (7,)``."""
        self._pin.framesForwardKinematics(self.model, self.data, np.asarray(q, dtype=float))
        return np.array(self.data.oMf[self._frame_id].translation)

    def solve(self, target, q_start) -> IKResult:
        """As :meth:`DampedLeastSquaresIK.solve`."""
        target = np.asarray(target, dtype=float)
        q = np.clip(np.asarray(q_start, dtype=float), self.lower, self.upper)
        configuration = self._pink.Configuration(self.model, self.data, q)
        self.hand_task.set_target(self._pin.SE3(np.eye(3), target))
        tasks = [self.hand_task, self.posture_task]
        for iteration in range(self.max_iterations + 1):
            hand = configuration.get_transform_frame_to_world(self.frame).translation
            norm = float(np.linalg.norm(target - hand))
            if norm <= self.tolerance_m or iteration == self.max_iterations:
                return IKResult(np.clip(configuration.q, self.lower, self.upper), norm,
                                iteration)
            velocity = self._pink.solve_ik(configuration, tasks, self.dt, solver=self.solver,
                                           safety_break=False)
            configuration.integrate_inplace(velocity, self.dt)
        raise AssertionError("unreachable")


def make_ik(name: str, config: RobotConfig):
    """The solver called ``name`` (one of :data:`IK_SOLVERS`)."""
    if name == "dls":
        return DampedLeastSquaresIK(config)
    if name == "pink":
        return PinkIK(config)
    raise MotorResonanceError(f"unknown IK solver {name!r}; choose from {', '.join(IK_SOLVERS)}")
