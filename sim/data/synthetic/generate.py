"""Generate the synthetic human-human handover/place dataset in the trial layout.

One trial: the leader's right wrist rests on the table, reaches either to the handover point or
to the top of the tower, and rests again; for a handover the follower's right wrist starts after
a reaction delay and meets the leader's hand at the exchange in synchrony, for a placement it
stays near rest with postural sway. Everything is sampled at 120 Hz, then passed through the
capture artefacts of :mod:`sim.data.synthetic.artefacts`. The ground truth (onsets, arrivals,
delays, clean end points, corrupted samples) is written to ``truth.csv`` beside the manifest.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sim.data.folds import contiguous_folds, write_dataset_folds
from sim.data.recordings import Trial, write_dataset
from sim.data.synthetic.artefacts import (
    ARTEFACT_PARAMETERS,
    add_gaps,
    add_ghost,
    add_jitter,
    kept_frames,
    swap_labels,
)
from sim.data.synthetic.motion import drift, reach
from sim.data.synthetic.scene import SCENE_PARAMETERS, Dyad, sample_dyad

__all__ = ["RATE_HZ", "TRIAL_PARAMETERS", "TruthRow", "synthesize_trial", "synthesize_dataset",
           "write_synthetic_dataset", "dyad_names", "GENERATOR_VERSION"]

RATE_HZ = 120.0
GENERATOR_VERSION = "1"
#: Per-trial distributions; documented in ``datasets/hhi/README.md``.
TRIAL_PARAMETERS = {
    "rest_before_s": (0.4, 0.8),
    "rest_after_s": (0.4, 0.7),
    "duration_trial_sd_log": 0.12,
    "place_duration_factor": (1.08, 0.04),
    "duration_limits_s": (0.6, 1.8),
    "peak_fraction_handover": (0.46, 0.04),
    "peak_fraction_place": (0.41, 0.04),
    "peak_fraction_follower": (0.45, 0.05),
    "bow_up_m": (0.05, 0.02),
    "bow_side_sd_m": 0.015,
    "follower_bow_up_m": (0.03, 0.015),
    "rest_scatter_sd_m": 0.015,
    "handover_scatter_sd_m": (0.025, 0.02, 0.025),
    "place_scatter_sd_m": 0.008,
    "follower_meet_scatter_sd_m": 0.01,
    "reaction_delay_s": (0.30, 0.08),
    "reaction_delay_limits_s": (0.12, 0.6),
    "follower_arrival_lag_s": (0.12, 0.06),
    "sway_sd_m": 0.0015,
    "sway_time_constant_s": 0.8,
    "follower_place_sway_sd_m": 0.004,
}
TRUTH_COLUMNS = ("trial_id", "leader_onset_t", "leader_arrival_t", "follower_onset_t",
                 "follower_arrival_t", "reaction_delay_s", "leader_end_x", "leader_end_y",
                 "leader_end_z", "outlier_samples")


@dataclass(frozen=True, eq=False)
class TruthRow:
    """What the generator knows about one trial (times in s on the trial's clock, m)."""

    trial_id: str
    leader_onset_t: float
    leader_arrival_t: float
    follower_onset_t: float
    follower_arrival_t: float
    leader_end: np.ndarray
    outlier_samples: int

    def csv_line(self) -> str:
        """The row of ``truth.csv`` (NaN as an empty cell)."""
        def cell(value: float, decimals: int) -> str:
            return "" if np.isnan(value) else f"{value:.{decimals}f}"
        delay = self.follower_onset_t - self.leader_onset_t
        cells = [self.trial_id, cell(self.leader_onset_t, 4), cell(self.leader_arrival_t, 4),
                 cell(self.follower_onset_t, 4), cell(self.follower_arrival_t, 4),
                 cell(delay, 4), *(cell(v, 5) for v in self.leader_end),
                 str(self.outlier_samples)]
        return ",".join(cells)


def dyad_names(n_dyads: int) -> list[str]:
    """The subject names of ``n_dyads`` dyads, in the order generated: ``dyad01``, ..."""
    return [f"dyad{index:02d}" for index in range(1, n_dyads + 1)]


def _normal(rng: np.random.Generator, key: str) -> float:
    mean, sd = TRIAL_PARAMETERS[key]
    return float(rng.normal(mean, sd))


def _peak_fraction(rng: np.random.Generator, key: str) -> float:
    return float(np.clip(_normal(rng, key), 0.3, 0.6))


def synthesize_trial(rng: np.random.Generator, dyad: Dyad, label: str, trial_id: str,
                     clock_offset: float) -> tuple[Trial, TruthRow]:
    """One trial of ``dyad`` performing ``label``.

    Parameters
    ----------
    rng : numpy.random.Generator
    dyad : Dyad
    label : {"handover", "place"}
    trial_id : str
    clock_offset : float
        Time (s) of the trial's first sample on the session clock.

    Returns
    -------
    Trial
        With capture artefacts.
    TruthRow
        The clean facts.
    """
    low, high = TRIAL_PARAMETERS["duration_limits_s"]
    duration = dyad.duration_s * np.exp(rng.normal(0.0, TRIAL_PARAMETERS["duration_trial_sd_log"]))
    if label == "place":
        duration *= _normal(rng, "place_duration_factor")
    duration = float(np.clip(duration, low, high))
    rest_before = float(rng.uniform(*TRIAL_PARAMETERS["rest_before_s"]))
    leader_start = dyad.leader_rest + rng.normal(0.0, TRIAL_PARAMETERS["rest_scatter_sd_m"], 3)
    follower_start = dyad.follower_rest + rng.normal(0.0, TRIAL_PARAMETERS["rest_scatter_sd_m"],
                                                     3)
    if label == "handover":
        exchange = dyad.handover_point + rng.normal(
            0.0, TRIAL_PARAMETERS["handover_scatter_sd_m"])
        leader_end = exchange - np.array([0.0, dyad.grip_offset, 0.0])
        peak = _peak_fraction(rng, "peak_fraction_handover")
    else:
        placed = dyad.place_point + rng.normal(0.0, TRIAL_PARAMETERS["place_scatter_sd_m"], 3)
        leader_end = placed + dyad.place_wrist_offset
        peak = _peak_fraction(rng, "peak_fraction_place")
    bow_up = max(_normal(rng, "bow_up_m"), 0.0)
    bow_side = dyad.lateral_bias_m + rng.normal(0.0, TRIAL_PARAMETERS["bow_side_sd_m"])
    onset = clock_offset + rest_before
    arrival = onset + duration
    follower_onset = follower_arrival = np.nan
    if label == "handover":
        delay = float(np.clip(_normal(rng, "reaction_delay_s"),
                              *TRIAL_PARAMETERS["reaction_delay_limits_s"]))
        follower_onset = onset + delay
        follower_arrival = max(arrival + _normal(rng, "follower_arrival_lag_s"),
                               follower_onset + 0.6)
        # The follower's hand goes where the leader's hand actually goes: the coupling.
        follower_end = (leader_end + np.array([0.0, 2.0 * dyad.grip_offset, 0.0])
                        + rng.normal(0.0, TRIAL_PARAMETERS["follower_meet_scatter_sd_m"], 3))
    end_time = max(arrival, np.nan_to_num(follower_arrival, nan=arrival))
    n_steps = int(np.ceil((end_time + rng.uniform(*TRIAL_PARAMETERS["rest_after_s"])
                           - clock_offset) * RATE_HZ))
    t = clock_offset + np.arange(n_steps) / RATE_HZ
    sway = TRIAL_PARAMETERS["sway_sd_m"], TRIAL_PARAMETERS["sway_time_constant_s"]
    leader = reach(t, leader_start, leader_end, onset, duration, peak, bow_up, bow_side)
    leader += drift(rng, t, *sway)
    if label == "handover":
        follower = reach(t, follower_start, follower_end, follower_onset,
                         follower_arrival - follower_onset,
                         _peak_fraction(rng, "peak_fraction_follower"),
                         max(_normal(rng, "follower_bow_up_m"), 0.0),
                         rng.normal(0.0, TRIAL_PARAMETERS["bow_side_sd_m"]))
        follower += drift(rng, t, *sway)
    else:
        follower = follower_start + drift(rng, t, TRIAL_PARAMETERS["follower_place_sway_sd_m"],
                                          sway[1])
    leader, follower = add_jitter(rng, leader), add_jitter(rng, follower)
    n_outliers = 0
    if label == "handover":
        exchange_index = int(np.searchsorted(t, arrival))
        leader, follower, swapped = swap_labels(rng, leader, follower, exchange_index)
        n_outliers += 2 * swapped
    leader, ghosts = add_ghost(rng, leader)
    n_outliers += ghosts
    follower, ghosts = add_ghost(rng, follower)
    n_outliers += ghosts
    leader, follower = add_gaps(rng, leader), add_gaps(rng, follower)
    keep = kept_frames(rng, n_steps)
    trial = Trial(trial_id, label, dyad.name, t[keep], leader[keep], follower[keep])
    truth = TruthRow(trial_id, onset, arrival, follower_onset, follower_arrival, leader_end,
                     n_outliers)
    return trial, truth


def synthesize_dataset(seed: int, n_dyads: int = 8, trials_per_label: int = 6,
                       on_dyad: Callable[[str], None] | None = None
                       ) -> tuple[list[Trial], list[TruthRow], dict]:
    """The whole dataset, deterministically from ``seed``.

    Parameters
    ----------
    seed : int
        Seeds ``numpy.random.default_rng``; dyads use independent child streams.
    n_dyads : int
        Number of dyads (subjects), at least 1.
    trials_per_label : int
        Handover trials and place trials per dyad, at least 1; their order is shuffled.
    on_dyad : callable, optional
        Called with each dyad's name once its trials are done (progress reporting).

    Returns
    -------
    trials : list of Trial
    truth : list of TruthRow
    metadata : dict
        For ``dataset.json``: rate, frame, source, licence, generator parameters.
    """
    if n_dyads < 1 or trials_per_label < 1:
        raise ValueError(f"need n_dyads >= 1 and trials_per_label >= 1, got {n_dyads}, "
                         f"{trials_per_label}")
    streams = np.random.SeedSequence(seed).spawn(n_dyads)
    trials, truth = [], []
    for name, stream in zip(dyad_names(n_dyads), streams, strict=True):
        rng = np.random.default_rng(stream)
        dyad = sample_dyad(rng, name)
        labels = rng.permutation(["handover"] * trials_per_label + ["place"] * trials_per_label)
        clock = float(rng.uniform(5.0, 60.0))
        for number, label in enumerate(labels, start=1):
            trial, row = synthesize_trial(rng, dyad, str(label), f"{dyad.name}_t{number:02d}",
                                          round(clock, 4))
            trials.append(trial)
            truth.append(row)
            clock = trial.t[-1] + rng.uniform(3.0, 6.0)
        if on_dyad is not None:
            on_dyad(dyad.name)
    metadata = {
        "rate_hz": RATE_HZ,
        "frame": {"name": "dyad", "origin": "floor under the table centre",
                  "axes": "z up, +y from the leader toward the follower, +x to the leader's right"},
        "source": f"synthetic: resonance dataset synth --seed {seed} --dyads {n_dyads}",
        "licence": "MIT (generated by motor-resonance)",
        "generator": {"name": "sim.data.synthetic", "version": GENERATOR_VERSION, "seed": seed,
                      "n_dyads": n_dyads, "trials_per_label_per_dyad": trials_per_label,
                      "scene": SCENE_PARAMETERS, "trial": TRIAL_PARAMETERS,
                      "artefacts": ARTEFACT_PARAMETERS},
        "truth": "truth.csv",
    }
    return trials, truth, metadata


def write_synthetic_dataset(out: Path | str, seed: int, n_dyads: int = 8,
                            trials_per_label: int = 6,
                            on_dyad: Callable[[str], None] | None = None,
                            folds: int | None = None) -> Path:
    """Generate and write the dataset (trial layout plus ``truth.csv``) to ``out``; with
    ``folds``, also its ``folds.csv``: that many runs of consecutive dyads
    (:func:`sim.data.folds.contiguous_folds`, checked before anything is generated).

    Returns
    -------
    Path
        ``out``.
    """
    split = None if folds is None else contiguous_folds(dyad_names(n_dyads), folds)
    trials, truth, metadata = synthesize_dataset(seed, n_dyads, trials_per_label, on_dyad)
    out = write_dataset(out, trials, metadata)
    lines = [",".join(TRUTH_COLUMNS), *(row.csv_line() for row in truth)]
    (out / "truth.csv").write_text("\n".join(lines) + "\n", encoding="utf-8")
    if split is not None:
        write_dataset_folds(out, split)
    return out

