"""The subject bootstrap of the cv figures: it resamples subjects, not trials, its intervals
are centred where the figures are, and a paired difference cancels what subjects share."""

import numpy as np
import pytest

from intent.training import harmonic_mean
from sim.replay.compare import summarise_methods
from sim.replay.evaluation import FRACTIONS
from sim.replay.intervals import subject_intervals


def _record(subject, label, ours, ours_fraction, peer, peer_forced=None):
    """A trial whose ours decides ``ours`` at ``ours_fraction`` and is forced right
    everywhere, and whose peer decides ``peer`` at half the motion and is forced to
    ``peer_forced`` (default: its decision) everywhere."""
    return {"subject": subject, "label": label, "methods": {
        "ours": {"forced": {str(f): label for f in FRACTIONS}, "decision": ours,
                 "decision_fraction": ours_fraction},
        "nearest_end_point": {"forced": {str(f): "place" for f in FRACTIONS},
                              "decision": None, "decision_fraction": None},
        "promp": {"forced": {str(f): peer_forced or peer for f in FRACTIONS},
                  "decision": peer, "decision_fraction": 0.5}}}


def _session(subject, ours_right: bool, peer_right: bool):
    """Two handovers and two placements of one subject."""
    records = []
    for label, other in (("handover", "place"), ("place", "handover")):
        for _ in range(2):
            records.append(_record(subject, label, label if ours_right else other, 0.4,
                                   label if peer_right else other))
    return records


def test_the_intervals_resample_subjects_not_trials():
    # Two subjects: ours is right on every trial of the first and wrong on every trial of
    # the second. Resampling subjects gives an accuracy of 0, 1/2 or 1 and nothing between;
    # resampling trials would give every multiple of 1/8.
    records = _session("a", True, True) + _session("b", False, True)
    report = subject_intervals(records, resamples=400)
    assert report["subjects"] == 2 and report["resamples"] == 400
    low, high = report["methods"]["ours"]["accuracy"]
    assert {low, high} <= {0.0, 0.5, 1.0} and low < 0.5 < high
    # The nearest end point is forced to place: its accuracy is 1/2 in every resample,
    # since every subject has as many placements as handovers.
    assert report["methods"]["nearest_end_point"]["accuracy_by_fraction"]["0.5"] == [0.5, 0.5]
    assert "accuracy" not in report["methods"]["nearest_end_point"]


def test_a_paired_difference_is_exact_when_one_method_is_always_right():
    # Three subjects, ours right everywhere, the peer wrong everywhere: every resample gives
    # a difference of +1 in accuracy and in forced accuracy, so the interval is [1, 1].
    records = [r for s in "abc" for r in _session(s, True, False)]
    difference = subject_intervals(records, resamples=300)["ours_minus"]["promp"]
    assert difference["accuracy"] == {"value": 1.0, "interval": [1.0, 1.0]}
    assert difference["accuracy_by_fraction"]["0.6"] == {"value": 1.0, "interval": [1.0, 1.0]}
    # HM: ours decides at 0.4 with accuracy 1, the peer at 0.5 with accuracy 0.
    assert difference["hm"]["value"] == pytest.approx(harmonic_mean(1.0, 0.4))
    assert difference["hm"]["interval"] == pytest.approx([harmonic_mean(1.0, 0.4)] * 2)


def test_the_pairing_cancels_what_the_subjects_share():
    # Each subject is all right or all wrong for both methods at once: the methods' own
    # accuracy intervals are wide, their difference is 0 in every resample.
    records = [r for s, right in zip("abcd", (True, False, True, False), strict=True)
               for r in _session(s, right, right)]
    report = subject_intervals(records, resamples=500)
    low, high = report["methods"]["promp"]["accuracy"]
    assert high - low >= 0.5
    assert report["ours_minus"]["promp"]["accuracy"]["interval"] == [0.0, 0.0]


def test_the_intervals_contain_the_pooled_figures_and_are_seeded():
    rng = np.random.default_rng(3)
    records = []
    for subject in "abcdef":
        for label in ("handover", "place") * 3:
            wrong = "place" if label == "handover" else "handover"
            records.append(_record(subject, label, label if rng.random() < 0.8 else wrong,
                                   float(rng.uniform(0.2, 0.7)),
                                   label if rng.random() < 0.6 else wrong))
    pooled = summarise_methods(records)
    report = subject_intervals(records, resamples=1000, seed=5)
    for name in ("ours", "promp"):
        for key in ("accuracy", "false_handover_rate", "missed_handover_rate", "hm"):
            low, high = report["methods"][name][key]
            assert low <= pooled[name][key] <= high
    value = report["ours_minus"]["promp"]["hm"]["value"]
    assert value == pytest.approx(pooled["ours"]["hm"] - pooled["promp"]["hm"])
    assert subject_intervals(records, resamples=1000, seed=5) == report
    assert subject_intervals(records, resamples=1000, seed=6) != report
    # A wider level gives a wider interval.
    narrow = subject_intervals(records, resamples=1000, level=0.5, seed=5)
    assert (narrow["methods"]["ours"]["hm"][1] - narrow["methods"]["ours"]["hm"][0]
            < report["methods"]["ours"]["hm"][1] - report["methods"]["ours"]["hm"][0])
