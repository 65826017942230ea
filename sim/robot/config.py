"""Named numbers of the simulated robot and its scene, with units, in frozen configs.

Every threshold the robot, the scene or the outcome rules use lives here, passed in rather than
read from globals (HandoverSim names every threshold in its config; its mutable global node is
the counter-example).
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["RobotConfig", "SceneConfig", "OutcomeConfig"]

#: The right arm's joints, shoulder to wrist, in the iCub's naming.
RIGHT_ARM_JOINTS = ("r_shoulder_pitch", "r_shoulder_roll", "r_shoulder_yaw", "r_elbow",
                    "r_wrist_prosup", "r_wrist_pitch", "r_wrist_yaw")
TORSO_JOINTS = ("torso_pitch", "torso_roll", "torso_yaw")


@dataclass(frozen=True)
class RobotConfig:
    """The simulated iCub and its arm controller.

    Attributes
    ----------
    model : str
        The ``icub-models`` robot: ``iCubGazeboV2_5``, whose STL meshes both PyBullet's
        TinyRenderer and Rerun's URDF loader show (the paper's robot, ``iCubLisboa01``, ships
        COLLADA meshes that Rerun does not load and TinyRenderer draws black; its right arm has
        the same joints and limits within 0.1 rad).
    physics_hz, control_hz : float
        Physics steps and control ticks per second (240 and 100).
    hand_link : str
        The link the hand point belongs to.
    hand_frame : str
        The URDF frame of the controlled hand point, fixed to ``hand_link``: the palm
        (``r_hand_dh_frame``, the end of the arm's DH chain).
    finger_axis : tuple of float
        Unit direction from the palm toward the fingertips in ``hand_link``'s frame.
    finger_reach_m : float
        How far the fingertips reach beyond the hand point (m; the collision mesh's extent).
    ik_iterations_per_tick : int
        At most this many IK iterations a control tick (about 0.2 ms each): a target that
        jumps is reached over a few ticks (the joint speed limit would spread the motion
        anyway), and no tick overruns its 10 ms.
    max_joint_speed_rad_s : float
        Largest change of any arm joint target per second (rad/s): the IK's solution moves
        the joints at most this fast, so that a distant IK solution never makes the arm jump.
    rest_pose_rad : tuple of float
        Right-arm joint angles at rest (rad), ``RIGHT_ARM_JOINTS`` order: upper arm down,
        forearm forward and down, the hand in front of the hip, the wrist turned out and bent
        back. The IK's null-space term keeps the wrist near this while the arm reaches, so that
        the fingers, which reach 12 cm beyond the palm, end across the object (up and out),
        not pointing at the person's hand as an unbent wrist's would.
    approach_back_m, approach_band_m : float
        The pre-grasp: while the hand is ``approach_band_m`` or more below its target, the
        arm's goal is ``approach_back_m`` back toward the robot from it (m), fading to none
        when the hand is level with it (:meth:`sim.robot.controller.ArmController.approach_offset`).
    blocked_m, blocked_s, back_off_m, back_off_s, back_off_retries : float, ..., int
        A measured hand ``blocked_m`` (m) or more from where its joint targets put it for
        ``blocked_s`` (s) is blocked (held under the raised object, say; reaching freely
        it lags 1.5 cm at the 95th percentile, 2.2 cm at most): the arm's goal then becomes
        a point ``back_off_m`` (m) from the hand the way it is held back (down, under the
        object) and as far back toward the robot, until the
        hand is within 1 cm of it or ``back_off_s`` (s) has passed, and the reach goes on
        from there, the DS's state starting again from where the arm got; blocked again
        after ``back_off_retries`` retries, the reach is given up and the hand goes back to
        rest (:meth:`sim.robot.controller.ArmController.couple`).
    person_clearance_m : float
        While coupled, the arm's goal keeps the hand (its hand point and fingertips) this far
        (m) from the person's perceived wrist (the filtered leader): outside the person's
        hand.
    hand_shape_clearance_m : float
        While coupled, no point of the hand's collision shape comes nearer the person's
        perceived wrist than this (m): the scene's person's hand reaches 8 cm from the wrist
        marker (``SceneConfig.hand_forward_m`` plus ``hand_radius_m``), and this is 1 cm
        more. (The hand point and the fingertips keep ``person_clearance_m``.)
    carry_back_m : float
        How far (m) the hand brings a taken object back toward the robot: from where it took
        it, horizontally toward the shoulder, away from the person.
    handover_height_m : float
        Height (m) of the robot's handover point above its root frame's origin, where the
        default calibration puts the learned handover height: chest height, where the hand's
        forward reach (0.37 m) is within 1 cm of its longest (0.375 m, at the shoulder).
    max_hand_speed_m_s : float
        Bound on the hand target's speed (m/s), below the pipeline's command bound: a hand
        target never moves faster than this, whatever it is asked.
    rest_speed_m_s : float
        Speed (m/s) of the hand target going back to rest (on disengagement) or bringing a
        taken object to the carry point.
    joint_force_nm : float
        Largest torque (N m) of the arm's position controllers.
    position_gain : float
        PyBullet's position gain of the arm's joint controllers (dimensionless).
    workspace_samples : int
        Random arm configurations sampled to map the reachable workspace.
    workspace_tolerance_m : float
        A hand target further than this (m) from every sampled reachable hand point is moved
        onto the nearest one (a coarse bound: the samples are about 2 cm apart).
    reach_tolerance_m : float
        A hand target the IK misses by more than this (m) is moved to where the arm gets.
    handover_height_band_m : float
        Half-height (m) of the slab of reachable points searched for the robot's handover point.
    """

    model: str = "iCubGazeboV2_5"
    physics_hz: float = 240.0
    control_hz: float = 100.0
    hand_link: str = "r_hand"
    hand_frame: str = "r_hand_dh_frame"
    finger_axis: tuple = (-1.0, 0.0, 0.0)
    finger_reach_m: float = 0.12
    max_joint_speed_rad_s: float = 3.0
    ik_iterations_per_tick: int = 8
    rest_pose_rad: tuple = (0.0, 0.3, 0.0, 0.6, 1.0, -1.3, 0.0)
    approach_back_m: float = 0.05
    approach_band_m: float = 0.06
    blocked_m: float = 0.025
    blocked_s: float = 0.2
    back_off_m: float = 0.05
    back_off_s: float = 0.5
    back_off_retries: int = 1
    person_clearance_m: float = 0.11
    hand_shape_clearance_m: float = 0.09
    carry_back_m: float = 0.15
    handover_height_m: float = 0.10
    max_hand_speed_m_s: float = 0.8
    rest_speed_m_s: float = 0.25
    joint_force_nm: float = 20.0
    position_gain: float = 0.3
    workspace_samples: int = 20000
    workspace_tolerance_m: float = 0.04
    reach_tolerance_m: float = 0.005
    handover_height_band_m: float = 0.02


@dataclass(frozen=True)
class SceneConfig:
    """The table, the tower, the person's hand and the object (m, kg, s).

    Attributes
    ----------
    hand_radius_m : float
        The person's hand, a sphere around a point ``hand_forward_m`` from the wrist marker
        toward the robot (the palm is beyond the wrist).
    hand_forward_m : float
    object_radius_m, object_height_m, object_mass_kg : float
        The object, an upright cylinder.
    palm_clearance_m : float
        The person holds the object so that its surface is this far short of where the
        follower's hand meets it (the wrist plus the learned grip offset).
    table_clearance_m : float
        The table top is this far below the lowest point of the person's hand sphere.
    tower_half_extent_m : float
        Half the side of the tower's square top, under where a placed object ends.
    tower_drop_m : float
        The tower's top is this far below the base of an object held where the person's
        placements end: the person lets it drop the last centimetre rather than press it into
        the tower (held by the wrist, it is pushed through what it presses into).
    settle_s : float
        After a recording ends, the person holds still where it ended for this long (sampled
        at the recording's rate), so that the robot can finish taking the object.
    rest_gap_s : float
        Between trials played back to back: the person's hand moves from one trial's end to
        the next one's start over this time (minimum jerk), at rest before and after.
    floor_z_m : float
        Height of the floor in the task frame (m): the recordings' z = 0 is the floor (the
        shipped datasets' frames, Motive's ground plane). An object let go of falls onto it
        (or the table) and stays there. The floor is lowered under the table and the robot
        should they reach below it (a recording whose z = 0 is not the floor).
    """

    hand_radius_m: float = 0.04
    hand_forward_m: float = 0.04
    object_radius_m: float = 0.025
    object_height_m: float = 0.10
    object_mass_kg: float = 0.15
    palm_clearance_m: float = 0.02
    table_clearance_m: float = 0.01
    tower_half_extent_m: float = 0.04
    tower_drop_m: float = 0.01
    settle_s: float = 3.0
    rest_gap_s: float = 2.0
    floor_z_m: float = 0.0


@dataclass(frozen=True)
class OutcomeConfig:
    """The rules that judge a trial from the physics (HandoverSim's taxonomy; m, s).

    Attributes
    ----------
    grasp_distance_m : float
        The robot's hand closes, and grasps the object (a fixed constraint at their relative
        pose), once its collision shape is within this distance of the object's ...
    grasp_palm_m : float
        ... and its hand point (the palm) within this distance of the object's surface: a
        fingertip brushing the object's base is not a grasp.
    release_after_s : float
        The person lets go once the robot has held the object this long (HandoverSim: 0.1 s).
    held_distance_m : float
        At the end, the object counts as held if it is attached to the hand and its surface is
        within this of the hand point (the grasp's ``grasp_palm_m`` and 1 cm of slip).
    drop_m : float
        An object no one holds that falls this far below where it was let go is dropped.
    place_rest_s, place_height_m : float
        The person puts a carried object down once the hand has rested ``place_rest_s`` with
        the object's base within ``place_height_m`` above the tower's top ...
    place_margin_m, place_overlap_m : float
        ... its axis at least ``place_margin_m`` inside the edges of the tower's top (nearer,
        let drop, it tips off), and no deeper than ``place_overlap_m`` in the tower's shape
        (carried into its side, it is still held: let go there it would be thrown out).
    pick_up_after_s, pick_up_m : float
        The person takes back an object they set down on the tower once their hand has
        stayed within ``pick_up_m`` of where it held it (the object settles a few centimetres
        onto the tower) for ``pick_up_after_s`` more; and sets it down again only once the hand
        has moved ``pick_up_m`` from there.
    rest_speed_m_s : float
        The person's hand counts as resting below this speed.
    give_back_after_s : float or None
        A session goes on after a handover: once the movement is over (the gate idle) and
        the person's hand has rested this long, the robot gives the object back (a live
        session, whose next motion needs it; None: never, as in a replay, whose next trial
        takes it back itself).
    stayed_radius_m : float
        In a placement the robot *stayed* if its hand point never left a ball of this radius
        around its rest position.
    retract_s : float
        After a transfer, the time the robot has to bring the object back toward its body.
    """

    grasp_distance_m: float = 0.02
    grasp_palm_m: float = 0.05
    release_after_s: float = 0.1
    held_distance_m: float = 0.06
    drop_m: float = 0.05
    place_rest_s: float = 0.3
    place_height_m: float = 0.05
    place_margin_m: float = 0.0125
    place_overlap_m: float = 0.002
    pick_up_after_s: float = 0.5
    pick_up_m: float = 0.06
    rest_speed_m_s: float = 0.05
    give_back_after_s: float | None = None
    stayed_radius_m: float = 0.05
    retract_s: float = 2.0
