"""Adapting the evidence to one partner over a session (intent.partner and where it is used)."""

import dataclasses

import numpy as np
import pytest
from _support import TEST_SUBJECTS
from hypothesis import given
from hypothesis import strategies as st

from intent.partner import (
    MAX_SHIFT_NATS,
    adapted_evidence,
    end_point_label,
    partner_initial_state,
    partner_update,
)
from intent.pipeline import pipeline_initial_state, pipeline_step, run_trial
from intent.recognizer import RecognizerConfig, RecognizerState, recognizer_step
from intent.training import choose_partner_prior, evidence_forced_accuracy

EDGES = (0.0, 0.5, 1.0)


def test_the_shift_is_the_shrunk_midpoint_between_the_partners_two_actions():
    state = partner_initial_state()
    state = partner_update(state, "handover", [3.0, np.nan], prior=1.0)
    assert state.shifts == (0.0, 0.0)  # one action seen: nothing to centre on yet
    state = partner_update(state, "handover", [1.0, 2.0], prior=1.0)
    state = partner_update(state, "place", [-4.0, np.nan], prior=1.0)
    # Bin 0: handovers' mean 2, the placement's -4, midpoint -1, one pair against a prior of 1.
    # Bin 1: no placement there yet.
    assert state.shifts == pytest.approx((-0.5, 0.0))
    assert state.counts == ((2, 1), (1, 0)) and state.movements == 3
    state = partner_update(state, "place", [-2.0, -6.0], prior=1.0)
    # Bin 0: two of each, midpoint (2 - 3) / 2, weight 2 / 3; bin 1: (2 - 6) / 2, weight 1 / 2.
    assert state.shifts == pytest.approx((-1 / 3, -1.0))


def test_the_shift_is_bounded_and_the_labels_and_bins_checked():
    state = partner_update(partner_initial_state(), "handover", [90.0], prior=1e-3)
    state = partner_update(state, "place", [80.0], prior=1e-3)
    assert state.shifts == (MAX_SHIFT_NATS,)
    with pytest.raises(ValueError, match="handover or a place"):
        partner_update(state, "wave", [0.0], prior=1.0)
    with pytest.raises(ValueError, match="bins"):
        partner_update(state, "place", [0.0, 0.0], prior=1.0)


@given(st.lists(st.tuples(st.sampled_from(("handover", "place")),
                          st.lists(st.floats(allow_infinity=True) | st.just(float("nan")),
                                   min_size=3, max_size=3)), max_size=12),
       st.floats(1e-3, 1e3))
def test_the_shifts_stay_finite_and_bounded_whatever_the_movements(movements, prior):
    state = partner_initial_state()
    for label, means in movements:
        state = partner_update(state, label, means, prior)
        assert all(np.isfinite(c) and abs(c) <= MAX_SHIFT_NATS for c in state.shifts)
    assert state.movements == len(movements)


def test_a_movement_is_labelled_by_the_nearer_end_point():
    handover, place = np.array([0.0, 0.0, 1.0]), np.array([0.0, -0.2, 0.85])
    assert end_point_label([0.0, 0.02, 0.98], handover, place) == "handover"
    assert end_point_label([0.01, -0.18, 0.86], handover, place) == "place"


def test_the_recognizer_counts_the_shifted_evidence_and_keeps_the_unshifted_per_bin():
    config = RecognizerConfig(evidence_scale=0.5, clip=5.0, upper=4.0, lower=-4.0,
                              moving_speed=0.1, phase_edges=EDGES, phase_gains=(1.0, 1.0),
                              phase_offsets=(0.0, 0.0), partner_prior=2.0)
    state = RecognizerState()
    state, increment = recognizer_step(config, state, 1.0, 0.0, True, 0.2, shifts=(-1.0, 3.0))
    assert increment == pytest.approx(0.5 * (1.0 + 1.0))
    state, increment = recognizer_step(config, state, 2.0, 0.0, True, 0.7, shifts=(-1.0, 3.0))
    assert increment == pytest.approx(0.5 * (2.0 - 3.0))
    assert state.bin_sums == (1.0, 2.0) and state.bin_counts == (1, 1)
    assert state.bin_means() == (1.0, 2.0)
    assert state.total == pytest.approx(1.0 - 0.5)


def _trial(label, value, order, partner="p1", n=20):
    phase = np.linspace(0.0, 1.0, n)
    return (label, np.full(n, value), phase, (partner, order))


def test_adapted_evidence_replays_each_partner_in_the_order_recorded():
    # Given out of order: the first recorded trial of each partner is counted as it is, the
    # later ones with what that partner's earlier ones taught, another partner's not at all.
    evidence = [_trial("place", -3.0, 2.0), _trial("handover", 1.0, 1.0),
                _trial("handover", 1.0, 3.0), _trial("handover", 1.0, 1.0, "p2")]
    adapted = adapted_evidence(evidence, EDGES, prior=1.0)
    assert np.array_equal(adapted[1][1], evidence[1][1])  # p1's first
    assert np.array_equal(adapted[0][1], evidence[0][1])  # only handovers before it
    # Before the third: handovers at +1, the placement at -3: midpoint -1 at weight 1/2.
    assert np.allclose(adapted[2][1], 1.0 + 0.5)
    assert np.array_equal(adapted[3][1], evidence[3][1])
    assert adapted[2][3] == evidence[2][3]
    assert adapted_evidence(evidence, EDGES, None) == evidence


def test_training_adapts_only_where_it_tells_a_partner_s_actions_apart_better():
    # A partner whose every sample reads below the training partners' boundary: handovers at
    # -0.5, placements at -1.5. Unadapted, the sign of the evidence calls everything a place;
    # recentred on the partner's midpoint (-1), the later handovers read as handovers.
    evidence = []
    for k in range(12):
        label = "handover" if k % 2 else "place"
        evidence.append(_trial(label, -0.5 if k % 2 else -1.5, float(k)))
    prior, scores = choose_partner_prior(evidence, EDGES, (8.0, 2.0))
    assert prior is not None
    assert scores[f"{prior:g}"] > scores["none"] == pytest.approx(0.5)
    assert evidence_forced_accuracy(adapted_evidence(evidence, EDGES, prior)) == scores[
        f"{prior:g}"]
    # A partner who only hands over teaches no boundary: nothing changes, and no adaptation
    # wins the tie.
    handovers = [_trial("handover", 1.0, float(k)) for k in range(6)]
    assert choose_partner_prior(handovers, EDGES, (8.0, 2.0))[0] is None


def _adapting(model, prior=2.0):
    return dataclasses.replace(model, recognizer=dataclasses.replace(model.recognizer,
                                                                     partner_prior=prior))


def test_the_pipeline_counts_each_movement_once_where_it_came_to_rest(small_model, dataset):
    from sim.data.recordings import split_by_subject

    model = _adapting(small_model)
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    trials = [tr for tr in test.trials if tr.subject == TEST_SUBJECTS[0]][:4]
    partner = None
    for k, trial in enumerate(trials, start=1):
        run = run_trial(model, trial.t, trial.leader, partner=partner)
        partner = run.partner
        assert partner.movements == k
        a = ("handover", "place").index(trial.label)
        assert sum(partner.counts[a]) > 0
        assert run.records[-1].partner_movements == k
        # Until the movement is counted, each sample's shift is the one its bin had before.
        before = run.records[0].partner_movements
        assert before == k - 1
    assert any(r.evidence_shift != 0.0 for r in run.records)
    # A model that does not adapt learns nothing and shifts nothing.
    plain = run_trial(_adapting(small_model, None), trials[0].t, trials[0].leader)
    assert plain.partner.movements == 0
    assert all(r.evidence_shift == 0.0 for r in plain.records)


def test_a_restarted_stream_starts_a_new_session_with_the_partner_forgotten(small_model,
                                                                            dataset):
    from sim.data.recordings import split_by_subject

    model = _adapting(small_model)
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    trial = test.trials[0]
    run = run_trial(model, trial.t, trial.leader)
    assert run.partner.movements == 1
    state = dataclasses.replace(pipeline_initial_state(), partner=run.partner)
    follower = model.cds.slave.attractor
    state, _ = pipeline_step(model, state, float(trial.t[0]), trial.leader[0], follower)
    assert state.partner.movements == 1
    state, record = pipeline_step(model, state, float(trial.t[0]) - 1.0, trial.leader[0],
                                  follower)
    assert record.kalman_event == "restart" and state.partner.movements == 0


def test_evaluation_runs_each_subject_as_one_session(small_model, dataset):
    from sim.data.recordings import split_by_subject
    from sim.replay.evaluation import evaluate_trials, session_order

    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    # The first four of each subject, given in reverse: the session order is not the input's.
    trials = [tr for subject in TEST_SUBJECTS
              for tr in [tr for tr in test.trials if tr.subject == subject][:4]][::-1]
    order = session_order(trials)
    assert [trials[i].trial_id for i in order] == sorted(tr.trial_id for tr in trials)
    results = evaluate_trials(_adapting(small_model), trials)
    for subject in TEST_SUBJECTS:
        counted = [results[i].run.partner.movements for i in order
                   if trials[i].subject == subject]
        assert counted == list(range(1, len(counted) + 1))
    # Without adaptation every trial is scored as before, on its own.
    from sim.replay.evaluation import evaluate_trial

    plain = _adapting(small_model, None)
    results = evaluate_trials(plain, trials)
    assert all(evaluate_trial(plain, trial).json == result.json
               for trial, result in zip(trials[:3], results, strict=False))


def test_a_bundle_keeps_its_partner_prior_and_one_from_before_it_does_not_adapt(small_model,
                                                                               tmp_path):
    import json

    from dynamics.modelfile import HEADER_KEY, read_model
    from intent.bundle import load_handover_model, save_handover_model

    model = _adapting(small_model, 4.0)
    header, stored = read_model(save_handover_model(tmp_path / "model.npz", model),
                                {"handover-model"})
    assert load_handover_model(tmp_path / "model.npz").recognizer.partner_prior == 4.0
    del header["recognizer"]["partner_prior"]
    path = tmp_path / "older.npz"
    np.savez(path, **{HEADER_KEY: np.array(json.dumps(header))}, **stored)
    assert load_handover_model(path).recognizer.partner_prior is None


def test_a_dataset_replay_carries_the_partner_from_one_trial_to_the_next(small_model, dataset):
    from sim.data.recordings import split_by_subject
    from sim.replay.session import replay_partner_session

    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    trials = [tr for tr in test.trials if tr.subject == TEST_SUBJECTS[1]][:3]
    segments = replay_partner_session(_adapting(small_model), list(reversed(trials)), sim=False)
    assert [s["trial_id"] for s in segments] == [tr.trial_id for tr in trials]
    assert [s["partner_movements"] for s in segments] == [0, 1, 2]
    plain = replay_partner_session(_adapting(small_model, None), trials, sim=False)
    assert [s["partner_movements"] for s in plain] == [0, 0, 0]
