"""sim.replay.evaluation: the follower reference and the summary's rates, overall and per
subject."""

import types

import numpy as np
import pytest

from intent.kalman import KalmanConfig
from sim.replay.evaluation import FRACTIONS, TrialResult, follower_reference, summarise_evaluation


def _result(subject, label, decision):
    record = {"trial_id": f"{subject}_{label}_{decision}", "label": label, "subject": subject,
              "decision": decision, "decision_time": 1.0, "decision_fraction": 0.5,
              "engaged": decision == "handover", "abandoned": False, "coupling_rmse_m": None,
              "coupling_only_rmse_m": None, "arrival_time_difference_s": None,
              "final_distance_to_leader_m": None, "recorded_final_distance_to_leader_m": None}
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


def test_the_follower_reference_leaves_out_what_the_capture_did(rng):
    # A smooth reach with marker noise, a ghost marker 8 cm off, a gap and a duplicate stamp.
    t = np.arange(240) / 120.0
    s = np.clip((t - 0.5) / 1.0, 0.0, 1.0)[:, None]
    follower = (np.array([-0.2, 0.4, 0.8]) + (10 * s**3 - 15 * s**4 + 6 * s**5)
                * np.array([0.15, -0.3, 0.2]) + rng.normal(0.0, 0.0005, (t.size, 3)))
    follower[100] += [0.0, 0.0, 0.08]
    follower[150:160] = np.nan
    t[200] = t[199]
    model = types.SimpleNamespace(kalman=KalmanConfig(accel_sd=3.0, measurement_sd=0.0005))
    reference = follower_reference(model, t, follower)
    dropped = np.flatnonzero(np.isnan(reference[:, 0]))
    np.testing.assert_array_equal(dropped, [100, *range(150, 160), 200])
    kept = np.isfinite(reference[:, 0])
    np.testing.assert_array_equal(reference[kept], follower[kept])
    # A real jump the filter first rejects and then re-initialises at is the hand: kept.
    moved = follower.copy()
    moved[60:] += [0.0, 0.0, 0.1]
    reference = follower_reference(model, t, moved)
    assert np.isfinite(reference[60:70, 0]).all()


@pytest.mark.parametrize("kept", ["one sample", "first third", "last third"])
def test_a_follower_recorded_in_part_leaves_the_coupling_figures_null(trained_model, dataset,
                                                                       kept):
    """``evaluate`` of a handover whose recorded follower has one sample gave a coupling RMSE
    of 0.0 (the generated hand, started there, against that one sample); one recorded only
    in the first third (the marker lost before the leader moved) an RMSE over the hands at
    rest and an arrival 1.5 s late against a track that had stopped; one whose marker was
    found only in the last third, a generated hand started mid-reach. All went into the
    medians of the table. Without two measured samples of the recorded reach, from the
    leader's onset to the follower's arrival, the three figures are null, as the replay's
    human-likeness figures are; the decision is scored as before."""
    from sim.data.recordings import Trial, split_by_subject
    from sim.replay.evaluation import evaluate_trial

    _, test = split_by_subject(dataset, ("dyad07", "dyad08"))
    trial = test.with_label("handover")[0]
    whole = evaluate_trial(trained_model, trial).json
    assert whole["engaged"]  # (a handover not engaged on has no arrival to compare)
    assert whole["coupling_rmse_m"] > 0.0 and whole["arrival_time_difference_s"] is not None
    follower = np.full_like(trial.follower, np.nan)
    part = {"one sample": slice(5, 6), "first third": slice(0, trial.n_steps // 3),
            "last third": slice(2 * trial.n_steps // 3, None)}[kept]
    follower[part] = trial.follower[part]
    cut = evaluate_trial(trained_model, Trial(trial.trial_id, trial.label, trial.subject,
                                            trial.t, trial.leader, follower)).json
    for key in ("coupling_rmse_m", "coupling_only_rmse_m", "arrival_time_difference_s"):
        assert cut[key] is None, key
    assert cut["decision"] == whole["decision"]
    assert cut["decision_fraction"] == whole["decision_fraction"]


def test_a_handover_never_engaged_has_no_arrival_to_compare(small_model, dataset):
    """A generated follower that never left rest "arrived" at the trial's first sample: each
    missed handover read as the robot arriving 1.4-1.7 s early, in the median of the table."""
    from sim.data.recordings import Trial, split_by_subject
    from sim.replay.evaluation import evaluate_trial

    _, test = split_by_subject(dataset, ("dyad07", "dyad08"))
    handover, place = test.with_label("handover")[0], test.with_label("place")[0]
    n = min(handover.n_steps, place.n_steps)
    # A placement's leader with a handover's recorded follower: the robot stays at rest.
    missed = Trial("missed", "handover", handover.subject, place.t[:n], place.leader[:n],
                   handover.follower[:n])
    record = evaluate_trial(small_model, missed).json
    assert not record["engaged"] and record["coupling_rmse_m"] is not None
    assert record["arrival_time_difference_s"] is None


def test_a_trial_engaged_on_and_let_go_is_counted_apart(small_model, dataset, capsys,
                                                          monkeypatch):
    """A handover is what the robot did as soon as the coupling engaged, and a trial whose
    gate let go before its end (the decision standing there a placement) read as a handover
    taken, with nothing to tell it apart: a model trained on one subject let go of every
    held-out handover it engaged on, and reported none missed."""
    import dataclasses

    import sim.replay.evaluation as evaluation
    from sim.commands.evaluate import print_summary
    from sim.data.recordings import split_by_subject

    _, test = split_by_subject(dataset, ("dyad07", "dyad08"))
    trial = test.with_label("handover")[0]
    honest = evaluation.run_trial

    def let_go(*args, **kwargs):
        """The pipeline's run, the coupling engaged midway and let go, a placement at the end."""
        run = honest(*args, **kwargs)
        records = list(run.records)
        mid = len(records) // 2
        records[mid] = dataclasses.replace(records[mid], engaged=True, decision="handover")
        records[-1] = dataclasses.replace(records[-1], engaged=False, decision="place")
        return dataclasses.replace(run, records=tuple(records))

    plain = evaluation.evaluate_trial(small_model, trial)
    monkeypatch.setattr(evaluation, "run_trial", let_go)
    dropped = evaluation.evaluate_trial(small_model, trial)
    assert dropped.json["decision"] == "handover" and dropped.json["abandoned"]
    assert not plain.json["abandoned"]
    summary = evaluation.summarise_evaluation([plain, dropped])
    assert summary["abandoned"] == 1
    print_summary(summary)
    assert "the coupling engaged on 1 trial(s) and let go before its end" in (
        capsys.readouterr().out)


def test_what_the_robot_did_is_its_engagement_and_its_last_movements_decision():
    """A placement decided ``place`` whose recording went on to the hand's return to rest was
    scored ``undecided`` (wrong, at no decision time), the reset of its evidence there taken
    for the decision; and a handover decision the gate never engaged on (the hand never
    nearer the handover point) was scored a handover the robot never made (found by a
    reviewer)."""
    from sim.replay.evaluation import robot_decision

    def decided(decisions, engaged, phases):
        return robot_decision(np.array(decisions.split()), np.array([c == "1" for c in engaged]),
                              np.array(phases.split()))

    # Placed, settled, back at rest where it began: the gate idle, the evidence reset.
    assert decided("undecided undecided place place undecided undecided", "000000",
                   "idle observing place place idle idle") == ("place", 2, 3)
    # A twitch that went back to rest, then the reach: the last movement's decision.
    assert decided("undecided undecided undecided undecided place place", "000000",
                   "idle observing idle observing place place") == ("place", 4, 5)
    # Engaged, then let go: a handover, from the engagement on.
    assert decided("undecided handover handover place undecided", "01100",
                   "idle handover handover place idle") == ("handover", 1, 3)
    # Decided a handover while the hand drew back: never engaged, the robot stayed.
    assert decided("undecided handover handover", "000",
                   "idle observing observing") == ("place", 2, 2)
    assert decided("undecided undecided", "00", "idle idle") == ("undecided", None, None)
    assert decided("undecided undecided", "00", "idle observing") == ("undecided", None, 1)
    # A twitch after the placement decides nothing (a reviewer's case: it read undecided).
    assert decided("undecided place place undecided undecided undecided", "000000",
                   "idle place place idle observing idle") == ("place", 1, 2)


def test_a_coupling_let_go_of_before_the_exchange_is_told_from_a_hand_drawn_back():
    """``abandoned`` read the decision at the trial's end: a stream lost while engaged (the
    gate idle, the decision still ``handover`` before the reset) was no longer flagged once
    the decision became the last movement's (found by a reviewer)."""
    from sim.replay.evaluation import let_go

    far, home = np.array([0.0, 0.4, 0.2]), np.zeros(3)

    def gone(phases, engaged, where):
        positions = np.array([home] + [far] * (len(phases.split()) - 1))
        positions[-1] = where
        return let_go(np.array(phases.split()), np.array([c == "1" for c in engaged]),
                      positions, 0.1)

    # Lost stream while engaged: idle with the hand out there.
    assert gone("observing handover handover idle", "0110", far)
    # The evidence fell back to a placement.
    assert gone("observing handover place place", "0100", far)
    # Drawn back and at rest where it began: the movement's natural end.
    assert not gone("observing handover observing idle", "0100", home + 0.02)
    # Still engaged at the end, or never engaged.
    assert not gone("observing handover handover handover", "0111", far)
    assert not gone("observing observing place place", "0000", far)


def test_a_placement_recorded_on_to_its_return_to_rest_scores_as_the_placement(trained_model,
                                                                               dataset):
    """The same trial with its return to rest recorded: the same decision at the same time."""
    from _support import TEST_SUBJECTS

    from sim.data.recordings import Trial, split_by_subject
    from sim.replay.evaluation import evaluate_trial

    rng = np.random.default_rng(0)
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    trial = test.with_label("place")[0]
    leader = trial.leader[np.all(np.isfinite(trial.leader), axis=1)]
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, 120))[:, None]
    back = leader[-1] + s * (leader[0] - leader[-1])
    rest = leader[0] + rng.normal(0.0, trained_model.kalman.measurement_sd, (120, 3))
    longer = np.vstack([leader, back, rest])
    t = trial.t[0] + np.arange(len(longer)) / 120.0
    alone = evaluate_trial(trained_model, Trial(trial.trial_id, "place", trial.subject,
                                                t[:len(leader)], leader, None))
    on = evaluate_trial(trained_model, Trial(trial.trial_id, "place", trial.subject, t, longer,
                                             None), segment=None)
    assert on.run.column("gate_phase")[-1] == "idle"
    assert alone.json["decision"] == on.json["decision"] == "place"
    assert on.json["decision_time"] == alone.json["decision_time"]


def test_trials_of_another_frame_than_the_models_are_warned_of(small_model, dataset, capsys):
    """A lab's trials 3.5 m from where the model's training movements began (its origin in a
    room corner) read 0.58 correct through a model of the shipped frame, with no word (found
    by a reviewer)."""
    from sim.commands.evaluate import warn_away_from_model
    from sim.data.recordings import Trial

    trials = dataset.trials[:6]
    warn_away_from_model(small_model, trials, "evaluate")
    assert capsys.readouterr().err == ""
    moved = [Trial(tr.trial_id, tr.label, tr.subject, tr.t, tr.leader + [3.0, 1.5, 0.0],
                   tr.follower) for tr in trials]
    warn_away_from_model(small_model, moved, "evaluate")
    err = capsys.readouterr().err
    assert err.startswith("resonance evaluate: warning: the trials' leader begins 3.")
    assert "recorded in another frame?" in err and err.count("\n") == 1


def test_a_model_whose_training_found_no_safe_stopping_rule_is_warned_of_where_it_runs(
        small_model, capsys):
    """``train`` and ``cv`` warned that no candidate stopping rule was safe; ``live``,
    ``replay`` and ``evaluate`` loaded the model file and drove the robot without a word
    (found by a reviewer)."""
    import dataclasses

    from sim.commands.evaluate import warn_unsafe_rule

    summary = dict(small_model.provenance["training_summary"])
    replays = summary["calibration"]["held_out_replays"]
    assert replays and all("safe" in r for r in replays)
    warn_unsafe_rule(small_model, "live")
    assert capsys.readouterr().err == ""  # its rule was safe
    unsafe = {**summary, "calibration": {**summary["calibration"], "held_out_replays": [
        {**r, "safe": False} for r in replays]}}
    model = dataclasses.replace(small_model, provenance={
        **small_model.provenance, "training_summary": unsafe})
    warn_unsafe_rule(model, "live")
    err = capsys.readouterr().err
    assert err.startswith("resonance live: warning: the model was calibrated, but no candidate "
                          "stopping rule was safe") and err.count("\n") == 1
    # A model from before the flag, or without a calibration: nothing said.
    old = {**summary, "calibration": {**summary["calibration"], "held_out_replays": [
        {k: v for k, v in r.items() if k != "safe"} for r in replays]}}
    warn_unsafe_rule(dataclasses.replace(small_model, provenance={"training_summary": old}),
                     "live")
    warn_unsafe_rule(dataclasses.replace(small_model, provenance={}), "live")
    assert capsys.readouterr().err == ""
