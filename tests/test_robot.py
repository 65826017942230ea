"""sim.robot: the iCub bodies, IK over a grid of reachable targets, workspace, frames, the
controller's limits and the outcome rules on scripted scenes (PyBullet DIRECT)."""

import json
import math
import re
from dataclasses import replace

import numpy as np
import pytest

from dynamics.errors import DataError
from sim.bench.ik import TRACK_TICKS, target_grid
from sim.robot.config import OutcomeConfig, RobotConfig, SceneConfig
from sim.robot.controller import ArmController
from sim.robot.frames import (
    RootToTask,
    default_calibration,
    facing_leader,
    read_calibration,
    write_calibration,
)
from sim.robot.icub import ICubKinematics, ICubSim
from sim.robot.ik import DampedLeastSquaresIK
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


def test_hand_jacobian_matches_finite_differences(ik):
    body = ik.body
    q = np.array([-0.5, 0.5, 0.2, 1.0, 0.1, -0.2, 0.1])
    body.set_arm(q)
    J = body.hand_jacobian()
    numeric = np.empty((3, 7))
    for i in range(7):
        dq = np.zeros(7)
        dq[i] = 1e-4
        body.set_arm(q + dq)
        ahead = body.hand_position()
        body.set_arm(q - dq)
        numeric[:, i] = (ahead - body.hand_position()) / 2e-4
    np.testing.assert_allclose(J, numeric, atol=5e-4)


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
        CONFIG.person_clearance_m)
    assert not np.any(controller.clear_of([controller.target], wrist + [0, -0.5, 0]))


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
    # Once the arm has caught up, the state is still about where it was, the hand clear of
    # the wrist.
    for _ in range(30):
        controller.couple([0.0, 0.0, 0.0], wrist=wrist)
    assert np.linalg.norm(controller.target - state) < 0.01
    reached = calibration.to_task(ik.forward(controller.q))
    assert np.linalg.norm(reached - wrist) == pytest.approx(CONFIG.person_clearance_m, abs=0.005)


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


def test_a_rendered_frame_is_not_blank(ik, workspace):
    scene, _, _ = _scene(ik, workspace)
    with scene:
        image = scene.render(160, 120)
    assert image.shape == (120, 160, 3) and image.std() > 10


def test_an_unknown_model_is_refused():
    from dynamics.errors import MotorResonanceError

    with pytest.raises(MotorResonanceError, match="unknown iCub model 'iCubNowhere'"):
        ICubKinematics(replace(CONFIG, model="iCubNowhere"))
