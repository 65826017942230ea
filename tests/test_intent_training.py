"""intent.training: the same model whichever executor runs the fits; calibration folds that
see nothing of their held-out subjects."""

import dataclasses

import numpy as np
import pytest

from dynamics.errors import DataError
from intent.training import (
    InlineExecutor,
    SmoothedTrack,
    TrainingOptions,
    _start_calibration_fits,
    choose_coupling_gain,
    receding_handovers,
    train_handover_model,
)
from sim.commands.demo import SHIPPED_DATASET
from sim.commands.workers import worker_pool
from sim.data.recordings import read_dataset

# K by BIC (one candidate: the path, not the choice, is under test), two calibration folds.
SMALL = TrainingOptions(bic_candidates=(2,), coupling_components=2, calibration_folds=2)


def _model_arrays(model) -> dict:
    """Every learned number of a bundle, by name."""
    arrays = {}
    for name, ds in (("leader_handover", model.leader_handover.ds),
                     ("leader_place", model.leader_place.ds), ("follower", model.cds.slave)):
        for field in ("priors", "means", "covariances", "A", "velocity_covariances",
                      "attractor"):
            arrays[f"{name}/{field}"] = getattr(ds, field)
    for field in ("priors", "means", "covariances"):
        arrays[f"coupling/{field}"] = getattr(model.coupling_gmm, field)
    for config in (model.kalman, model.recognizer, model.gate):
        for field in config.__dataclass_fields__:
            arrays[f"{type(config).__name__}/{field}"] = np.asarray(getattr(config, field))
    arrays["alpha"] = np.asarray(model.cds.alpha)
    return arrays


@pytest.fixture(scope="module")
def subset():
    dataset = read_dataset(SHIPPED_DATASET)
    return [tr for tr in dataset.trials if tr.subject in ("dyad01", "dyad05")]


def test_a_process_pool_trains_the_same_model_bit_for_bit(subset):
    inline, summary = train_handover_model(subset, np.random.default_rng(4), SMALL)
    with worker_pool(2) as pool:
        pooled, _ = train_handover_model(subset, np.random.default_rng(4), SMALL,
                                         executor=pool)
    expected, actual = _model_arrays(inline), _model_arrays(pooled)
    assert expected.keys() == actual.keys()
    for name, value in expected.items():
        np.testing.assert_array_equal(actual[name], value, err_msg=name)
    # BIC chose K among the candidates, and every stage was timed.
    assert {m["K"] for m in summary["models"].values()} == {2}
    assert list(summary["stages_s"]) == [
        "Kalman noise model", "filtering and RTS smoothing", "DS models: K by BIC",
        "coupling GMM", "SEDS fits", "coupling gain", "calibration on held-out subjects"]
    assert sum(summary["stages_s"].values()) <= summary["total_s"]


def _moved(trial, rng):
    """The trial with its wrists' motions 1.6 times as large about where they start and 2 mm
    of extra marker noise: another partner, as far as every setting is concerned."""
    def move(track):
        if track is None:
            return None
        start = track[np.flatnonzero(np.all(np.isfinite(track), axis=1))[0]]
        return start + 1.6 * (track - start) + rng.normal(0.0, 0.002, track.shape)
    return dataclasses.replace(trial, leader=move(trial.leader), follower=move(trial.follower))


def test_a_calibration_fold_sees_nothing_of_its_held_out_subjects(subset):
    # Change dyad05's recordings beyond recognition: the calibration fold that holds dyad05
    # out must come out the same in every setting (Kalman noise model, moving speed, onset
    # reference, K, reaches, the refitted leader DS), and the fold that trains on it must not.
    rng = np.random.default_rng(3)
    moved = [_moved(tr, rng) if tr.subject == "dyad05" else tr for tr in subset]
    options = dataclasses.replace(SMALL, bic_candidates=(2, 3))
    folds = {name: {fold.subjects: fold for fold in _start_calibration_fits(
                 trials, options, np.random.default_rng(4), InlineExecutor())}
             for name, trials in (("recorded", subset), ("moved", moved))}
    assert set(folds["recorded"]) == set(folds["moved"]) == {("dyad01",), ("dyad05",)}
    blind, recorded = folds["moved"][("dyad05",)], folds["recorded"][("dyad05",)]
    trained, control = folds["moved"][("dyad01",)], folds["recorded"][("dyad01",)]
    assert blind.front["kalman"] == recorded.front["kalman"]
    assert blind.front["moving_speed"] == recorded.front["moving_speed"]
    np.testing.assert_array_equal(blind.front["onset_reference"],
                                  recorded.front["onset_reference"])
    assert trained.front["moving_speed"] != control.front["moving_speed"]
    assert trained.front["kalman"]["measurement_sd"] != control.front["kalman"]["measurement_sd"]
    assert not np.array_equal(trained.front["onset_reference"], control.front["onset_reference"])
    for label in ("handover", "place"):
        a, b = blind.fits[label], recorded.fits[label]
        assert (a.n_components, a.reach_m) == (b.n_components, b.reach_m)
        np.testing.assert_array_equal(a.result()[0].means, b.result()[0].means)
        assert trained.fits[label].reach_m != control.fits[label].reach_m
    # What the fold held out is the moved subject's, through the fold's own filter.
    moved_ids = [i for i, tr in enumerate(moved) if tr.subject == "dyad05"]
    assert blind.held_out == moved_ids
    assert not np.allclose(np.nan_to_num(blind.front["held_out"][0][0]),
                           np.nan_to_num(recorded.front["held_out"][0][0]))


def test_a_coupling_gain_whose_rollout_diverges_is_no_candidate(monkeypatch):
    """Two handovers (`dataset synth --dyads 2 --trials-per-label 1`): the rollout at gain 12
    diverged, its RMSE NaN, and writing the model ended on a traceback (NaN is no JSON)."""
    import intent.training as training

    follower = np.zeros((5, 3))

    def rollouts(cds, t, positions, velocities, origin, start, gains):
        offsets = {1.0: 0.03, 2.0: 0.02, 12.0: np.inf}
        return np.stack([follower + offsets[g] for g in gains])

    monkeypatch.setattr(training, "coupled_gain_rollouts", rollouts)
    tracks = [(np.arange(5) / 120, None, None, None, follower)]
    gain, scores = choose_coupling_gain(None, tracks, gains=(1, 2, 12), tolerance_m=0.0)
    assert gain == 2.0 and scores[12.0] is None
    assert scores[2.0] == pytest.approx(0.02 * np.sqrt(3))
    with pytest.raises(DataError, match="diverges on the training handovers at every speed"):
        choose_coupling_gain(None, tracks, gains=(12,))


def test_receding_handovers_judge_where_both_wrists_are_measured():
    """A leader reaching 0.5 m away from a still follower, the follower not seen until the
    motion's middle: the smoothed tracks' distance at the onset was NaN and ``NaN > x``
    false, so the trial passed; a reach toward the follower is not flagged."""
    from sim.data.recordings import Trial

    t = np.arange(100) / 100.0
    away = np.c_[np.zeros(100), -0.5 * t, np.ones(100)]
    follower = np.tile([0.0, 0.6, 1.0], (100, 1))
    follower[:50] = np.nan
    track = SmoothedTrack(t, away, np.gradient(away, t, axis=0), 0, 99)
    receding = Trial("away", "handover", "s1", t, away, follower)
    toward = Trial("toward", "handover", "s1", t, away[::-1].copy(), follower)
    back = SmoothedTrack(t, away[::-1].copy(), np.gradient(away[::-1], t, axis=0), 0, 99)
    (record,) = receding_handovers([receding, toward], [track, back])
    assert record["trial"] == "away"
    assert record["from_m"] == pytest.approx(0.6 + 0.25)
    assert record["to_m"] == pytest.approx(0.6 + 0.495)
    # Never both measured in the motion: not judged.
    unseen = Trial("unseen", "handover", "s1", t, away, np.full((100, 3), np.nan))
    assert receding_handovers([unseen], [track]) == []
