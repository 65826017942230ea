"""sim.evaluation: the summary's rates, overall and per subject."""

import pytest

from sim.evaluation import FRACTIONS, TrialResult, summarise_evaluation


def _result(subject, label, decision):
    record = {"trial_id": f"{subject}_{label}_{decision}", "label": label, "subject": subject,
              "decision": decision, "decision_time": 1.0, "decision_fraction": 0.5,
              "engaged": decision == "handover", "coupling_rmse_m": None,
              "coupling_only_rmse_m": None, "arrival_time_difference_s": None}
    forced = {f: decision for f in FRACTIONS}
    return TrialResult(record, forced, forced, None)


def test_rates_overall_and_per_subject():
    results = [_result("a", "handover", "handover"), _result("a", "place", "handover"),
               _result("b", "handover", "place"), _result("b", "place", "place"),
               _result("b", "place", "place")]
    summary = summarise_evaluation(results)
    assert summary["accuracy"] == pytest.approx(3 / 5)
    assert summary["false_handover_rate"] == pytest.approx(1 / 3)
    assert summary["missed_handover_rate"] == pytest.approx(1 / 2)
    assert summary["by_subject"] == {
        "a": {"trials": 2, "accuracy": 0.5, "false_handover_rate": 1.0,
              "missed_handover_rate": 0.0},
        "b": {"trials": 3, "accuracy": pytest.approx(2 / 3), "false_handover_rate": 0.0,
              "missed_handover_rate": 1.0}}
    only_places = summarise_evaluation([_result("c", "place", "place")])
    assert only_places["by_subject"]["c"]["missed_handover_rate"] is None
