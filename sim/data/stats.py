"""Descriptive statistics of recordings: motion segmentation, speeds, end points, capture quality,
and the early-ambiguity check (how well a nearest-class-mean classifier separates handover from
place on the first part of each motion).

These are analysis helpers for datasets, not the run-time recognizer: gaps are bridged by linear
interpolation and isolated outliers removed with a running median, here only, never at load time.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import median_filter, uniform_filter1d

from dynamics.errors import DataError
from sim.data.recordings import LABELS, Dataset, Trial

__all__ = [
    "clean_positions",
    "speed",
    "detect_motion",
    "MotionSegment",
    "segment_trial",
    "segment_wrist",
    "early_window_features",
    "nearest_class_mean_accuracy",
    "leave_one_subject_out_has_both_labels",
    "within_subject_spread",
    "dataset_statistics",
]

#: Onset and arrival: the speed crosses this fraction of its peak (with a floor in m/s).
THRESHOLD_FRACTION = 0.05
THRESHOLD_FLOOR_M_S = 0.02
#: A sample further than this (m) from the running median of its neighbours is an outlier.
OUTLIER_DISTANCE_M = 0.02
#: The running median's and the speed's smoothing windows (s): 11 and 5 samples at 120 Hz,
#: at another rate the fewest samples, odd, that span as long. Counted in
#: samples, a 42 ms marker swap at 240 Hz (10 samples) outlived the median and was taken for
#: the main motion (a 4.6 m/s "onset" 0.8 s before the reach; found by a reviewer).
MEDIAN_WINDOW_S = 11 / 120
SMOOTHING_WINDOW_S = 5 / 120


#: Times are uniform enough for windows counted in samples when no step is shorter than
#: ``MIN_STEP_FRACTION`` or longer than ``MAX_STEP_FRACTION`` of the median step (times written
#: to 0.1 ms jitter by 1.2 % at 120 Hz; a single dropped frame doubles a step); else they run
#: on a uniform grid: a trial with rows absent (counted in samples, a 5-sample smoothing
#: across a 0.3 s gap made a 0.85 m/s reach read 6.4 m/s) or a doubled frame (a 0.1 ms step
#: read 44 m/s). A single dropped frame is left to the sample windows: the shipped dataset
#: has 48, and the grid moved its figures (a peak by up to 20 %: dyad07_t06 0.57 against
#: 0.47 m/s), measured so far with them.
MIN_STEP_FRACTION = 0.5
MAX_STEP_FRACTION = 2.5
#: The uniform grid has at most this many points (a day at 120 Hz would be 10 million):
#: beyond, its step is coarser than the median step.
MAX_GRID_POINTS = 1_000_000


def _uniform_grid(t: np.ndarray) -> np.ndarray | None:
    """A uniform grid ``(m,)`` (s) over ``t (n_steps,)``'s span at its median step (coarser
    beyond :data:`MAX_GRID_POINTS`), or None when ``t``'s steps are uniform enough
    (:data:`MIN_STEP_FRACTION`, :data:`MAX_STEP_FRACTION`)."""
    steps = np.diff(t)
    if steps.size == 0:
        return None
    step = float(np.median(steps))
    if steps.min() >= MIN_STEP_FRACTION * step and steps.max() <= MAX_STEP_FRACTION * step:
        return None
    points = min(int((t[-1] - t[0]) / step) + 1, max(MAX_GRID_POINTS, t.size))
    return np.linspace(t[0], t[-1], max(points, 2))


def _window(t: np.ndarray, seconds: float) -> int:
    """The fewest samples, odd, of ``t``'s median step that span ``seconds`` (at least 1)."""
    steps = np.diff(t)
    if steps.size == 0 or not np.median(steps) > 0.0:
        return 1
    # To a tenth of a sample: 11 at 120 Hz whose times jitter, not 13.
    half = np.ceil((seconds / float(np.median(steps)) - 1.0) / 2.0 - 0.05)
    return int(2 * max(half, 0.0) + 1)


def _on_grid(t: np.ndarray, grid: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values (len(t), k)`` at the times ``grid``, linearly interpolated."""
    return np.column_stack([np.interp(grid, t, values[:, k]) for k in range(values.shape[1])])


def clean_positions(t: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, int]:
    """Bridge NaN gaps linearly in time and replace outliers by the running median (over
    :data:`MEDIAN_WINDOW_S`, on a uniform grid where the times are not uniform).

    Parameters
    ----------
    t : ndarray, shape (n_steps,)
        Times (s).
    positions : ndarray, shape (n_steps, 3)
        Positions (m), NaN where missing.

    Returns
    -------
    positions : ndarray, shape (n_steps, 3)
        Finite positions (m).
    n_outliers : int
        Samples further than ``OUTLIER_DISTANCE_M`` from the running median.

    Raises
    ------
    DataError
        Fewer than two valid samples.
    """
    valid = ~np.isnan(positions).any(axis=1)
    if valid.sum() < 2:
        n_valid = int(valid.sum())
        raise DataError(f"{n_valid} valid sample{'' if n_valid == 1 else 's'}: a motion needs "
                        f"at least 2")
    filled = np.column_stack([np.interp(t, t[valid], positions[valid, axis])
                              for axis in range(3)])
    grid = _uniform_grid(t)
    window = _window(t, MEDIAN_WINDOW_S)
    if grid is None:
        median = median_filter(filled, size=(window, 1), mode="nearest")
    else:
        median = _on_grid(grid, t, median_filter(_on_grid(t, grid, filled),
                                                 size=(window, 1), mode="nearest"))
    outliers = np.linalg.norm(filled - median, axis=1) > OUTLIER_DISTANCE_M
    filled[outliers] = median[outliers]
    return filled, int(np.count_nonzero(outliers & valid))


def speed(t: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """Speed (m/s) from finite positions: central differences of a path smoothed over
    :data:`SMOOTHING_WINDOW_S` (on a uniform grid where the times are not uniform,
    :func:`_uniform_grid`).

    Parameters
    ----------
    t : ndarray, shape (n_steps,)
    positions : ndarray, shape (n_steps, 3)
        Finite positions (m), e.g. from :func:`clean_positions`.

    Returns
    -------
    ndarray, shape (n_steps,)
    """
    grid = _uniform_grid(t)
    window = _window(t, SMOOTHING_WINDOW_S)
    if grid is None:
        smoothed = uniform_filter1d(positions, window, axis=0, mode="nearest")
        return np.linalg.norm(np.gradient(smoothed, t, axis=0), axis=1)
    smoothed = uniform_filter1d(_on_grid(t, grid, positions), window, axis=0, mode="nearest")
    speeds = np.linalg.norm(np.gradient(smoothed, grid, axis=0), axis=1)
    return np.interp(t, grid, speeds)


def detect_motion(t: np.ndarray, speeds: np.ndarray) -> tuple[int, int]:
    """Onset and arrival of the main motion: where the speed last rises above, and then first
    falls below, the threshold around its peak.

    Parameters
    ----------
    t : ndarray, shape (n_steps,)
        Times (s).
    speeds : ndarray, shape (n_steps,)
        Speeds (m/s).

    Returns
    -------
    (int, int)
        Sample indices of the onset and the arrival.
    """
    peak = int(np.argmax(speeds))
    threshold = max(THRESHOLD_FRACTION * speeds[peak], THRESHOLD_FLOOR_M_S)
    below = speeds < threshold
    before = np.flatnonzero(below[:peak])
    after = np.flatnonzero(below[peak:])
    onset = int(before[-1]) + 1 if before.size else 0
    arrival = peak + int(after[0]) if after.size else t.size - 1
    return onset, arrival


@dataclass(frozen=True, eq=False)
class MotionSegment:
    """The main motion of one wrist in one trial.

    Parameters
    ----------
    onset_t, arrival_t : float
        Times (s) on the trial's clock.
    peak_speed : float
        Largest speed (m/s) between them.
    end_point : ndarray, shape (3,)
        Position (m) at the arrival.
    """

    onset_t: float
    arrival_t: float
    peak_speed: float
    end_point: np.ndarray


def segment_trial(t: np.ndarray, positions: np.ndarray) -> tuple[MotionSegment, np.ndarray, int]:
    """Clean one wrist's track and find its main motion.

    Returns
    -------
    segment : MotionSegment
        Onset and arrival times (s), peak speed (m/s), end point ``(3,)`` (m).
    cleaned : ndarray, shape (n_steps, 3)
        The cleaned positions (m).
    n_outliers : int
    """
    cleaned, n_outliers = clean_positions(t, positions)
    speeds = speed(t, cleaned)
    onset, arrival = detect_motion(t, speeds)
    segment = MotionSegment(float(t[onset]), float(t[arrival]),
                            float(speeds[onset:arrival + 1].max()), cleaned[arrival].copy())
    return segment, cleaned, n_outliers


def segment_wrist(trial: Trial, wrist: str = "leader") -> tuple[MotionSegment, np.ndarray, int]:
    """:func:`segment_trial` of one wrist (``"leader"`` or ``"follower"``) of a trial.

    Raises
    ------
    DataError
        Naming the trial's file and the wrist when its track is too short to segment.
    """
    try:
        return segment_trial(trial.t, getattr(trial, wrist))
    except DataError as error:
        raise DataError(error.reason, trial.where, field=wrist) from None


def early_window_features(trial: Trial, fraction: float, n_points: int = 10,
                          relative: bool = True) -> np.ndarray:
    """The leader's path over the first ``fraction`` of its motion, resampled in time.

    Parameters
    ----------
    trial : Trial
    fraction : float
        Part of the motion (from onset to arrival, in time) in (0, 1].
    n_points : int
        Samples taken evenly in time from the onset to ``onset + fraction * duration``.
    relative : bool
        Subtract the position at the onset (the displacement, independent of where the hand
        rests); otherwise world positions.

    Returns
    -------
    ndarray, shape (3 * n_points,)
        Positions (m), flattened point by point.
    """
    segment, cleaned, _ = segment_wrist(trial)
    end = segment.onset_t + fraction * (segment.arrival_t - segment.onset_t)
    times = segment.onset_t + (end - segment.onset_t) * np.arange(1, n_points + 1) / n_points
    path = np.column_stack([np.interp(times, trial.t, cleaned[:, axis]) for axis in range(3)])
    if relative:
        path -= np.array([np.interp(segment.onset_t, trial.t, cleaned[:, axis])
                          for axis in range(3)])
    return path.reshape(-1)


def leave_one_subject_out_has_both_labels(dataset: Dataset) -> bool:
    """Whether every subject's complement holds trials of both labels (what
    :func:`nearest_class_mean_accuracy` needs): each label performed by two subjects or more."""
    return all(len({trial.subject for trial in dataset.with_label(label)}) > 1
               for label in LABELS)


def nearest_class_mean_accuracy(dataset: Dataset, fraction: float, relative: bool = True
                                ) -> float:
    """Leave-one-subject-out accuracy of a nearest-class-mean classifier (Euclidean) on
    :func:`early_window_features`.

    For each subject, the class means come from the other subjects' trials only.

    Returns
    -------
    float
        Fraction of trials classified correctly, in [0, 1].

    Raises
    ------
    DataError
        Fewer than two subjects, or a held-out subject whose complement lacks a label.
    """
    if len(dataset.subjects) < 2:
        raise DataError("leave-one-subject-out needs at least 2 subjects")
    features = np.array([early_window_features(trial, fraction, relative=relative)
                         for trial in dataset.trials])
    labels = np.array([trial.label for trial in dataset.trials])
    subjects = np.array([trial.subject for trial in dataset.trials])
    correct = 0
    for subject in dataset.subjects:
        train = subjects != subject
        means = []
        for label in LABELS:
            members = train & (labels == label)
            if not members.any():
                raise DataError(f"no {label} trial outside subject {subject}")
            means.append(features[members].mean(axis=0))
        test = ~train
        distances = np.linalg.norm(features[test][:, None, :] - np.array(means)[None], axis=2)
        correct += int(np.count_nonzero(np.array(LABELS)[distances.argmin(axis=1)]
                                        == labels[test]))
    return correct / len(dataset.trials)


def _mean_sd(values) -> list[float | None]:
    """``[mean, sd]`` of ``values`` (sd with Bessel's correction); the sd is None for a single
    value: one trial shows no spread, and 0 would read as perfect repeatability."""
    values = np.asarray(values, dtype=np.float64)
    return [float(values.mean()), float(values.std(ddof=1)) if values.size > 1 else None]


def within_subject_spread(groups) -> tuple[np.ndarray, float] | None:
    """The spread of points around their own group's mean, pooled over the groups (a
    subject's end points of one label, say).

    With ``n_s`` points in group ``s``, ``N`` in all over ``S`` groups of two points or more
    (a group of one has no spread and is left out), and ``r_si = x_si - mean_s`` the offsets
    from each group's mean:

    - the pooled per-axis sd ``sqrt(sum_s sum_i r_si**2 / (N - S))``: each group's mean takes
      one degree of freedom (Bessel's correction; dividing by ``N`` gives ``sqrt(1/2)`` of
      the sd with two points a group);
    - the mean distance from the group's true mean, ``mean_si ||r_si|| sqrt(n_s / (n_s -
      1))``: an offset from the group's own mean has ``(n_s - 1) / n_s`` of the variance of
      one from the true mean, so the distances to the own mean fall short by the square root
      of that (0.71 with two points, 0.91 with six); rescaled, the mean is unbiased for
      normally scattered points.

    Parameters
    ----------
    groups : iterable of array_like, each shape (n_s, n_dims)
        Points (m).

    Returns
    -------
    (ndarray (n_dims,), float) or None
        The pooled sd per axis and the mean distance (m); None when no group has two points.
    """
    sums, distances, n_points, n_groups = 0.0, [], 0, 0
    for points in groups:
        points = np.asarray(points, dtype=np.float64)
        n = points.shape[0]
        if n < 2:
            continue
        offsets = points - points.mean(axis=0)
        sums = sums + np.sum(offsets ** 2, axis=0)
        distances.append(np.linalg.norm(offsets, axis=1) * np.sqrt(n / (n - 1)))
        n_points, n_groups = n_points + n, n_groups + 1
    if n_groups == 0:
        return None
    return np.sqrt(sums / (n_points - n_groups)), float(np.concatenate(distances).mean())


def dataset_statistics(dataset: Dataset) -> dict:
    """Per-label statistics of a dataset, JSON-compatible.

    Per label: trial count; leader motion duration (s), peak speed (m/s) as ``[mean, sd]``
    (the sd None, not 0, for a single trial: one shows no spread); end-point spread (m): the
    per-axis sd around each subject's mean end point, pooled over the subjects with two trials
    of the label or more, and the mean distance from it (:func:`within_subject_spread`: both
    corrected for the subject's mean being estimated from the same trials; None, not 0, when
    no subject has two); follower reaction delay (follower onset minus leader onset, s) where a
    follower moved. Overall: subjects, samples, fraction of missing samples, outlier fraction.

    Returns
    -------
    dict
    """
    stats: dict = {"subjects": len(dataset.subjects), "trials": len(dataset.trials),
                   "labels": {}}
    n_samples = n_missing = n_outliers = 0
    for label in LABELS:
        durations, peaks, delays = [], [], []
        trials = dataset.with_label(label)
        ends: dict[str, list] = {}
        for trial in trials:
            leader, _, outliers = segment_wrist(trial)
            durations.append(leader.arrival_t - leader.onset_t)
            peaks.append(leader.peak_speed)
            ends.setdefault(trial.subject, []).append(leader.end_point)
            tracks = [trial.leader] if trial.follower is None else [trial.leader, trial.follower]
            n_outliers += outliers
            n_samples += sum(track.shape[0] for track in tracks)
            n_missing += sum(int(np.isnan(track).any(axis=1).sum()) for track in tracks)
            if trial.follower is not None:
                follower, _, outliers = segment_wrist(trial, "follower")
                n_outliers += outliers
                if follower.peak_speed > 0.2:
                    delays.append(follower.onset_t - leader.onset_t)
        if not trials:
            continue
        spread = within_subject_spread(ends.values())
        stats["labels"][label] = {
            "trials": len(trials),
            "duration_s": _mean_sd(durations),
            "peak_speed_m_s": _mean_sd(peaks),
            "end_point_sd_m": None if spread is None else spread[0].tolist(),
            "end_point_mean_distance_m": None if spread is None else spread[1],
            "reaction_delay_s": _mean_sd(delays) if delays else None,
        }
    stats["samples"] = n_samples
    stats["missing_fraction"] = n_missing / n_samples
    stats["outlier_fraction"] = n_outliers / n_samples
    return stats
