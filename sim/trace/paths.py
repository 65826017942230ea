"""Every Rerun entity path the tracer writes, in one place (docs/simulation.md lists them).

3-D, in the task frame (``world``, z up, m): the iCub's links and meshes, the person's raw and
filtered wrist and hand, the object, the table, tower and floor, the robot's hand point, its
target and the coupling's desired position ``x_F^d``. Time series: the evidence ``S`` with
both thresholds and the partner's shift of the current sample's evidence, the sample's own
evidence (the increment and the two leader DSs' log-likelihoods), the unbounded total ``L``,
the filter's speed and innovation, the decision, the forced decision, the gate phase, the
engagement and the reach phase, ``Psi``, the follower command, the arm's joint angles. Events
(decisions, gate changes, the filter's rejected samples, re-initialisations, duplicates and
restarts, movements counted into the partner's statistics, grasp, transfer, contact, faults)
go to one text log.
"""

WORLD = "world"
ROBOT = "world/robot"
PERSON_RAW = "world/person/wrist_raw"
PERSON_FILTERED = "world/person/wrist_filtered"
PERSON_HAND = "world/person/hand"
OBJECT = "world/object"
TABLE = "world/table"
TOWER = "world/tower"
FLOOR = "world/floor"
HAND_POINT = "world/follower/hand"
HAND_TARGET = "world/follower/target"
DESIRED = "world/follower/desired"

EVIDENCE = "plots/evidence/S"
UPPER = "plots/evidence/upper"
LOWER = "plots/evidence/lower"
PARTNER_SHIFT = "plots/evidence/partner_shift"
SAMPLE_EVIDENCE = "plots/sample_evidence"
INCREMENT = f"{SAMPLE_EVIDENCE}/increment"
LOG_LIK_HANDOVER = f"{SAMPLE_EVIDENCE}/log_lik_handover"
LOG_LIK_PLACE = f"{SAMPLE_EVIDENCE}/log_lik_place"
EVIDENCE_TOTAL = "plots/evidence_total/L"
FILTER_SPEED = "plots/filter/speed"
MAHALANOBIS2 = "plots/filter/mahalanobis2"
DECISION = "plots/decision"
FORCED = "plots/forced"
GATE = "plots/gate"
ENGAGED = "plots/engaged"
REACH_PHASE = "plots/reach_phase"
PSI = "plots/psi"
COMMAND = "plots/command"
JOINTS = "plots/joints"
EVENTS = "events"

#: Psi's two series under ``PSI``, by the model's coupling (:mod:`dynamics.couplings`): the
#: meeting coupling's progress of the leader's reach (0 at its start, 1 at the handover point)
#: and its speed (m/s); the paper's proximity (horizontal distance to the handover point, m)
#: and height above it (m).
PSI_NAMES = {"meeting": ("progress", "speed"), "paper": ("proximity", "height")}

#: Timelines: the session's clock, and the current trial's own clock (s).
SESSION_TIME = "session_time"
TRIAL_TIME = "trial_time"


def robot_link(name: str) -> str:
    """The entity of one robot link (its URDF frame)."""
    return f"{ROBOT}/{name}"


def robot_visual(link: str, index: int) -> str:
    """The entity of a link's ``index``-th visual mesh (in the link's frame)."""
    return f"{robot_link(link)}/visual_{index}"


def psi_series(name: str) -> str:
    """The time series of one of Psi's inputs (a name of :data:`PSI_NAMES`)."""
    return f"{PSI}/{name}"


def joint_series(name: str) -> str:
    """The time series of one arm joint (rad)."""
    return f"{JOINTS}/{name}"
