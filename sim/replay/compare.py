"""Every recognition method side by side on the same held-out trials.

Per trial and method: the *forced* decision at 10 %, ..., 100 % of the leader's motion (onset
to arrival, :func:`sim.data.stats.segment_wrist`) and, for a method that decides on its own,
its decision and the part of the motion elapsed when it took it. The methods:

- ``ours``: the calibrated sequential test (:mod:`sim.replay.evaluation`);
- ``nearest_end_point``: the attractor nearest to the filtered hand (forced only: it has no
  stopping rule);
- the peers of :mod:`sim.replay.peers` that were trained (``promp``, ``teaser``).

:func:`summarise_methods` turns trial records into, per method: accuracy, the rate of
placements taken for handovers, missed handovers, the median decision fraction and the
harmonic mean ``HM = 2 acc (1 - e) / (acc + 1 - e)`` of accuracy and earliness (``e``: the mean
decision fraction, each clipped to [0, 1], as the early-classification literature averages it),
all None for a forced-only method; and accuracy and false-handover rate by observed fraction.
"""

from __future__ import annotations

import numpy as np

from intent.training import harmonic_mean
from sim.replay.evaluation import FRACTIONS, TrialResult
from sim.replay.peers import leader_series, observed_fraction

__all__ = ["METHODS", "method_records", "summarise_methods"]

#: Every method, in the order reported (peers that were not run are left out).
METHODS = ("ours", "nearest_end_point", "promp", "teaser")


def _stop(t: np.ndarray, segment, fraction: float) -> int:
    """The sample index at which ``fraction`` of the motion has been observed (as
    :func:`sim.replay.evaluation.evaluate_trial` finds it)."""
    span = max(segment.arrival_t - segment.onset_t, 1e-9)
    return min(int(np.searchsorted(t, segment.onset_t + fraction * span)), t.size - 1)


def method_records(trials, segments, results: list[TrialResult], model, peers: dict
                   ) -> list[dict]:
    """One record per trial: ``{"trial_id", "label", "subject", "methods": {METHOD:
    {"forced": {"0.1": decision, ...}, "decision", "decision_fraction"}}}``.

    Parameters
    ----------
    trials, segments : sequences
        The held-out trials and their leader motions.
    results : list of TrialResult
        Ours, from :func:`sim.replay.evaluation.evaluate_trial` on the same trials.
    model : HandoverModel
        Gives the peers' front end (its filter and moving speed).
    peers : dict
        ``{name: recogniser}`` from :func:`sim.replay.peers.fit_peers` (may be empty).
    """
    records = []
    for trial, segment, result in zip(trials, segments, results, strict=True):
        methods = {
            "ours": {"forced": {str(f): result.forced[f] for f in FRACTIONS},
                     "decision": result.json["decision"],
                     "decision_fraction": result.json["decision_fraction"]},
            "nearest_end_point": {"forced": {str(f): result.baseline[f] for f in FRACTIONS},
                                  "decision": None, "decision_fraction": None}}
        if peers:
            series = leader_series(model.kalman, model.gate.moving_speed, trial.t, trial.leader)
            for name in (m for m in METHODS if m in peers):
                peer = peers[name]
                decision, k = peer.decide(series)
                methods[name] = {
                    "forced": {str(f): peer.forced(series, _stop(trial.t, segment, f))
                               for f in FRACTIONS},
                    "decision": decision,
                    "decision_fraction": float(observed_fraction(series, segment, k))}
        records.append({"trial_id": trial.trial_id, "label": trial.label,
                        "subject": trial.subject, "methods": methods})
    return records


def _rate(flags) -> float | None:
    flags = list(flags)
    return float(np.mean(flags)) if flags else None


def summarise_methods(records: list[dict]) -> dict:
    """``{METHOD: {"accuracy", "false_handover_rate", "missed_handover_rate",
    "decision_fraction_median", "hm", "decided_before_onset", "decided_before_onset_correct",
    "accuracy_by_fraction": {"0.1": ...}, "false_handover_rate_by_fraction": {"0.1": ...}}}``
    over ``records`` of :func:`method_records` (None where a figure does not apply or has no
    trials). ``decided_before_onset``: the decisions taken before the motion's onset, from the
    hand at rest (or a recording cut to the motion), which the HM counts as taken at 0 % of
    it; ``decided_before_onset_correct``: how many of them were right."""
    summary = {}
    names = [m for m in METHODS if any(m in r["methods"] for r in records)]
    for name in names:
        rows = [(r["label"], r["methods"][name]) for r in records if name in r["methods"]]
        places = [m for label, m in rows if label == "place"]
        handovers = [m for label, m in rows if label == "handover"]
        by_fraction = {str(f): _rate(m["forced"][str(f)] == label for label, m in rows)
                       for f in FRACTIONS}
        false_by_fraction = {str(f): _rate(m["forced"][str(f)] == "handover" for m in places)
                             for f in FRACTIONS}
        entry = {"trials": len(rows), "accuracy": None, "false_handover_rate": None,
                 "missed_handover_rate": None, "decision_fraction_median": None, "hm": None,
                 "decided_before_onset": None, "decided_before_onset_correct": None,
                 "accuracy_by_fraction": by_fraction,
                 "false_handover_rate_by_fraction": false_by_fraction}
        if all(m["decision"] is not None for _, m in rows):
            accuracy = _rate(m["decision"] == label for label, m in rows)
            fractions = [m["decision_fraction"] for _, m in rows]
            decided = [f for f in fractions if f is not None]
            # A trial left undecided has seen the whole motion.
            earliness = float(np.mean([1.0 if f is None else min(max(f, 0.0), 1.0)
                                       for f in fractions]))
            entry.update(
                accuracy=accuracy,
                false_handover_rate=_rate(m["decision"] == "handover" for m in places),
                missed_handover_rate=_rate(m["decision"] != "handover" for m in handovers),
                decision_fraction_median=float(np.median(decided)) if decided else None,
                hm=harmonic_mean(accuracy, earliness),
                decided_before_onset=sum(f < 0.0 for f in decided),
                decided_before_onset_correct=sum(
                    m["decision_fraction"] is not None and m["decision_fraction"] < 0.0
                    and m["decision"] == label for label, m in rows))
        summary[name] = entry
    return summary
