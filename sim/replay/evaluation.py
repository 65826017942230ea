"""Offline evaluation of a handover model on recorded trials (``resonance evaluate``).

Every trial's leader samples are streamed through :func:`intent.pipeline.run_trial` in timestamp
order, using only the leader columns. Per trial: what the robot did (``handover`` if the
coupling engaged, else the decision standing when the trial's last movement ended:
:func:`robot_decision`), when that decision was first reached, on the trial's clock and as a
fraction of the leader's motion (onset to arrival, found by
:func:`sim.data.stats.segment_wrist`), and, for handovers with a recorded follower reach
(:func:`recorded_reach`: the follower measured from before the leader's onset, twice at least
from it to the follower's arrival; else null), the follower hand generated from the recorded
follower's start (integrating the pipeline's commands: it moves only once the gate engages)
against the recorded follower: RMSE (m) and the difference of arrival times (s). The RMSE is
over the recorded follower samples the Kalman filter accepts: missing samples, and samples its
Mahalanobis gate rejects (marker swaps and ghost markers: where the capture, not the follower,
moved), are left out, unless the rejections end in a re-initialisation
(:func:`follower_reference`). The same RMSE with the coupling engaged from the first sample
(``coupling_only_rmse_m``) isolates the coupling model from the recognition delay. Where the
exchange ends: the distance (m) from the generated follower hand to the leader's recorded hand
at the trial's last sample with a recorded leader (``final_distance_to_leader_m``), beside the
same for the recorded follower (``recorded_final_distance_to_leader_m``, the grip: both hold the
object). Either coupling of :mod:`dynamics.couplings` is evaluated the same way.

Forced decisions at 10 %, 20 %, ..., 100 % of the motion (the pipeline's ``forced`` readout
there, :func:`intent.recognizer.forced_decision` as the model's ``forced_readout`` reads it;
``decision``, in models before it: the decision if one was reached, else the sign of the
evidence) are compared with a baseline that knows no dynamics: the attractor nearest to the
filtered hand position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from dynamics.couplings import coupled_rollout
from intent.bundle import HandoverModel
from intent.kalman import filter_track
from intent.partner import PartnerState, session_key
from intent.pipeline import TrialRun, run_trial
from intent.training import movement_origin
from sim.data.stats import MotionSegment, segment_wrist

__all__ = ["FRACTIONS", "arrival_time", "evaluate_trial", "evaluate_trials", "recorded_reach",
           "robot_decision", "movements", "let_go", "first_finite", "session_order",
           "follower_reference", "summarise_evaluation", "TrialResult"]

FRACTIONS = tuple(round(0.1 * i, 1) for i in range(1, 11))
#: A follower counts as arrived once within this distance (m) of where it ends.
ARRIVAL_RADIUS_M = 0.02


@dataclass(frozen=True, eq=False)
class TrialResult:
    """One trial's evaluation; ``json`` is the documented ``--json`` record."""

    json: dict
    forced: dict
    baseline: dict
    run: TrialRun


def first_finite(positions: np.ndarray):
    """The first row of ``positions (n, 3)`` (m) with every coordinate finite, None when none
    is."""
    rows = np.flatnonzero(np.all(np.isfinite(positions), axis=1))
    return positions[rows[0]] if rows.size else None


def arrival_time(t: np.ndarray, positions: np.ndarray) -> float:
    """First time the track is within ``ARRIVAL_RADIUS_M`` of its last finite point and stays."""
    ok = np.all(np.isfinite(positions), axis=1)
    final = positions[np.flatnonzero(ok)[-1]]
    far = ok & (np.linalg.norm(positions - final, axis=1) > ARRIVAL_RADIUS_M)
    last_far = np.flatnonzero(far)
    if not last_far.size:
        return float(t[0])
    return float(t[min(last_far[-1] + 1, t.size - 1)])


def recorded_reach(t: np.ndarray, follower: np.ndarray, onset_t: float) -> np.ndarray | None:
    """The recorded follower's reach, ``(n,)`` bool over the samples ``t`` (s): from the
    leader's onset ``onset_t`` (s) to the follower's arrival (:func:`arrival_time`). None for
    a follower recorded in part, whose reach there is nothing to compare a robot's or a
    model's with: first measured after the onset (its marker found mid-reach: where it
    starts is not where the follower began), or with fewer than two measured samples in the
    reach (a track that stops before the leader moves "arrives" before the onset; one sample
    is no reach)."""
    measured = np.all(np.isfinite(follower), axis=1)
    if not measured.any() or t[np.flatnonzero(measured)[0]] > onset_t:
        return None
    window = (t >= onset_t) & (t <= arrival_time(t, follower))
    return window if np.count_nonzero(window & measured) >= 2 else None


def _coupling_only(model: HandoverModel, t, positions, velocities, start) -> np.ndarray:
    """Follower driven by the coupling from the first sample on (gate ignored), along the
    filtered leader, the movement's origin found as the gate finds it."""
    origin = movement_origin(positions, velocities, model.gate.moving_speed)
    return coupled_rollout(model.cds, t, positions, velocities, origin, start)


def follower_reference(model: HandoverModel, t, follower) -> np.ndarray:
    """The recorded follower ``(n, 3)`` (m) with NaN rows where the model's Kalman filter would
    not use the sample: missing, gated out as an outlier, or a duplicate timestamp. Rejections
    that end in a re-initialisation are kept: there the filter, not the marker, was wrong."""
    events = np.array(filter_track(model.kalman, t, follower).events)
    kept = np.isin(events, ("init", "update", "reinit", "reset"))
    for k in np.flatnonzero(events == "reinit"):
        j = k
        while j > 0 and events[j - 1] == "outlier":
            j -= 1
        kept[j:k] = True
    return np.where(kept[:, None], follower, np.nan)


def _final_distance(leader: np.ndarray, follower: np.ndarray) -> float | None:
    """Distance (m) between the hands at the last sample where both are finite (None if there
    is none)."""
    both = np.flatnonzero(np.all(np.isfinite(leader), axis=1)
                          & np.all(np.isfinite(follower), axis=1))
    return float(np.linalg.norm(follower[both[-1]] - leader[both[-1]])) if both.size else None


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    ok = np.all(np.isfinite(a), axis=1) & np.all(np.isfinite(b), axis=1)
    return float(np.sqrt(np.mean(np.sum((a[ok] - b[ok]) ** 2, axis=1))))


def evaluate_trial(model: HandoverModel, trial, segment: MotionSegment | None = None,
                   partner: PartnerState | None = None) -> TrialResult:
    """Stream one trial's leader through the pipeline and score it (see the module docstring);
    ``segment`` is the leader's :func:`sim.data.stats.segment_wrist`, found here if not
    given; ``partner``, what the session learnt of the partner before it (none: a new
    partner)."""
    t = trial.t
    follower = trial.follower
    start = None if follower is None else first_finite(follower)
    run = run_trial(model, t, trial.leader, start, partner)
    decisions = run.column("decision")
    forced_column = run.column("forced")
    positions = run.column("position")
    if segment is None:
        segment, _, _ = segment_wrist(trial)
    decision, first, _ = robot_decision(decisions, run.column("engaged"),
                                        run.column("gate_phase"))
    decision_time = float(t[first]) if first is not None else None
    span = max(segment.arrival_t - segment.onset_t, 1e-9)
    fraction = None if decision_time is None else (decision_time - segment.onset_t) / span
    record = {"trial_id": trial.trial_id, "label": trial.label, "subject": trial.subject,
              "decision": decision, "decision_time": decision_time,
              "decision_fraction": fraction, "engaged": bool(run.column("engaged").any()),
              # Engaged on, then let go of before the exchange.
              "abandoned": let_go(run.column("gate_phase"), run.column("engaged"), positions,
                                  model.gate.rest_radius_m),
              "partner_movements": int(run.records[0].partner_movements),
              "coupling_rmse_m": None, "coupling_only_rmse_m": None,
              "arrival_time_difference_s": None, "final_distance_to_leader_m": None,
              "recorded_final_distance_to_leader_m": None}
    # Only a handover's recorded follower is compared with (a placement's stays at rest).
    reference = (follower_reference(model, t, follower)
                 if trial.label == "handover" and start is not None else None)
    if reference is not None and recorded_reach(t, reference, segment.onset_t) is not None:
        record["coupling_rmse_m"] = _rmse(run.follower, reference)
        record["coupling_only_rmse_m"] = _rmse(
            _coupling_only(model, t, positions, run.column("velocity"), start), reference)
        if record["engaged"]:  # a follower that never moved has no arrival to compare
            record["arrival_time_difference_s"] = (arrival_time(t, run.follower)
                                                   - arrival_time(t, reference))
        record["final_distance_to_leader_m"] = _final_distance(trial.leader, run.follower)
        record["recorded_final_distance_to_leader_m"] = _final_distance(trial.leader, follower)
    forced, baseline = {}, {}
    for f in FRACTIONS:
        i = min(int(np.searchsorted(t, segment.onset_t + f * span)), t.size - 1)
        forced[f] = str(forced_column[i])
        p = positions[i]
        near_handover = (np.linalg.norm(p - model.handover_point)
                         < np.linalg.norm(p - model.place_point))
        baseline[f] = "handover" if near_handover else "place"
    return TrialResult(record, forced, baseline, run)


def robot_decision(decisions, engaged, phases) -> tuple[str, int | None, int | None]:
    """What the robot did in a trial, from its pipeline records' ``decision``, ``engaged`` and
    ``gate_phase`` columns (each ``(n,)``): ``handover`` if the coupling ever engaged, its
    first sample the engagement's; else the decision standing when the trial's last movement
    that ended decided ended (its last sample with the gate not idle: a movement that went
    back to rest where it began has its evidence reset there, and that reset is no decision;
    a twitch after it decides nothing), its first sample the first in that movement with that
    decision; a ``handover`` decision that never engaged (the hand never nearer the handover
    point than where it began) is ``place``: the robot stayed. Returns the decision, that
    first sample's index and that movement's last index (``("undecided", None, None)`` for a
    trial whose hand never moved; the last movement's last index when none decided)."""
    spans = movements(phases)
    if not spans:
        return "undecided", None, None
    if engaged.any():
        return "handover", int(np.flatnonzero(engaged)[0]), spans[-1][1]
    # The last movement that ended decided (a twitch after a placement decides nothing).
    decided = [(a, b) for a, b in spans if decisions[b] != "undecided"]
    if not decided:
        return "undecided", None, spans[-1][1]
    start, last = decided[-1]
    # A handover decided while the hand never came nearer the handover point engaged nothing:
    # the robot stayed, as for a placement (by its first place decision, else the end).
    decision = "place" if decisions[last] == "handover" else str(decisions[last])
    reached = np.flatnonzero(decisions[start:last + 1] == decision)
    return decision, start + int(reached[0]) if reached.size else last, last


def movements(phases) -> list[tuple[int, int]]:
    """The movements of a trial's ``gate_phase`` column ``(n,)``: each run of samples with the
    gate not idle, as ``(first, last)`` indices, in order."""
    moving = np.concatenate([[False], np.asarray(phases) != "idle", [False]])
    edges = np.flatnonzero(np.diff(moving.astype(np.int8)))
    return [(int(a), int(b) - 1) for a, b in zip(edges[::2], edges[1::2], strict=True)]


def let_go(phases, engaged, positions, rest_radius_m: float) -> bool:
    """Whether the coupling, engaged in a trial (its records' ``gate_phase``, ``engaged``
    ``(n,)`` and filtered ``position`` ``(n, 3)`` columns), was let go of before the exchange:
    after its last engaged sample the gate turned to ``place`` (the evidence fell back), or
    went idle with the hand further than ``rest_radius_m`` (m) from where that movement began
    (a lost stream), rather than the hand drawing back and coming to rest there."""
    if not engaged.any():
        return False
    last = int(np.flatnonzero(engaged)[-1])
    start = next(a for a, b in movements(phases) if a <= last <= b)
    after = phases[last + 1:]
    if (after == "place").any():
        return True
    idle = np.flatnonzero(after == "idle")
    if not idle.size:
        return False
    where = positions[last + 1 + int(idle[0])]
    return not bool(np.linalg.norm(where - positions[start]) < rest_radius_m)


def session_order(trials) -> list[int]:
    """Indices of ``trials`` as sessions: grouped by subject (the partner), each subject's in
    the order they were recorded (first timestamp, then trial id)."""
    return sorted(range(len(trials)), key=lambda i: session_key(trials[i]))


def evaluate_trials(model: HandoverModel, trials, segments=None, progress=None
                    ) -> list[TrialResult]:
    """:func:`evaluate_trial` of every trial, each subject's trials as one session with that
    partner (:func:`session_order`): each trial starts with what the model learnt of the
    partner from the earlier ones (a model that does not adapt learns nothing). ``segments``:
    each trial's :func:`sim.data.stats.segment_wrist`, found here if not given;
    ``progress(trial)``, optional, after each trial. Results in the order of ``trials``."""
    trials = list(trials)
    results: list = [None] * len(trials)
    partner, subject = None, None
    for i in session_order(trials):
        if trials[i].subject != subject:
            partner, subject = None, trials[i].subject
        results[i] = evaluate_trial(model, trials[i], None if segments is None else segments[i],
                                    partner)
        partner = results[i].run.partner
        if progress is not None:
            progress(trials[i])
    return results


def _quartiles(values) -> list | None:
    values = [v for v in values if v is not None]
    return [float(q) for q in np.percentile(values, [25, 50, 75])] if values else None


def _rates(records: list[dict]) -> dict:
    """Accuracy, false-handover and missed-handover rates of some trial records (None where a
    rate has no trials)."""
    place = [r for r in records if r["label"] == "place"]
    handover = [r for r in records if r["label"] == "handover"]
    return {"trials": len(records),
            "accuracy": float(np.mean([r["decision"] == r["label"] for r in records])),
            "false_handover_rate": (float(np.mean([r["decision"] == "handover" for r in place]))
                                    if place else None),
            "missed_handover_rate": (float(np.mean([r["decision"] != "handover"
                                                    for r in handover])) if handover else None)}


def summarise_evaluation(results: list[TrialResult]) -> dict:
    """The ``--json`` ``summary``: accuracy, false handovers, decision-fraction quartiles,
    coupling RMSE, arrival-time difference, final distance to the leader's hand, accuracy by
    observed fraction for ours and the baseline, and the rates per subject."""
    records = [r.json for r in results]
    place = [r for r in records if r["label"] == "place"]
    handover = [r for r in records if r["label"] == "handover"]
    rmse = [r["coupling_rmse_m"] for r in handover if r["coupling_rmse_m"] is not None]
    only = [r["coupling_only_rmse_m"] for r in handover if r["coupling_only_rmse_m"] is not None]
    arrival = [r["arrival_time_difference_s"] for r in handover
               if r["arrival_time_difference_s"] is not None]
    final = [r["final_distance_to_leader_m"] for r in handover
             if r["final_distance_to_leader_m"] is not None]
    recorded_final = [r["recorded_final_distance_to_leader_m"] for r in handover
                      if r["recorded_final_distance_to_leader_m"] is not None]

    def accuracy(key):
        return {str(f): float(np.mean([getattr(r, key)[f] == r.json["label"] for r in results]))
                for f in FRACTIONS}

    overall = _rates(records)
    return {
        "trials": len(records), "handover": len(handover), "place": len(place),
        "accuracy": overall["accuracy"],
        "false_handover_rate": overall["false_handover_rate"],
        "engaged_on_place": int(sum(r["engaged"] for r in place)),
        "abandoned": int(sum(r["abandoned"] for r in records)),
        "missed_handover_rate": overall["missed_handover_rate"],
        "by_subject": {subject: _rates([r for r in records if r["subject"] == subject])
                       for subject in sorted({r["subject"] for r in records})},
        "undecided": int(sum(r["decision"] == "undecided" for r in records)),
        "decision_fraction_quartiles": _quartiles([r["decision_fraction"] for r in records]),
        "coupling_rmse_m": {"median": float(np.median(rmse)), "mean": float(np.mean(rmse))}
        if rmse else None,
        "coupling_only_rmse_m": {"median": float(np.median(only)), "mean": float(np.mean(only))}
        if only else None,
        "arrival_time_difference_s": {"median": float(np.median(arrival))} if arrival else None,
        "final_distance_to_leader_m": {"median": float(np.median(final)),
                                       "mean": float(np.mean(final))} if final else None,
        "recorded_final_distance_to_leader_m": {"median": float(np.median(recorded_final))}
        if recorded_final else None,
        "accuracy_by_fraction": {"ours": accuracy("forced"), "nearest_end_point": accuracy(
            "baseline")},
    }
