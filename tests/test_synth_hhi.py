"""The synthetic human-human dataset: reproducibility, physical plausibility, early ambiguity."""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
import pytest

from sim.cli import main
from sim.data.recordings import LABELS, dataset_hash, read_dataset
from sim.data.stats import nearest_class_mean_accuracy, segment_trial
from sim.data.synthetic.generate import synthesize_dataset
from sim.data.synthetic.motion import progress, reach

SHIPPED = Path(__file__).resolve().parents[1] / "datasets" / "hhi"


@pytest.fixture(scope="module")
def shipped():
    return read_dataset(SHIPPED)


@pytest.fixture(scope="module")
def truth():
    with (SHIPPED / "truth.csv").open(newline="") as handle:
        return {row["trial_id"]: row for row in csv.DictReader(handle)}


def test_regenerating_with_the_shipped_seed_reproduces_it_byte_for_byte(tmp_path):
    assert main(["dataset", "synth", str(tmp_path / "hhi"), "--seed", "7", "--dyads", "8"]) == 0
    assert dataset_hash(tmp_path / "hhi") == dataset_hash(SHIPPED)
    assert (tmp_path / "hhi" / "truth.csv").read_bytes() == (SHIPPED / "truth.csv").read_bytes()


def test_a_folder_holding_a_dataset_is_replaced_only_when_asked(tmp_path, capsys):
    out = tmp_path / "hhi"
    small = ["dataset", "synth", str(out), "--dyads", "1", "--trials-per-label", "1"]
    assert main(["dataset", "synth", str(out), "--dyads", "2", "--trials-per-label", "1"]) == 0
    (out / "folds.csv").write_text("subject,fold\ndyad01,1\ndyad02,2\n")
    before = dataset_hash(out)
    assert main(small) == 2
    assert "already holds a dataset; --overwrite replaces it" in capsys.readouterr().err
    assert dataset_hash(out) == before
    assert main([*small, "--overwrite"]) == 0
    assert "removed 2 trial files" in capsys.readouterr().err
    assert sorted(p.name for p in (out / "trials").iterdir()) == ["dyad01_t01.csv",
                                                                   "dyad01_t02.csv"]
    assert len(read_dataset(out)) == 2 and (out / "folds.csv").is_file()


def test_synth_writes_folds_of_consecutive_dyads_when_asked(tmp_path, capsys):
    out = tmp_path / "hhi"
    base = ["dataset", "synth", str(out), "--dyads", "5", "--trials-per-label", "1"]
    assert main([*base, "--folds", "6"]) == 2
    assert capsys.readouterr().err.strip().endswith("--folds 6: need 2 to 5 folds (one per "
                                                    "subject at most)")
    assert not out.exists()  # refused before anything was generated
    assert main([*base, "--folds", "2"]) == 0
    assert (out / "folds.csv").read_text() == (
        "subject,fold\ndyad01,1\ndyad02,1\ndyad03,1\ndyad04,2\ndyad05,2\n")
    capsys.readouterr()
    # Fewer dyads over it without --folds: the kept file names a dyad that is gone.
    fewer = ["dataset", "synth", str(out), "--dyads", "4", "--trials-per-label", "1"]
    assert main([*fewer, "--overwrite"]) == 0
    assert "warning: the kept folds.csv no longer fits the new dyads" in capsys.readouterr().err
    assert main([*fewer, "--overwrite", "--folds", "2"]) == 0
    assert "warning" not in capsys.readouterr().err


def test_a_count_that_is_not_one_or_more_is_named(tmp_path, capsys):
    # Once "invalid positive_count value: '0'", the name of a function.
    with pytest.raises(SystemExit) as exited:
        main(["dataset", "synth", str(tmp_path / "x"), "--dyads", "0"])
    assert exited.value.code == 2
    assert capsys.readouterr().err.strip().splitlines()[-1] == (
        "resonance dataset synth: error: argument --dyads: need at least 1, got 0 (see "
        "resonance dataset synth --help)")


def test_other_seeds_give_other_data():
    first, _, _ = synthesize_dataset(1, n_dyads=1, trials_per_label=1)
    second, _, _ = synthesize_dataset(2, n_dyads=1, trials_per_label=1)
    again, _, _ = synthesize_dataset(1, n_dyads=1, trials_per_label=1)
    assert not np.allclose(first[0].leader[:10], second[0].leader[:10], equal_nan=True)
    np.testing.assert_array_equal(first[0].leader, again[0].leader)


def test_size_and_balance(shipped):
    assert len(shipped.subjects) >= 6
    assert len(shipped.with_label("handover")) >= 36 and len(shipped.with_label("place")) >= 36
    size = sum(path.stat().st_size for path in SHIPPED.rglob("*") if path.is_file())
    assert size < 4_000_000
    assert shipped.metadata["rate_hz"] == 120.0 and shipped.metadata["generator"]["seed"] == 7


def test_speed_profile_is_minimum_jerk_when_symmetric_and_skewed_otherwise():
    tau = np.linspace(0.0, 1.0, 101)
    np.testing.assert_allclose(progress(tau, 0.0, 1.0, 0.5), 10 * tau**3 - 15 * tau**4
                               + 6 * tau**5, atol=1e-12)
    t = np.linspace(0.0, 1.0, 1001)
    for peak in (0.35, 0.5):
        speed = np.gradient(progress(t, 0.0, 1.0, peak), t)
        assert abs(t[np.argmax(speed)] - peak) < 0.01
    path = reach(t, np.zeros(3), np.array([0.0, 0.4, 0.0]), 0.0, 1.0, 0.5, 0.05, 0.0)
    np.testing.assert_allclose(path[[0, -1]], [[0, 0, 0], [0, 0.4, 0]], atol=1e-12)
    assert 0.045 < path[:, 2].max() < 0.051


def test_timing_matches_the_documented_human_figures(shipped, truth):
    durations = {"handover": [], "place": []}
    delays = []
    for trial in shipped.trials:
        row = truth[trial.trial_id]
        onset, arrival = float(row["leader_onset_t"]), float(row["leader_arrival_t"])
        durations[trial.label].append(arrival - onset)
        # A rest before the onset and after the arrival, so that onset detection is meaningful.
        assert onset - trial.t[0] >= 0.39 and trial.t[-1] - arrival >= 0.39
        if trial.label == "handover":
            delays.append(float(row["reaction_delay_s"]))
            assert abs(float(row["follower_arrival_t"]) - arrival) < 0.35
    for values in durations.values():
        assert 0.85 < np.mean(values) < 1.2 and 0.05 < np.std(values) < 0.3
    assert 0.2 < np.mean(delays) < 0.45 and min(delays) > 0.1
    # The speed-threshold segmentation agrees with the generator's ground truth.
    errors = [segment_trial(trial.t, trial.leader)[0].onset_t
              - float(truth[trial.trial_id]["leader_onset_t"]) for trial in shipped.trials]
    assert np.median(np.abs(errors)) < 0.05


def test_geometry_handover_midway_and_tower_toward_leader_and_lower(shipped, truth):
    ends = {label: np.array([[float(truth[t.trial_id][f"leader_end_{axis}"]) for axis in "xyz"]
                             for t in shipped.with_label(label)]) for label in LABELS}
    handover, place = ends["handover"].mean(axis=0), ends["place"].mean(axis=0)
    assert abs(handover[1]) < 0.1
    assert place[1] < handover[1] - 0.03 and place[2] < handover[2] - 0.05
    assert ends["place"].std(axis=0).max() < ends["handover"].std(axis=0).max()
    for trial in shipped.with_label("handover"):
        gap = np.linalg.norm(trial.leader - trial.follower, axis=1)
        assert np.nanmin(gap) < 0.2
    for trial in shipped.with_label("place"):
        resting = trial.follower - np.nanmedian(trial.follower, axis=0)
        assert np.nanpercentile(np.linalg.norm(resting, axis=1), 95) < 0.03


def test_capture_artefacts_are_present_but_rare(shipped, truth):
    samples = sum(trial.n_steps for trial in shipped.trials)
    missing = sum(int(np.isnan(trial.leader).any(axis=1).sum()) for trial in shipped.trials)
    assert 0.005 < missing / samples < 0.08
    outliers = sum(int(row["outlier_samples"]) for row in truth.values())
    assert 0 < outliers < 0.005 * samples
    jitter = np.concatenate([np.diff(trial.leader[:20], 2, axis=0) for trial in shipped.trials])
    assert 0.0003 < np.nanstd(jitter) < 0.003


def test_early_motion_is_ambiguous_but_the_end_is_not(shipped):
    assert nearest_class_mean_accuracy(shipped, 0.2) < 0.9
    assert nearest_class_mean_accuracy(shipped, 0.2, relative=False) < 0.9
    assert nearest_class_mean_accuracy(shipped, 1.0, relative=False) > 0.95
