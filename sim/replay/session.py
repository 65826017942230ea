"""Replay recorded trials through the pipeline and the simulated iCub (``resonance replay``).

One trial, or several played back to back as one continuous stream, the paper's HRI
experiment (its Fig. 6: the person places the object in front of the robot, picks it up and
hands it over; the robot must stay still for the first and take the object in the last). The
stream (:func:`build_stream`):

- each trial's raw leader samples, on the session's clock (the trial's own clock shifted);
- after each trial, ``SceneConfig.settle_s`` of the person holding still where the recording
  ended (the last measured sample repeated at the recording's rate), so that the robot can
  finish taking the object and bring it back;
- between trials, ``SceneConfig.rest_gap_s``: a quarter at rest, half a minimum-jerk move to
  where the next trial starts, a quarter at rest (the object goes back into the person's hand
  at the start of each trial if no one holds it: the person picks it up from the tower, or the
  robot gives it back).

The pipeline sees the raw samples; the person's hand in the scene follows the RTS-smoothed
track (the recording's best estimate of where the hand really was). The replay is deterministic
and runs as fast as possible unless ``realtime``.

Per trial it reports the decision and its time, the outcome (:mod:`sim.robot.outcome`), the
hands' closest distance and when, the time from the leader's onset to the transfer, the robot
hand's path length, and how human-like the robot's reach was with IK and joint control in the
loop (handovers with a recorded follower): its arrival time against the recorded follower's,
the timing of its peak speed, and the RMSE between its path and the recorded follower's
*mapped into the robot's workspace*. The mapping is the meeting line's, whichever coupling the
model holds: the recorded follower's fraction of the way along its meeting line and its rise
above it (``lambda, mu``, :func:`dynamics.meeting.meeting_fractions`) are carried onto the
robot's meeting line, from the robot's rest hand to the leader's hand plus the model's grip
offset
(:func:`dynamics.meeting.meeting_path`); the path is scaled by the ratio of the two lines'
lengths, reported as ``path_scale``.
"""

from __future__ import annotations

import dataclasses
import math
import time
from dataclasses import dataclass

import numpy as np

from dynamics.errors import DataError
from dynamics.meeting import meeting_fractions, meeting_path
from intent.bundle import HandoverModel
from intent.kalman import rts_smooth
from intent.partner import PartnerState, session_key
from intent.pipeline import COMMAND_FRESH_S, pipeline_initial_state, pipeline_step
from sim.data.sessions import rest_between
from sim.data.stats import segment_wrist
from sim.replay.evaluation import arrival_time, recorded_reach, robot_decision
from sim.robot.config import OutcomeConfig, RobotConfig, SceneConfig
from sim.robot.embodiment import ArmKit, EmbodiedFollower, prepare_robot
from sim.robot.frames import RootToTask

__all__ = ["Stream", "build_stream", "placement_wrist", "IdealFollower", "replay_trials",
           "replay_partner_session", "summarise_replays"]


@dataclass(frozen=True, eq=False)
class Stream:
    """The session's wrist stream: times ``t (n,)`` (s), raw samples ``raw (n, 3)`` (m, NaN
    where missing), the scene's hand ``wrist (n, 3)`` (m) and, per trial, ``(trial, first, last,
    offset)``: its sample index range ``[first, last)`` (with its settling time) and the shift
    from the trial's clock to the session's (s)."""

    t: np.ndarray
    raw: np.ndarray
    wrist: np.ndarray
    segments: tuple


def _filled(positions: np.ndarray) -> np.ndarray:
    """Rows before the first finite one take its value; later NaN rows the previous value."""
    out = positions.copy()
    finite = np.flatnonzero(np.all(np.isfinite(out), axis=1))
    out[:finite[0]] = out[finite[0]]
    for i in range(finite[0] + 1, out.shape[0]):
        if not np.all(np.isfinite(out[i])):
            out[i] = out[i - 1]
    return out


def build_stream(model: HandoverModel, trials, scene: SceneConfig) -> Stream:
    """The continuous stream of ``trials`` (see the module docstring); a trial without a
    single leader sample raises :class:`~dynamics.errors.DataError`."""
    times, raws, wrists, segments = [], [], [], []
    clock = 0.0
    for k, trial in enumerate(trials):
        if not np.any(np.all(np.isfinite(trial.leader), axis=1)):
            # Nowhere to put the person's hand: a trial read from a file never gets here.
            raise DataError("no leader sample: every leader position is missing", trial.where,
                            field="leader")
        dt = float(np.median(np.diff(trial.t))) if trial.n_steps > 1 else 1.0 / 120.0
        smooth = _filled(rts_smooth(model.kalman, trial.t, trial.leader)[0])
        if k:
            # The rest between trials: still, a minimum-jerk move, still.
            quarter = max(int(round(0.25 * scene.rest_gap_s / dt)), 1)
            path = rest_between(wrists[-1][-1], smooth[0], quarter, 2 * quarter, quarter)
            n_gap = path.shape[0]
            times.append(clock + dt * np.arange(1, n_gap + 1))
            raws.append(path)
            wrists.append(path)
            clock = times[-1][-1]
        offset = clock + (dt if k else 0.0) - float(trial.t[0])
        first = sum(len(x) for x in times)
        n_settle = int(round(scene.settle_s / dt))
        measured = np.flatnonzero(np.all(np.isfinite(trial.leader), axis=1))
        still_raw = trial.leader[measured[-1]] if measured.size else smooth[-1]
        times.append(np.concatenate([trial.t + offset,
                                     trial.t[-1] + offset + dt * np.arange(1, n_settle + 1)]))
        raws.append(np.vstack([trial.leader, np.tile(still_raw, (n_settle, 1))]))
        wrists.append(np.vstack([smooth, np.tile(smooth[-1], (n_settle, 1))]))
        clock = times[-1][-1]
        segments.append((trial, first, first + len(times[-1]), offset))
    return Stream(np.concatenate(times), np.vstack(raws), np.vstack(wrists), tuple(segments))


def placement_wrist(stream: Stream) -> np.ndarray | None:
    """Where the person of ``stream`` puts objects down, ``(3,)`` (m): where the wrist of its
    placements comes to rest (the median across them, at the lowest one's height, so that no
    placement ends with the object pressed into the tower); None without a placement. The
    scene's tower goes there, as in the recorded room: each partner's placements end at their
    own tower, which the model's learned place point (their training partners' mean) misses
    by up to 6 cm, and an object carried into the tower's side is pushed through it."""
    ends = np.array([stream.wrist[last - 1] for trial, _, last, _ in stream.segments
                     if trial.label == "place"])
    if not ends.size:
        return None
    return np.array([*np.median(ends[:, :2], axis=0), ends[:, 2].min()])


def _peak_time(t: np.ndarray, positions: np.ndarray) -> float:
    """Time (s) of the largest speed along a path ``(n, 3)`` (central differences)."""
    ok = np.all(np.isfinite(positions), axis=1)
    speed = np.linalg.norm(np.gradient(positions[ok], t[ok], axis=0), axis=1)
    return float(t[ok][int(np.argmax(speed))])


def _leader_onset(trial) -> float | None:
    """When the leader's motion began (s, the trial's clock), None when the recording cannot be
    segmented (fewer than two valid leader samples: the replay still runs and judges the
    outcome, but has no onset to time from)."""
    try:
        return segment_wrist(trial)[0].onset_t
    except DataError:
        return None


def _human_likeness(model: HandoverModel, trial, offset: float, monitor, rest,
                    onset: float | None) -> dict:
    """The reach's timing and path against the recorded follower's (module docstring), from
    the leader's ``onset`` (:func:`_leader_onset`); None values where the robot never took hold
    of the object, there is no follower or no onset, or the recorded follower shows no reach
    to compare with: fewer than two measured samples from the onset to its arrival (a follower
    recorded in part, whose track stops before the leader moves, "arrives" before the
    onset)."""
    empty = {"arrival_time_difference_s": None, "peak_speed_time_difference_s": None,
             "mapped_path_rmse_m": None, "path_scale": None}
    if (trial.follower is None or onset is None or math.isnan(monitor.grasp_t)
            or len(monitor.hand_t) < 3):
        return empty
    hand_t = np.asarray(monitor.hand_t) - offset
    hand = np.asarray(monitor.hand)
    reach = hand_t <= monitor.grasp_t - offset
    follower = trial.follower
    window = recorded_reach(trial.t, follower, onset)
    if window is None or np.count_nonzero(reach) < 2:
        return empty
    recorded_arrival = arrival_time(trial.t, follower)
    robot_arrival = arrival_time(hand_t[reach], hand[reach])
    leader = _filled(rts_smooth(model.kalman, trial.t, trial.leader)[0])
    start = follower[np.flatnonzero(np.all(np.isfinite(follower), axis=1))[0]]
    fractions = meeting_fractions(leader[window], follower[window], start, model.grip_offset)
    mapped = meeting_path(fractions, leader[window], rest, model.grip_offset)
    robot = np.column_stack([np.interp(trial.t[window], hand_t, hand[:, i]) for i in range(3)])
    ok = np.all(np.isfinite(mapped), axis=1)
    human_line = np.linalg.norm(leader[window] + model.grip_offset - start, axis=1)
    robot_line = np.linalg.norm(leader[window] + model.grip_offset - rest, axis=1)
    return {"arrival_time_difference_s": robot_arrival - recorded_arrival,
            "peak_speed_time_difference_s": (_peak_time(hand_t[reach], hand[reach])
                                             - _peak_time(trial.t, follower)),
            "mapped_path_rmse_m": float(np.sqrt(np.mean(np.sum(
                (robot[ok] - mapped[ok]) ** 2, axis=1)))),
            "path_scale": float(np.median(robot_line / np.maximum(human_line, 1e-9)))}


_ROBOT_FIELDS = ("outcome", "closest_hands_m", "closest_hands_time", "transfer_time",
                 "onset_to_transfer_s", "contact_time", "back_offs", "max_hand_from_rest_m",
                 "max_reach_m", "path_length_m", "arrival_time_difference_s",
                 "peak_speed_time_difference_s", "mapped_path_rmse_m", "path_scale")


def _segment_json(model, trial, records, times, offset, monitor, rest) -> dict:
    """One trial's replay record (the module docstring; robot fields None without one)."""
    decision, reached, _ = robot_decision(*(np.array([getattr(r, name) for r in records])
                                            for name in ("decision", "engaged", "gate_phase")))
    head = {"trial_id": trial.trial_id, "label": trial.label, "subject": trial.subject,
            "decision": decision,
            "decision_time": None if reached is None else float(times[reached] - offset),
            "partner_movements": int(records[0].partner_movements) if records else 0}
    if monitor is None:
        return {**head, **dict.fromkeys(_ROBOT_FIELDS)}
    onset = _leader_onset(trial)
    transfer = monitor.transfer_t - offset if not math.isnan(monitor.transfer_t) else None
    record = {**head, "outcome": monitor.outcome(),
              "closest_hands_m": monitor.closest_m if math.isfinite(monitor.closest_m) else None,
              "closest_hands_time": (monitor.closest_t - offset
                                     if not math.isnan(monitor.closest_t) else None),
              "transfer_time": transfer,
              "onset_to_transfer_s": None if transfer is None or onset is None
              else transfer - onset,
              "contact_time": (monitor.contact_t - offset
                               if not math.isnan(monitor.contact_t) else None),
              "back_offs": monitor.back_offs,
              "max_hand_from_rest_m": monitor.max_from_rest_m,
              "max_reach_m": monitor.max_reach_m, "path_length_m": monitor.path_length_m}
    record.update(_human_likeness(model, trial, offset, monitor, rest, onset))
    return record


class IdealFollower:
    """The pipeline alone, driving an ideal velocity-controlled hand (no robot, no physics):
    what ``resonance replay`` runs without ``--sim``. Same clock interface as
    :class:`sim.robot.embodiment.EmbodiedFollower`; its trials have no outcome."""

    def __init__(self, model: HandoverModel, start, tracer=None):
        observers = () if tracer is None else (tracer if isinstance(tracer, tuple)
                                               else (tracer,))
        self.model = model
        self._step_observers = [o.step for o in observers if hasattr(o, "step")]
        self.state = pipeline_initial_state()
        self.record = None
        self.hand = np.asarray(start, dtype=float)
        self.t = 0.0
        self.physics_steps = 0
        self._hold = False

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        """Nothing to release."""

    def begin_trial(self, label: str) -> None:
        return None

    def end_trial(self) -> None:
        return None

    def sample(self, t: float, wrist_sample):
        self.state, self.record = pipeline_step(self.model, self.state, t, wrist_sample,
                                                self.hand)
        for observe in self._step_observers:
            observe(self.record)
        return self.record

    def start_clock(self, t: float) -> None:
        self.t = float(t)

    def advance(self, t: float, wrist, hold: bool = False) -> None:
        """Move the hand by the last command up to ``t`` (s), for at most
        :data:`~intent.pipeline.COMMAND_FRESH_S` past its sample (``hold``: keep it where it
        is)."""
        record = self.record
        if record is not None and not hold:
            moving = max(0.0, min(t, record.t + COMMAND_FRESH_S) - self.t)
            self.hand = self.hand + moving * record.command
        self.t = t

    def live_command(self, wrist, hold: bool = False, guard=None) -> None:
        """A live session's tick (the interface of
        :meth:`sim.robot.embodiment.EmbodiedFollower.live_command`): nothing to command, the
        hand moves in :meth:`catch_up`; ``hold`` is kept for it."""
        self._hold = hold

    def catch_up(self, t: float, out_of_time=None) -> float:
        """:meth:`advance` to ``t`` (s), which reads the record once (no lock needed) and has
        no physics to budget. Returns the world's lag, 0."""
        self.advance(t, None, self._hold)
        return 0.0


def replay_trials(model: HandoverModel, trials, robot_config: RobotConfig | None = None,
                  scene_config: SceneConfig | None = None,
                  outcome_config: OutcomeConfig | None = None,
                  calibration: RootToTask | None = None, realtime: bool = False,
                  gui: bool = False, tracer=None, seed: int = 0,
                  kit: ArmKit | None = None, sim: bool = True) -> dict:
    """Replay ``trials`` back to back through the pipeline and the simulated iCub (``sim``;
    otherwise the pipeline alone with an ideal hand, :class:`IdealFollower`, and every
    outcome None). ``kit`` (:func:`sim.robot.embodiment.prepare_robot`, reused over many
    replays) is built from ``calibration`` and ``seed`` (the workspace map's) when not given.

    Returns the replay JSON: ``{"segments": [{"trial_id", "label", "subject", "decision",
    "decision_time", "outcome", ...}], "steps", "duration_s", "calibration"}``, with the
    first segment's fields also at the top level when there is one trial (times on each
    trial's own clock, s; distances m).
    """
    return _replay(model, trials, robot_config, scene_config, outcome_config, calibration,
                   realtime, gui, tracer, seed, kit, sim)[0]


def replay_partner_session(model: HandoverModel, trials, kit: ArmKit | None = None,
                           sim: bool = True, on_trial=None) -> list[dict]:
    """One partner's trials in the order they were recorded, each replayed alone (its own
    stream and scene, the robot from rest, as :func:`replay_trials` replays one trial) but
    with what the recognizer learnt of the partner from the earlier ones
    (:mod:`intent.partner`; nothing for a model that does not adapt). Returns each trial's
    segment, in that order; ``on_trial(segment)`` is called as each is done."""
    segments, partner = [], None
    for trial in sorted(trials, key=session_key):
        result, partner = _replay(model, [trial], kit=kit, sim=sim, partner=partner)
        segments.append(result["segments"][0])
        if on_trial is not None:
            on_trial(segments[-1])
    return segments


def _replay(model: HandoverModel, trials, robot_config: RobotConfig | None = None,
            scene_config: SceneConfig | None = None, outcome_config: OutcomeConfig | None = None,
            calibration: RootToTask | None = None, realtime: bool = False, gui: bool = False,
            tracer=None, seed: int = 0, kit: ArmKit | None = None, sim: bool = True,
            partner: PartnerState | None = None) -> tuple[dict, PartnerState]:
    """:func:`replay_trials`, the pipeline starting with ``partner`` (none: a new partner);
    returns its JSON and the partner's statistics at the end."""
    robot_config = robot_config or RobotConfig()
    scene_config = scene_config or SceneConfig()
    trials = list(trials)
    stream = build_stream(model, trials, scene_config)
    own_kit = kit is None and sim
    if own_kit:
        kit = prepare_robot(model, robot_config, np.random.default_rng(seed), calibration)
    lowest = float(np.nanmin(stream.wrist[:, 2]))
    segments = []
    try:
        follower = (EmbodiedFollower(model, kit, lowest, stream.wrist[0], robot_config,
                                     scene_config, outcome_config, gui, tracer,
                                     placement_wrist(stream)) if sim
                    else IdealFollower(model, model.cds.slave.attractor, tracer))
    except BaseException:
        if own_kit:
            kit.close()
        raise
    if partner is not None:
        follower.state = dataclasses.replace(follower.state, partner=partner)
    observers = () if tracer is None else (tracer if isinstance(tracer, tuple) else (tracer,))
    with follower:
        for observer in observers:
            if hasattr(observer, "coupling"):
                observer.coupling(model.coupling_kind)
            if sim and hasattr(observer, "scene"):
                observer.scene(follower)
        wall_start = time.monotonic()

        def play(i: int):
            """Stream sample ``i`` to the scene and the pipeline; its pipeline record."""
            if realtime:
                time.sleep(max(0.0, stream.t[i] - stream.t[0] - (time.monotonic()
                                                                  - wall_start)))
            follower.advance(stream.t[i], stream.wrist[i])
            sample = stream.raw[i] if np.all(np.isfinite(stream.raw[i])) else None
            return follower.sample(stream.t[i], sample)

        played = 0
        for trial, first, last, offset in stream.segments:
            # The rest before this trial (none before the first): the person still, moving
            # to where this trial starts, still; seen by the pipeline and the robot as any
            # other samples, on the clock of the trial before.
            for i in range(played, first):
                play(i)
            monitor = follower.begin_trial(trial.label)
            for observer in observers:
                if hasattr(observer, "trial"):
                    observer.trial(trial, offset)
                    for t in (stream.t[first], stream.t[last - 1]):
                        observer.thresholds(t, model.recognizer.upper, model.recognizer.lower)
            records = [play(i) for i in range(first, last)]
            played = last
            follower.end_trial()
            rest = follower.controller.rest_position if sim else None
            segments.append(_segment_json(model, trial, records, stream.t[first:last], offset,
                                          monitor, rest))
        steps = follower.physics_steps
        partner = follower.state.partner
    result = {"segments": segments, "steps": steps,
              "duration_s": float(stream.t[-1] - stream.t[0]), "sim": sim}
    if sim:
        result["calibration"] = {"rotation_xyzw": kit.calibration.quaternion_xyzw.tolist(),
                                 "translation_m": kit.calibration.translation.tolist()}
    if own_kit:
        kit.close()
    if len(segments) == 1:
        result = {**segments[0], **result}
    return result, partner


def _rate(values) -> float | None:
    return float(np.mean(values)) if len(values) else None


def _outcome_rates(records) -> dict:
    """HandoverSim's table for some trial records."""
    handover = [r for r in records if r["label"] == "handover"]
    place = [r for r in records if r["label"] == "place"]
    transfers = [r["onset_to_transfer_s"] for r in handover
                 if r["onset_to_transfer_s"] is not None]
    rates = {"trials": len(records), "handover": len(handover), "place": len(place),
             "success_rate": _rate([r["outcome"] == "success" for r in handover])}
    for failure in ("contact", "drop", "timeout"):
        rates[f"{failure}_rate"] = _rate([r["outcome"] == failure for r in handover])
    rates["mean_onset_to_transfer_s"] = float(np.mean(transfers)) if transfers else None
    rates["placements_stayed_rate"] = _rate([r["outcome"] == "stayed" for r in place])
    # A placement's outcome is stayed or reached whatever the robot touched: counted here.
    rates["touched_person"] = sum(r["contact_time"] is not None for r in records)
    return rates


def summarise_replays(records) -> dict:
    """The summary of many replays (``resonance replay MODEL DATASET``): HandoverSim's
    success rate and failure kinds over the handovers, the mean time from the leader's
    onset to the transfer, the rate of placements the robot stayed through, the number of
    trials of either kind in which it touched the person, overall and per subject, and the
    human-likeness figures' medians over the successful handovers."""
    records = list(records)
    success = [r for r in records if r["outcome"] == "success"]

    def median(key):
        values = [r[key] for r in success if r[key] is not None]
        return float(np.median(values)) if values else None

    return {**_outcome_rates(records),
            "human_likeness": {key: median(key) for key in (
                "arrival_time_difference_s", "peak_speed_time_difference_s",
                "mapped_path_rmse_m", "path_scale")},
            "by_subject": {subject: _outcome_rates([r for r in records
                                                    if r["subject"] == subject])
                           for subject in sorted({r["subject"] for r in records})}}
