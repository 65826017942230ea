"""sim.robot: the iCub bodies, IK over a grid of reachable targets, workspace, frames, the
controller's limits and the outcome rules on scripted scenes (PyBullet DIRECT)."""

import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest
from _robust import hand_clearances

from dynamics.errors import DataError
from sim.bench.ik import TRACK_TICKS, target_grid
from sim.robot.config import OutcomeConfig, RobotConfig, SceneConfig
from sim.robot.controller import CLEARANCE_MARGIN_M, ArmController
from sim.robot.frames import (
    RootToTask,
    default_calibration,
    facing_leader,
    read_calibration,
    write_calibration,
)
from sim.robot.icub import ICubKinematics, ICubSim
from sim.robot.ik import DampedLeastSquaresIK, nearest_step
from sim.robot.outcome import TrialMonitor
from sim.robot.scene import HandoverScene
from sim.robot.workspace import map_workspace

CONFIG = RobotConfig()


@pytest.fixture(scope="module")
def ik():
    solver = DampedLeastSquaresIK(CONFIG)
    yield solver
    solver.close()


@pytest.fixture(scope="module")
def workspace(ik):
    return map_workspace(CONFIG, np.random.default_rng(0), ik.body)


def test_the_torso_and_every_joint_but_the_arm_stay_still():
    with ICubSim(CONFIG) as robot:
        robot.command_arm([-0.8, 0.5, 0.2, 1.2, 0.3, -0.5, 0.1])
        for _ in range(240):
            robot.step()
        import pybullet

        angles = [pybullet.getJointState(robot.robot, int(j), physicsClientId=robot.client)[0]
                  for j in robot.held]
        np.testing.assert_allclose(angles, robot.held_positions, atol=1e-3)
        torso = [pybullet.getJointState(robot.robot, int(j), physicsClientId=robot.client)[0]
                 for j in robot.torso]
        np.testing.assert_allclose(torso, 0.0, atol=1e-3)
        np.testing.assert_allclose(robot.arm_positions(), [-0.8, 0.5, 0.2, 1.2, 0.3, -0.5, 0.1],
                                   atol=2e-3)


def test_the_kinematic_stand_in_matches_the_physics_at_rest():
    q = [-0.5, 0.4, 0.1, 1.0, 0.5, -0.8, 0.0]
    with ICubKinematics(CONFIG) as kinematic, ICubSim(CONFIG) as physics:
        kinematic.command_arm(q)
        physics.command_arm(q)
        for _ in range(480):
            physics.step()
        np.testing.assert_allclose(physics.hand_position(), kinematic.hand_position(),
                                   atol=2e-3)


def test_hand_jacobians_match_finite_differences(ik):
    body = ik.body
    q = np.array([-0.5, 0.5, 0.2, 1.0, 0.1, -0.2, 0.1])
    body.set_arm(q)
    J = body.hand_jacobian()
    extent = body.hand_extent_jacobians()
    numeric = np.empty((2, 3, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = 1e-4
        body.set_arm(q + dq)
        ahead = body.hand_extent()
        body.set_arm(q - dq)
        numeric[:, :, i] = (ahead - body.hand_extent()) / 2e-4
    np.testing.assert_allclose(J, numeric[0], atol=5e-4)
    np.testing.assert_allclose(extent, numeric, atol=5e-4)
    assert np.abs(extent[1] - extent[0]).max() > 0.02  # the fingertips' own lever
    body.set_arm(q)
    np.testing.assert_allclose(body.hand_jacobian_at(body.hand_extent()[1]), extent[1],
                               atol=1e-9)


def test_the_nearest_point_of_the_hands_shape_is_on_it_and_nearest(ik):
    body = ik.body
    body.set_arm(np.asarray(CONFIG.rest_pose_rad))
    hand = body.hand_position()
    rng = np.random.default_rng(4)
    for _ in range(20):
        probe = hand + rng.uniform(0.15, 0.4) * _unit(rng.normal(size=3))
        nearest, normal, distance = body.hand_shape_nearest(probe)
        assert distance == pytest.approx(np.linalg.norm(nearest - probe), abs=1e-6)
        np.testing.assert_allclose(normal, _unit(nearest - probe), atol=1e-6)
        # On the shape: the point found from just off it, back along the normal, is itself.
        np.testing.assert_allclose(body.hand_shape_nearest(nearest - 0.01 * normal)[0],
                                   nearest, atol=1e-3)
        # Nearer than the hand point, which is inside the shape, and than any other point
        # of the shape found from elsewhere.
        others = [body.hand_shape_nearest(hand + 0.3 * _unit(rng.normal(size=3)))[0]
                  for _ in range(10)]
        assert distance <= min(np.linalg.norm(point - probe)
                               for point in [hand, *others]) + 1e-6
    # Inside the shape (the hand point is): a negative distance; just past the surface
    # point found, away from the hand point, outside.
    nearest, normal, distance = body.hand_shape_nearest(hand)
    assert distance < 0.0
    assert np.linalg.norm(nearest - hand) == pytest.approx(-distance, abs=1e-6)
    assert body.hand_shape_nearest(nearest - 0.002 * normal)[2] > 0.0
    assert body.hand_shape_nearest(hand + [0.0, 0.0, 0.9], within_m=0.5) is None


def test_nearest_step_is_the_least_squares_step_within_the_rows():
    rng = np.random.default_rng(3)
    for _ in range(200):
        step = rng.normal(size=7)
        A = rng.normal(size=(rng.integers(1, 4), 7))
        b = -rng.uniform(0.0, 1.0, size=len(A))
        kept = nearest_step(step, A, b)
        assert np.all(A @ kept >= b - 1e-9)
        # No step within the rows is nearer: against a dense sample of feasible ones...
        trials = kept + 0.3 * rng.normal(size=(2000, 7))
        feasible = trials[np.all(trials @ A.T >= b, axis=1)]
        assert np.all(np.linalg.norm(feasible - step, axis=1)
                      >= np.linalg.norm(kept - step) - 1e-9)
        # ... and the optimality conditions: the change is a non-negative mix of active rows.
        active = np.abs(A @ kept - b) < 1e-9
        if active.any():
            mix, *_ = np.linalg.lstsq(A[active].T, kept - step, rcond=None)
            np.testing.assert_allclose(A[active].T @ mix, kept - step, atol=1e-9)
            assert np.all(mix >= -1e-9)
        else:
            np.testing.assert_allclose(kept, step)


def test_ik_reaches_a_grid_of_reachable_targets_within_the_limits(ik):
    grid = target_grid(CONFIG, np.random.default_rng(0))[::4]
    assert len(grid) > 60
    rest = np.asarray(CONFIG.rest_pose_rad)
    start = ik.forward(rest)
    cold, tracked = [], []
    for target in grid:
        solved = ik.solve(target, rest)
        cold.append(solved.error_m)
        q = rest
        for k in range(1, TRACK_TICKS + 1, 5):
            solved = ik.solve(start + (k / TRACK_TICKS) * (target - start), q)
            q = solved.q
            assert np.all(q >= ik.lower - 1e-12) and np.all(q <= ik.upper + 1e-12)
        tracked.append(ik.solve(target, q).error_m)
    # Measured: 97 % within 1 mm either way (resonance bench ik).
    assert np.mean(np.array(cold) <= 1e-3) >= 0.9
    assert np.mean(np.array(tracked) <= 1e-3) >= 0.9
    assert np.median(tracked) < 5e-4


def test_ik_of_an_unreachable_target_stops_early_within_the_limits(ik):
    solved = ik.solve([-2.0, 0.0, 0.0], np.asarray(CONFIG.rest_pose_rad))
    assert solved.error_m > 1.0 and solved.iterations < ik.max_iterations
    assert np.all(solved.q >= ik.lower) and np.all(solved.q <= ik.upper)


def test_workspace_clip_keeps_reachable_targets_and_moves_others(workspace):
    inside = workspace.points[123]
    np.testing.assert_array_equal(workspace.clip(inside), inside)
    outside = np.array([-1.0, 0.1, 0.1])
    clipped = workspace.clip(outside)
    assert workspace.contains(clipped) and np.linalg.norm(clipped - outside) > 0.5


def test_the_robots_handover_point_is_its_furthest_reach_toward_the_person(workspace):
    handover = np.array([0.01, -0.04, 1.0])
    calibration, robot_point = default_calibration(CONFIG, workspace, handover)
    np.testing.assert_allclose(calibration.to_task(robot_point), handover, atol=1e-12)
    # The robot faces the leader: its forward axis (-x of the root frame) is -y of the task.
    np.testing.assert_allclose(calibration.vector_to_task([-1.0, 0.0, 0.0]), [0, -1, 0],
                               atol=1e-12)
    slab = np.abs(workspace.points[:, 2] - CONFIG.handover_height_m) <= 0.02
    assert -robot_point[0] == pytest.approx(np.max(-workspace.points[slab, 0]))


def test_frames_map_positions_with_translation_and_velocities_without():
    frame = RootToTask(facing_leader(), [0.2, 0.3, 0.9])
    point = np.array([0.1, -0.2, 0.3])
    np.testing.assert_allclose(frame.to_root(frame.to_task(point)), point, atol=1e-12)
    np.testing.assert_allclose(frame.vector_to_task(point),
                               frame.to_task(point) - frame.translation, atol=1e-12)
    with pytest.raises(ValueError, match="proper 3 x 3 rotation"):
        RootToTask(np.diag([1.0, 1.0, -1.0]), [0, 0, 0])


def test_calibration_files_round_trip_and_bad_ones_are_named(tmp_path):
    frame = RootToTask(facing_leader(), [0.2, 0.3, 0.9])
    loaded = read_calibration(write_calibration(tmp_path / "c.json", frame))
    np.testing.assert_allclose(loaded.rotation, frame.rotation, atol=1e-12)
    (tmp_path / "bad.json").write_text(json.dumps(
        {"root2task": {"rotation_xyzw": [0, 0, 0, 2], "translation_m": [0, 0, 0]}}))
    with pytest.raises(DataError, match="bad.json, field 'root2task.rotation_xyzw': .*unit"):
        read_calibration(tmp_path / "bad.json")
    (tmp_path / "nan.json").write_text(
        '{"root2task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, NaN, 0]}}')
    with pytest.raises(DataError, match="translation must be finite"):
        read_calibration(tmp_path / "nan.json")


@pytest.mark.parametrize("text, says", [
    # A scale is not a rigid transform: ignored, millimetres were read as metres.
    ('{"capture2task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0], '
     '"scale": 0.001}}', "field 'capture2task.scale': unknown field; expected only "
                         "capture2task.rotation_xyzw, capture2task.translation_m"),
    # A misspelt transform: ignored, the robot stood where the default puts it.
    ('{"capture2task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0]}, '
     '"root2Task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0]}}',
     "field 'root2Task': unknown field; expected only root2task, capture2task"),
    # Given twice: json kept the last one.
    ('{"capture2task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": [0, 0, 0]}, '
     '"capture2task": {"rotation_xyzw": [0, 0, 1, 0], "translation_m": [0, 0, 0]}}',
     "field 'capture2task': 'capture2task' is given twice"),
    # Text and booleans were converted to numbers.
    ('{"capture2task": {"rotation_xyzw": ["0", "0", "0", "1"], "translation_m": [0, 0, 0]}}',
     "field 'capture2task.rotation_xyzw': expected a list of numbers"),
    ('{"capture2task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": [true, 0, 0]}}',
     "field 'capture2task.translation_m': expected a list of numbers"),
    # Millimetres: read as metres, the robot (or the capture) hundreds of metres away, every
    # handover a timeout.
    ('{"capture2task": {"rotation_xyzw": [0, 0, 0, 1], "translation_m": [170, 300, 890]}}',
     "field 'capture2task.translation_m': [170.0, 300.0, 890.0] is further than 50 m on an "
     "axis: millimetres or centimetres?"),
])
def test_a_calibration_holding_anything_but_rigid_transforms_is_refused(tmp_path, text, says):
    (tmp_path / "c.json").write_text(text)
    with pytest.raises(DataError, match=re.escape(f"c.json, {says}")):
        read_calibration(tmp_path / "c.json", "capture2task")


def test_the_controller_bounds_the_hand_speed_and_keeps_clear_of_the_wrist(ik, workspace):
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    start = controller.target.copy()
    controller.couple([0.0, -10.0, 0.0])
    assert np.linalg.norm(controller.target - start) <= CONFIG.max_hand_speed_m_s \
        * controller.dt + 1e-9
    controller.couple([np.nan, 0.0, 0.0])
    wrist = controller.target + np.array([0.0, -0.05, 0.0])
    shift = controller.clear_of([controller.target], wrist)
    assert np.linalg.norm(controller.target + shift - wrist) == pytest.approx(
        CONFIG.person_clearance_m + CLEARANCE_MARGIN_M)
    assert not np.any(controller.clear_of([controller.target], wrist + [0, -0.5, 0]))
    q = controller.q.copy()
    controller.couple([0.0, -0.3, 0.0], wrist=[np.nan, 0.0, 0.0])
    np.testing.assert_array_equal(controller.q, q)  # a wrist it cannot place: the arm holds


def test_a_shaping_the_arm_cannot_follow_in_time_does_not_push_the_state_to_the_person(
        ik, workspace):
    # The person's wrist appears 5 cm from the hand: the clearance shifts the arm's goal 6 cm
    # away from it at once, more than the joints' speed limit lets the arm go in a tick.
    # Charging that shortfall to the DS's state would move the state 5 cm toward the wrist.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    for _ in range(20):
        controller.couple([0.0, 0.0, 0.0])
    state, hand = controller.target.copy(), controller.target.copy()
    wrist = state + np.array([0.0, -0.05, 0.0])
    controller.couple([0.0, 0.0, 0.0], wrist=wrist)
    reached = calibration.to_task(ik.forward(controller.q))
    assert 0.0 < np.linalg.norm(reached - hand) < 0.03  # the arm went part of the way
    # Only what the arm missed across the shift (its joints' path is not straight) is the
    # state's.
    assert np.linalg.norm(controller.target - state) < 0.003
    # Then the arm backs out until its hand point, fingertips and shape are clear of the
    # wrist (the shape needs the hand point further than its own 11 cm); the state follows
    # it back, never toward the wrist, and ends where the arm is less the shaping.
    distance = np.linalg.norm(controller.target - wrist)
    for _ in range(60):
        controller.couple([0.0, 0.0, 0.0], wrist=wrist)
        assert np.linalg.norm(controller.target - wrist) >= distance - 1e-9
        distance = np.linalg.norm(controller.target - wrist)
    clear, kept = _clearances(controller, calibration, wrist)
    assert np.all(clear >= kept - 1e-9) and clear[0] < kept[0] + 0.05
    points = _hand_points(controller, calibration)
    shaping = controller.clear_of(points, wrist)
    np.testing.assert_allclose(controller.target, points[0] - shaping, atol=0.01)


def test_what_the_arm_cannot_follow_never_moves_the_state_toward_the_person(ik, workspace):
    # A hand blocked 8 cm below its target (the pre-grasp offset fully on) beside the
    # person's wrist, the arm out of reach there: the shortfall across the shaping is the
    # state's, and charged as it came it took the state (and the hand after it) to within
    # 1 cm of the wrist; the old rule, everything charged to the state, to 4.3 cm.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    for _ in range(15):
        controller.couple([-0.0614, 0.2866, -0.0638])
    for _ in range(20):
        controller.couple([0.0, 0.0, 0.0])
    state = controller.target.copy()
    wrist = state + np.array([0.0704, -0.0293, 0.0429])
    for _ in range(30):
        controller.couple([0.0, 0.0, 0.0], hand=state - [0.0, 0.0, 0.08], wrist=wrist)
        assert np.linalg.norm(controller.target - wrist) >= np.linalg.norm(state - wrist) - 1e-9
        reached = calibration.to_task(ik.forward(controller.q))
        assert np.linalg.norm(reached - wrist) > 0.05
        assert np.linalg.norm(controller.target - reached) <= (
            CONFIG.person_clearance_m + CONFIG.approach_back_m)


def _hand_points(controller, calibration):
    """The hand point and the fingertips (m, task frame) where the joint targets put them."""
    controller.ik.forward(controller.q)
    return np.array([calibration.to_task(p) for p in controller.ik.body.hand_extent()])


def _clearances(controller, calibration, wrist):
    """How far (m) the hand point, the fingertips and the hand's shape (signed) are from
    ``wrist`` (task frame) where the joint targets put them, and how far each is kept,
    ``(3,)`` each."""
    return (hand_clearances(controller.ik, calibration, controller.q, wrist),
            controller.clearances_m)


@pytest.mark.parametrize("aim", ["wrist", "goal"])
def test_the_hand_slides_along_the_clearance_never_into_it(ik, workspace, aim):
    # Random starts, the person's wrist 15-30 cm away, the command straight at the wrist
    # (or at a goal 11.5-13 cm from it, where a handover's goal lies) at the arm's top speed:
    # aimed outside the ball, the joints' path went inside it, the hand point to 8.4 cm of
    # the wrist and the fingertips to 6.2 cm, and the hand's shape up to 7.6 cm into its 9 cm
    # ball, before the joint steps were kept clear.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    rng = np.random.default_rng(1)
    moved = []
    for _ in range(12):
        controller = _reached_at_random(calibration, workspace, ik, rng, (10, 40))
        points = _hand_points(controller, calibration)
        wrist = points[0] + rng.uniform(0.15, 0.3) * _unit(rng.normal(size=3))
        goal = wrist + rng.uniform(0.115, 0.13) * _unit(rng.normal(size=3))
        floor = np.minimum(*_clearances(controller, calibration, wrist)[::-1])
        start = points[0]
        for _ in range(150):
            toward = (wrist if aim == "wrist" else goal) - controller.target
            controller.couple(CONFIG.max_hand_speed_m_s * _unit(toward), points[0], wrist,
                              points)
            points = _hand_points(controller, calibration)
            assert np.all(_clearances(controller, calibration, wrist)[0] >= floor - 1e-9)
        moved.append(np.linalg.norm(points[0] - start))
    assert np.median(moved) > 0.04  # the hand went on, along the balls, not frozen at them


@pytest.mark.parametrize("path", ["rest", "carry", "given up"])
def test_going_back_and_carrying_keep_clear_of_the_wrist(ik, workspace, path):
    # Random reached poses, the person's wrist 6-14 cm off the middle of the straight way
    # back (to rest, also for a reach given up, or to the carry's point), the hand clear of
    # it to begin with: only the coupled reach kept the hand clear, and going back the hand
    # point, the fingertips or the shape went into their balls (19 of 60 such starts to
    # rest, 27 of 60 carrying, in a review). Every path now slides along them.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    rng = np.random.default_rng(2)
    moved = []
    for _ in range(10):
        controller = _reached_at_random(calibration, workspace, ik, rng, (20, 50),
                                        lean=[1.0, 0.0, 0.5])
        hand = _hand_points(controller, calibration)[0]
        way = controller.rest_position if path != "carry" else (
            hand + CONFIG.carry_back_m * controller._toward_robot(controller.target))
        while True:  # a wrist the hand starts clear of
            across = np.cross(way - hand, rng.normal(size=3))
            wrist = 0.5 * (hand + way) + rng.uniform(0.06, 0.14) * _unit(across)
            distances, floor = _clearances(controller, calibration, wrist)
            if np.all(distances >= floor):
                break
        start = hand
        controller._back_offs = CONFIG.back_off_retries + 1  # (only "given up" reads it)
        for _ in range(300):
            if path == "rest":
                controller.go_to_rest(wrist)
            elif path == "carry":
                controller.carry(wrist)
            else:  # still engaged, the coupling asking the hand out
                controller.couple([0.3, 0.0, 0.0], _hand_points(controller, calibration)[0],
                                  wrist)
            assert np.all(_clearances(controller, calibration, wrist)[0] >= floor - 1e-9)
        moved.append(np.linalg.norm(_hand_points(controller, calibration)[0] - start))
    assert np.median(moved) > 0.04  # the hand went on, along the balls, not frozen at them


def test_going_back_with_no_wrist_perceived_reaches_rest(ik, workspace):
    # Coupled, a wrist that is not finite holds the arm; going back to rest is the safe
    # default, and an unknown wrist must not hold the arm out there.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    for _ in range(40):
        controller.couple([0.3, 0.0, 0.2])
    far = controller.rest_position + [0.0, -0.6, 0.0]  # perceived, but far from the way
    for wrist in (np.full(3, np.nan), far):
        out = controller.target.copy()
        for _ in range(300):
            controller.go_to_rest(wrist)
        assert controller.at_rest, wrist
        for _ in range(40):
            controller.couple(0.3 * _unit(out - controller.target))


def test_a_carry_is_over_where_the_arm_gets_nearest_its_point(ik, workspace):
    # The carry's point, 15 cm from where the object was taken toward the shoulder, is
    # often out of reach: the carry never came within 1 cm of it in the 44 held-out
    # handovers, so a live session's park never counted a carried object as parked.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    for _ in range(40):
        controller.couple([0.3, 0.0, 0.2])
    assert not controller.carry_over  # no carry begun
    ticks = 0
    while not controller.carry_over:
        controller.carry()
        ticks += 1
        assert ticks < 300
    short = np.linalg.norm(controller.target - controller.carry_position)
    for _ in range(50):  # over: the arm gets no nearer
        controller.carry()
    assert np.linalg.norm(controller.target - controller.carry_position) > short - 2e-3
    controller.go_to_rest()
    assert not controller.carry_over


def _reached_at_random(calibration, workspace, ik, rng, ticks, lean=(0.0, 0.0, 0.0)):
    """An arm controller driven from rest for a random number of ticks in ``ticks`` (low,
    high), each at 0.3 m/s in a random direction leaning toward ``lean (3,)``."""
    controller = ArmController(CONFIG, calibration, workspace, ik)
    for _ in range(rng.integers(*ticks)):
        controller.couple(0.3 * _unit(rng.normal(size=3) + lean))
    return controller


def _unit(vector):
    return vector / np.linalg.norm(vector)


def test_a_wrist_inside_the_hands_shape_lets_the_hand_out(ik, workspace):
    # The person's wrist inside the hand's collision shape, 1 cm from its surface, just past
    # the hand point (a wrist that came at the hand): measured unsigned, the distance read
    # the depth as a clearance, forbade pulling out and let the hand go deeper; the nearest
    # way out, through the hand point, is one the hand point's own clearance forbids. The
    # hand goes the way its hand point keeps clear, out of the shape.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    for _ in range(30):
        controller.couple([0.0, 0.0, 0.3])
    body = controller.ik.body
    controller.ik.forward(controller.q)
    hand = body.hand_position()
    surface, normal, _ = body.hand_shape_nearest(hand)
    wrist = calibration.to_task(surface + 0.01 * normal)  # 1 cm in from the shape's surface
    assert _clearances(controller, calibration, wrist)[0][2] == pytest.approx(-0.01, abs=1e-3)
    gaps = []
    for _ in range(100):  # commanded away from the wrist
        controller.couple(0.3 * _unit(controller.target - wrist), wrist=wrist)
        gaps.append(_clearances(controller, calibration, wrist)[0])
    gaps = np.array(gaps)
    assert np.all(np.diff(gaps[:, 0]) >= -1e-9)  # the hand point never nearer the wrist
    assert gaps[-1, 2] > CONFIG.hand_shape_clearance_m  # the shape out, and clear


def test_a_wrist_out_of_the_shapes_range_does_not_hold_the_arm(ik, workspace):
    # 1 m is how far the shape's nearest point is looked for: crossing it must not count as
    # a point appearing nearer than its floor.
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    for _ in range(30):
        controller.couple([0.0, 0.0, 0.3])
    controller.ik.forward(controller.q)
    hand = calibration.to_task(controller.ik.body.hand_position())
    for direction in ([0.0, 1.0, 0.0], [0.0, -1.0, 0.0]):
        wrist = hand + 1.0 * np.array(direction)
        start = controller.target.copy()
        for _ in range(40):
            controller.couple(0.3 * np.array(direction), wrist=wrist)
        assert np.linalg.norm(controller.target - start) > 0.05


def test_a_blocked_hand_backs_off_retries_once_then_gives_the_reach_up(ik, workspace):
    calibration = RootToTask(facing_leader(), [0.17, 0.3, 0.89])
    controller = ArmController(CONFIG, calibration, workspace, ik)
    up = [0.0, 0.0, 0.3]
    blocked_ticks = round(CONFIG.blocked_s * CONFIG.control_hz)

    def arm():
        return calibration.to_task(ik.forward(controller.q))

    def tick(blocked=False):
        # Blocked: the measured hand 5 cm below where the joint targets put it.
        controller.couple(up, hand=arm() - [0.0, 0.0, 0.05 if blocked else 0.0])

    def block():
        start = arm()
        for _ in range(blocked_ticks):
            tick(blocked=True)
        return start

    for _ in range(40):  # up from rest, into the middle of the workspace
        tick()
    for _ in range(blocked_ticks - 1):  # a lag shorter than blocked_s is no block
        tick(blocked=True)
    tick()
    assert controller.back_offs == 0
    for _ in range(CONFIG.back_off_retries):
        start = block()
        assert controller.back_offs == 1
        goal = controller._back_off.copy()
        back = controller.shoulder - start
        assert goal[2] < start[2] - 0.05 and (goal - start)[:2] @ back[:2] > 0.0
        for _ in range(60):  # backing off whatever the command; the DS state is the arm's
            tick()
            if controller._back_off is None:
                break
            np.testing.assert_allclose(controller.target, arm(), atol=1e-9)
        # Within 1 cm of its point, or as far as the arm got toward it in back_off_s.
        assert controller._back_off is None and arm()[2] < start[2] - 0.03
        assert (arm() - start) @ (goal - start) > 0.5 * np.linalg.norm(goal - start) ** 2
        start = arm()
        for _ in range(10):  # the reach goes on
            tick()
        assert arm()[2] > start[2] + 0.01
    block()  # blocked once more: the reach is given up, the hand goes back to rest
    assert controller.back_offs == CONFIG.back_off_retries + 1
    distances = []
    for _ in range(30):
        tick()
        distances.append(np.linalg.norm(arm() - controller.rest_position))
    assert np.all(np.diff(distances) <= 1e-12) and distances[-1] < distances[0] - 0.02
    for _ in range(40):  # and stays there while the coupling goes on asking
        tick()
    assert controller.at_rest and controller.back_offs == CONFIG.back_off_retries + 1
    controller.go_to_rest()  # disengaged at rest: a new reach starts afresh
    assert controller.back_offs == 0
    tick()
    assert arm()[2] > controller.rest_position[2]


def test_outcome_rules_without_physics():
    config = OutcomeConfig()
    monitor = TrialMonitor("place", np.zeros(3), config)
    monitor.tick(0.0, [0.0, 0.0, 0.04], 0.3, False)
    assert monitor.outcome() == "stayed"
    monitor.tick(0.1, [0.0, 0.0, 0.06], 0.3, False)
    assert monitor.outcome() == "reached"
    # A hand that begins away from rest (bringing back what it took in the trial before) and
    # goes back there stays; going out again after it is a reach, from its closest approach.
    returning = TrialMonitor("place", np.zeros(3), config)
    for t, z in enumerate([0.25, 0.12, 0.01]):
        returning.tick(0.1 * t, [0.0, 0.0, z], 0.3, False)
    assert returning.outcome() == "stayed" and returning.max_from_rest_m == 0.25
    returning.tick(0.4, [0.0, 0.0, 0.07], 0.3, False)
    assert returning.outcome() == "reached" and returning.max_reach_m == pytest.approx(0.07)
    # One that never gets back into the ball counts from its closest approach.
    short = TrialMonitor("place", np.zeros(3), config)
    for t, z in enumerate([0.25, 0.08, 0.12]):
        short.tick(0.1 * t, [0.0, 0.0, z], 0.3, False)
    assert short.outcome() == "stayed" and short.max_reach_m == pytest.approx(0.04)
    short.tick(0.3, [0.0, 0.0, 0.2], 0.3, False)
    assert short.outcome() == "reached"
    handover = TrialMonitor("handover", np.zeros(3), config)
    assert handover.outcome() == "timeout"
    handover.transferred(1.0)
    handover.held_at_end = True
    assert handover.outcome() == "success"
    handover.tick(1.5, [0.1, 0, 0], 0.0, True)
    assert handover.outcome() == "contact"
    dropped = TrialMonitor("handover", np.zeros(3), config)
    dropped.transferred(1.0)
    dropped.object_state(1.0, 1.0, "robot")
    dropped.object_state(1.1, 1.0, None)
    dropped.object_state(1.5, 0.9, None)
    assert dropped.outcome() == "drop" and math.isclose(dropped.drop_t, 1.5)
    # An object the person set down that falls is not the robot's drop.
    set_down = TrialMonitor("handover", np.zeros(3), config)
    set_down.object_state(1.0, 1.0, "person")
    set_down.object_state(1.1, 1.0, None)
    set_down.object_state(1.5, 0.8, None)
    assert set_down.outcome() == "timeout"


# Scripted scenes: the robot's hand driven by IK to chosen points, the physics judging. -----
def _scene(ik, workspace):
    calibration = RootToTask(facing_leader(), [0.17, 0.30, 0.89])
    grip = np.array([0.0, 0.126, 0.0])
    wrist = np.array([0.01, -0.04, 1.0])
    scene = HandoverScene(CONFIG, SceneConfig(), OutcomeConfig(), calibration, grip,
                          [0.04, -0.14, 0.88], 0.75, wrist)
    controller = ArmController(CONFIG, calibration, workspace, ik)
    return scene, controller, wrist + grip


def _drive(scene, controller, point, ticks, speed=0.3, close=False, monitor=None, t0=0.0):
    """Move the hand toward ``point`` for ``ticks`` control ticks (2.4 physics steps each)."""
    t = t0
    for _ in range(ticks):
        scene.robot.command_arm(controller.move_toward(point, speed))
        for _ in range(round(CONFIG.physics_hz / CONFIG.control_hz)):
            scene.step()
        t += 1.0 / CONFIG.control_hz
        if close and scene.close_hand() and monitor is not None:
            monitor.grasped(t)
        if monitor is not None:
            monitor.tick(t, scene.robot.hand_position(), scene.hands_distance_m(),
                         scene.robot_touches_person())
            monitor.object_state(t, scene.object_position()[2], scene.holder())
    return t


def test_scripted_transfer_is_a_success(ik, workspace):
    scene, controller, meet = _scene(ik, workspace)
    with scene:
        monitor = TrialMonitor("handover", controller.rest_position, OutcomeConfig())
        t = _drive(scene, controller, meet, 200, close=True, monitor=monitor)
        assert scene.robot_grip is not None and not math.isnan(monitor.grasp_t)
        scene.let_go()
        monitor.transferred(t)
        t = _drive(scene, controller, meet + [0.0, 0.12, 0.0], 100, monitor=monitor, t0=t)
        monitor.held_at_end = scene.holds_object()
        assert monitor.outcome() == "success"


def test_scripted_push_into_the_persons_hand_is_a_contact(ik, workspace):
    scene, controller, meet = _scene(ik, workspace)
    with scene:
        monitor = TrialMonitor("handover", controller.rest_position, OutcomeConfig())
        _drive(scene, controller, meet + [0.0, -0.10, 0.0], 250, monitor=monitor)
        assert monitor.outcome() == "contact" and monitor.closest_m < 0.005


def test_scripted_release_without_a_grasp_is_a_drop(ik, workspace):
    scene, controller, meet = _scene(ik, workspace)
    with scene:
        monitor = TrialMonitor("handover", controller.rest_position, OutcomeConfig())
        t = _drive(scene, controller, meet, 150, close=True, monitor=monitor)
        scene.let_go()
        monitor.transferred(t)
        scene.open_hand()
        t = _drive(scene, controller, controller.rest_position, 100, monitor=monitor, t0=t)
        assert monitor.outcome() == "drop"
        assert scene.object_position()[2] < 0.95


def test_an_object_let_go_beside_the_table_comes_to_rest_on_the_floor(ik, workspace):
    """With no floor an object let go beyond the table's edge fell for ever (z = -43 m after
    4 s, -2.97 m for one that fell on the table and rolled off it). It now lands on the floor
    at the recordings' z = 0, lying there at rest, on no support (the table or the tower)."""
    from sim.robot._bullet import pybullet

    scene, _, _ = _scene(ik, workspace)
    config = SceneConfig()
    with scene:
        assert scene.floor_z == config.floor_z_m == 0.0
        for start in ([0.8, -0.3, 1.0], [0.0, -0.2, 1.0]):  # beside the table; onto it
            scene.let_go()
            scene.grab(start)
            scene.let_go()
            heights = []
            for _ in range(4 * round(CONFIG.physics_hz)):
                scene.step()
                heights.append(scene.object_position()[2])
            assert min(heights) > config.object_radius_m - 0.01, start
            assert heights[-1] == pytest.approx(config.object_radius_m, abs=0.002), start
            assert scene.object_on_floor() and not scene.object_on_support(), start
            velocity = np.array(pybullet.getBaseVelocity(scene.object,
                                                         physicsClientId=scene.client)[0])
            # Not falling; at rest, or rolling on its side (only Bullet's damping slows it).
            assert abs(velocity[2]) < 0.01 and np.linalg.norm(velocity) < 0.5, start


def test_the_floor_is_under_the_table_and_the_robot_and_does_not_touch_the_robot(ik,
                                                                                  workspace):
    """The floor stands at z = 0, below the table's underside and the robot's feet, and the
    robot does not collide with it (its base is fixed where the calibration puts it). A
    recording whose z = 0 is not the floor (measured from the table top, say) would put the
    table and the robot below it: the floor goes down under them."""
    from sim.robot._bullet import pybullet

    scene, controller, meet = _scene(ik, workspace)
    with scene:
        c = scene.client
        assert scene.floor_z == 0.0
        assert pybullet.getAABB(scene.table, physicsClientId=c)[0][2] > 0.6
        monitor = TrialMonitor("handover", controller.rest_position, OutcomeConfig())
        _drive(scene, controller, meet, 150, close=True, monitor=monitor)
        nearest = pybullet.getClosestPoints(scene.robot.robot, scene.floor, 1.0,
                                            physicsClientId=c)
        assert min(p[8] for p in nearest) > 0.15
        assert not pybullet.getContactPoints(scene.robot.robot, scene.floor,
                                             physicsClientId=c)
        assert math.isnan(monitor.contact_t)
    low = RootToTask(facing_leader(), [0.17, 0.30, 0.10])
    grip, wrist = np.array([0.0, 0.126, 0.0]), np.array([0.01, -0.04, 0.25])
    with HandoverScene(CONFIG, SceneConfig(), OutcomeConfig(), low, grip, [0.04, -0.14, 0.12],
                       0.03, wrist) as sunk:
        c = sunk.client
        lowest = min(pybullet.getAABB(body, link, physicsClientId=c)[0][2]
                     for body, links in ((sunk.table, [-1]),
                                         (sunk.robot.robot, range(-1, sunk.robot.n_joints)))
                     for link in links)
        assert lowest < 0.0 and sunk.floor_z == pytest.approx(lowest)
        for _ in range(240):
            sunk.step()
        assert not pybullet.getContactPoints(sunk.robot.robot, sunk.floor, physicsClientId=c)
        np.testing.assert_allclose(sunk.robot.arm_positions(), CONFIG.rest_pose_rad, atol=0.05)


def test_a_rendered_frame_is_not_blank(ik, workspace):
    scene, _, _ = _scene(ik, workspace)
    with scene:
        image = scene.render(160, 120)
    assert image.shape == (120, 160, 3) and image.std() > 10


def test_an_unknown_model_is_refused():
    from dynamics.errors import MotorResonanceError

    with pytest.raises(MotorResonanceError, match="unknown iCub model 'iCubNowhere'"):
        ICubKinematics(replace(CONFIG, model="iCubNowhere"))


@pytest.mark.parametrize("turn_deg, refused", [(0, False), (30, False), (90, True),
                                               (-90, True), (180, True)])
def test_a_model_in_another_frame_is_refused_by_the_default_placement(small_model, dataset,
                                                                      turn_deg, refused):
    """The default placement stands the robot on +y of the handover point facing -y, the trial
    layout's frame (the follower's hand at the exchange on +y of the leader's). A model
    trained in a lab's frame turned about z was placed so without a word: the robot stood
    beside the person or where they were (in a reviewer's replays, 6 of 12 handovers
    contacts, 16 trials touched, at 180 degrees). The recordings that train such a model are
    warned of."""
    from scipy.spatial.transform import Rotation

    from sim.data.recordings import Dataset, Trial, frame_warning
    from sim.robot.frames import check_default_frame

    turn = Rotation.from_euler("z", turn_deg, degrees=True).as_matrix()
    handover = turn @ small_model.handover_point
    follower = turn @ small_model.cds.slave.attractor
    trials = [Trial(tr.trial_id, tr.label, tr.subject, tr.t, tr.leader @ turn.T,
                    None if tr.follower is None else tr.follower @ turn.T)
              for tr in dataset.trials[:12]]
    warning = frame_warning(Dataset(trials, dataset.metadata, dataset.root))
    if refused:
        with pytest.raises(DataError, match=r"its follower's hand at the exchange is \d+ "
                                            r"degrees from \+y of the leader's; give --frame"):
            check_default_frame(handover, follower)
        assert "the follower's at the exchange is" in warning
    else:
        check_default_frame(handover, follower)
        assert warning is None
