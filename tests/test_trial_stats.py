"""Dataset analysis helpers: gap bridging, outlier removal, motion segmentation."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.ndimage import uniform_filter1d

from dynamics.errors import DataError
from sim.data.stats import clean_positions, segment_trial, speed
from sim.data.synthetic.motion import reach

T = np.arange(240) / 120.0


def test_segmentation_finds_onset_arrival_and_peak_of_a_minimum_jerk_reach():
    path = reach(T, np.zeros(3), np.array([0.0, 0.4, 0.2]), 0.5, 1.0, 0.5, 0.0, 0.0)
    segment, _, _ = segment_trial(T, path)
    # The speed crosses 5% of its peak ~0.11 s after the true onset / before the true arrival.
    assert 0.5 < segment.onset_t < 0.65 and 1.35 < segment.arrival_t < 1.5
    assert segment.peak_speed == pytest.approx(1.875 * np.hypot(0.4, 0.2), rel=0.02)
    np.testing.assert_allclose(segment.end_point, [0.0, 0.4, 0.2], atol=0.01)


def test_cleaning_bridges_gaps_and_removes_a_swap_but_keeps_the_input():
    path = reach(T, np.zeros(3), np.array([0.0, 0.4, 0.0]), 0.5, 1.0, 0.5, 0.0, 0.0)
    corrupted = path.copy()
    corrupted[60:70] = np.nan
    corrupted[150:153] += 0.12
    cleaned, n_outliers = clean_positions(T, corrupted)
    assert n_outliers == 3 and np.isfinite(cleaned).all()
    # The running median lags a little during fast motion: within 1.5 cm at the outliers.
    np.testing.assert_allclose(cleaned[150:153], path[150:153], atol=0.015)
    np.testing.assert_allclose(np.delete(cleaned, [150, 151, 152], axis=0),
                               np.delete(path, [150, 151, 152], axis=0), atol=0.005)
    assert np.isnan(corrupted[60:70]).all()


@pytest.mark.parametrize("gap_s", [0.04, 0.1, 0.3])
def test_absent_rows_do_not_speed_up_the_motion(gap_s):
    """Rows absent mid-reach (non-uniform times, which the trial layout allows): windows
    counted in samples smoothed across the gap, and a 0.8 m/s reach read 2-6 m/s, refused by
    every reader as lengths 10 times too large."""
    path = reach(T, np.zeros(3), np.array([0.0, 0.4, 0.2]), 0.5, 1.0, 0.5, 0.0, 0.0)
    kept = (T < 0.9) | (T >= 0.9 + gap_s)
    whole, _, _ = segment_trial(T, path)
    gapped, cleaned, n_outliers = segment_trial(T[kept], path[kept])
    # Bridged linearly, the gap moves at its mean speed, at most the peak's.
    assert 0.9 * whole.peak_speed < gapped.peak_speed < 1.02 * whole.peak_speed
    assert n_outliers == 0 and cleaned.shape == (kept.sum(), 3)
    assert gapped.onset_t == pytest.approx(whole.onset_t, abs=0.02)
    assert gapped.arrival_t == pytest.approx(whole.arrival_t, abs=0.02)
    # Uniform times: the windows in samples, as before, to the bit.
    np.testing.assert_array_equal(speed(T, path), np.linalg.norm(np.gradient(
        uniform_filter1d(path, 5, axis=0, mode="nearest"), T, axis=0), axis=1))


@pytest.mark.parametrize("rate", [60.0, 240.0, 360.0])
def test_a_swap_as_long_at_another_rate_is_removed_as_at_120_hz(rate):
    """The windows were counted in samples: a 42 ms marker swap, 5 samples at 120 Hz and
    removed, was 10 at 240 Hz, outlived the running median and was taken for the main motion
    (an "onset" 0.8 s early at 4.6 m/s; found by a reviewer). They span the same time now."""
    segments = {}
    for hz in (120.0, rate):
        t = np.arange(int(2 * hz)) / hz
        path = reach(t, np.zeros(3), np.array([0.0, 0.4, 0.2]), 0.5, 1.0, 0.5, 0.0, 0.0)
        swapped = (t >= 0.2) & (t < 0.2 + 5 / 120 - 1e-9)
        path[swapped] += [0.12, 0.0, 0.0]
        segments[hz], _, n_outliers = segment_trial(t, path)
        assert n_outliers == swapped.sum()
    ours, reference = segments[rate], segments[120.0]
    assert ours.onset_t == pytest.approx(reference.onset_t, abs=0.02)
    assert ours.arrival_t == pytest.approx(reference.arrival_t, abs=0.02)
    assert ours.peak_speed == pytest.approx(reference.peak_speed, rel=0.03)


def test_too_few_samples_to_analyse():
    positions = np.full((240, 3), np.nan)
    positions[3] = 0.0
    with pytest.raises(DataError, match=r"1 valid sample: a motion needs at least 2"):
        clean_positions(T, positions)


def test_stats_of_placements_by_one_subject_leave_out_the_class_mean_accuracy(tmp_path,
                                                                              capsys):
    """A valid dataset whose placements are all one subject's was refused by `dataset stats`
    (`error: no place trial outside subject dyad01`, exit 2, naming no file): its
    leave-one-subject-out accuracy cannot be computed and is now left out, as with one
    subject."""
    import json

    from sim.cli import main
    from sim.commands.demo import SHIPPED_DATASET
    from sim.data.recordings import read_dataset, write_dataset

    dataset = read_dataset(SHIPPED_DATASET)
    keep = [tr for tr in dataset.trials if tr.subject in ("dyad01", "dyad02", "dyad03")
            and (tr.label == "handover" or tr.subject == "dyad01")]
    write_dataset(tmp_path / "one_placer", keep, dataset.metadata)
    assert main(["dataset", "stats", str(tmp_path / "one_placer")]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["labels"]["place"]["trials"] == 6
    assert "nearest_class_mean_accuracy" not in stats
    write_dataset(tmp_path / "two_placers", keep + [tr for tr in dataset.trials
                                                    if tr.trial_id == "dyad02_t01"])
    assert main(["dataset", "stats", str(tmp_path / "two_placers")]) == 0
    assert "nearest_class_mean_accuracy" in json.loads(capsys.readouterr().out)


def test_end_point_spread_is_null_not_zero_without_two_trials_of_a_subject(tmp_path):
    """One trial per subject and label was reported as an end-point sd of [0, 0, 0] (perfect
    repeatability); a subject's single trial no longer counts as a spread of 0."""
    from sim.commands.demo import SHIPPED_DATASET
    from sim.data.recordings import Dataset, read_dataset
    from sim.data.stats import dataset_statistics

    dataset = read_dataset(SHIPPED_DATASET)
    firsts = {}
    for trial in dataset.trials:
        firsts.setdefault((trial.subject, trial.label), trial)
    stats = dataset_statistics(Dataset(tuple(firsts.values()), dataset.metadata))
    for label in ("handover", "place"):
        assert stats["labels"][label]["end_point_sd_m"] is None
        assert stats["labels"][label]["end_point_mean_distance_m"] is None
    # Two trials of dyad01 beside singles: the spread is dyad01's alone, singles not diluting.
    pair = [t for t in dataset.trials if t.subject == "dyad01" and t.label == "place"][:2]
    mixed = Dataset(tuple(pair) + tuple(t for t in firsts.values() if t.subject != "dyad01"),
                    dataset.metadata)
    ends = np.array([segment_trial(t.t, t.leader)[0].end_point for t in pair])
    # Two points: offsets of +-d/2 from their mean, squares summed over N - S = 2 - 1.
    expected = np.abs(ends[0] - ends[1]) / np.sqrt(2)
    place = dataset_statistics(mixed)["labels"]["place"]
    np.testing.assert_allclose(place["end_point_sd_m"], expected, rtol=1e-9)
    assert place["end_point_mean_distance_m"] == pytest.approx(
        np.linalg.norm(ends[0] - ends[1]) / np.sqrt(2), rel=1e-9)


def _reaches_around(rng, n_subjects, trials_per_subject, sd_m):
    """Trials of ``n_subjects`` subjects (handovers; cycling through ``trials_per_subject``
    trials each), each a 0.6 s minimum-jerk reach from the subject's rest to the subject's
    own end point plus an offset ~ N(0, sd_m**2) per axis (m)."""
    from sim.data.recordings import Trial

    t = np.arange(240) / 120.0
    trials = []
    for s in range(n_subjects):
        rest = np.array([0.0, 0.0, 0.8]) + rng.normal(0.0, 0.05, 3)
        centre = rest + np.array([0.05, 0.45, 0.2]) + rng.normal(0.0, 0.05, 3)
        for k in range(trials_per_subject[s % len(trials_per_subject)]):
            end = centre + rng.normal(0.0, sd_m, 3)
            trials.append(Trial(f"s{s:03d}_t{k}", "handover", f"s{s:03d}", t,
                                reach(t, rest, end, 0.5, 0.6, 0.5, 0.0, 0.0)))
    return trials


def test_the_within_subject_spread_is_not_biased_low_by_the_subjects_own_means(rng):
    """The pooled end-point sd divided the squared offsets from each subject's mean by the
    number of end points, not by that less the number of subjects whose means were taken
    from them: with two trials a subject it came out 0.71 of the true sd (0.020 m here:
    0.0142), as did the mean distance (the 3-D mean distance from the true mean of a normal
    scatter of sd 0.020 m is 0.020 sqrt(8 / pi) = 0.0319 m: 0.0226). Both are now corrected:
    over 600 subjects, with two trials each and mixed with three, the sd over the three axes
    within 7 % of the truth (4 standard errors), each axis within 15 %, the mean distance
    within 7 %. A single trial's sd (durations, peak speeds, delays) was 0: it is None."""
    from sim.data.recordings import Dataset
    from sim.data.stats import dataset_statistics, within_subject_spread

    sd = 0.020
    for counts in ((2,), (2, 3)):
        stats = dataset_statistics(Dataset(tuple(_reaches_around(rng, 600, counts, sd))))
        handover = stats["labels"]["handover"]
        per_axis = np.array(handover["end_point_sd_m"])
        assert np.sqrt(np.mean(per_axis ** 2)) == pytest.approx(sd, rel=0.07), counts
        np.testing.assert_allclose(per_axis, sd, rtol=0.15)
        assert handover["end_point_mean_distance_m"] == pytest.approx(sd * np.sqrt(8 / np.pi),
                                                                       rel=0.07), counts
        assert handover["duration_s"][1] is not None
    # Exact on known points: offsets +-1 and (-1, 0, 1) about their means, 5 - 2 = 3 dof.
    spread_sd, distance = within_subject_spread([[[1.0], [3.0]], [[0.0], [1.0], [2.0]],
                                                 [[7.0]]])
    np.testing.assert_allclose(spread_sd, [np.sqrt(4.0 / 3.0)])
    assert distance == pytest.approx((2 * np.sqrt(2.0) + 2 * np.sqrt(1.5)) / 5)
    assert within_subject_spread([[[1.0, 2.0]], [[3.0, 4.0]]]) is None
    one = dataset_statistics(Dataset(tuple(_reaches_around(rng, 1, (1,), sd))))
    assert [one["labels"]["handover"][key][1] for key in ("duration_s", "peak_speed_m_s")] \
        == [None, None]


def test_stats_of_a_single_trial_print_null_spreads(capsys):
    """The shipped KTH sample, one handover: its duration, peak speed and reaction delay were
    printed with an sd of 0.0, which reads as perfect repeatability; it is null, as its
    end-point spread already was."""
    import json
    from pathlib import Path

    from sim.cli import main

    kth = Path(__file__).resolve().parents[1] / "datasets" / "kth-sample"
    assert main(["dataset", "stats", str(kth)]) == 0
    handover = json.loads(capsys.readouterr().out)["labels"]["handover"]
    for key in ("duration_s", "peak_speed_m_s", "reaction_delay_s"):
        assert handover[key][0] is not None and handover[key][1] is None, key
    assert handover["end_point_sd_m"] is None and handover["end_point_mean_distance_m"] is None
