"""What one recognition decision costs: ours beside the peers, on the same held-out trials.

Ours decides at every sample of the stream: the cost of a decision is one pipeline step (the
filter, the gate, the recognizer and the coupling). The interaction ProMPs decide at every
observation of their grid (20 Hz): the time of all of a trial's prefix likelihoods (both
actions, every candidate phase, :meth:`sim.replay.peers.ProMPRecognizer.scores`) divided by
their number, what conditioning one more observation costs live. TEASER decides at each of
its prefix lengths: the time of its own prediction over the whole series (every prefix
classifier and one-class SVM) divided by the number of prefixes. Each is given per trial
(the median over the timed trials), as a multiple of ours' step, and as the share of one core
it takes at the rate it decides.

The peers are fitted on the model's training trials with fixed settings, not tuned: what a
decision costs depends on the ProMPs' basis functions (the costliest the cv's tuning chose by
default) and on TEASER's prefix classifiers, not on the thresholds or the noise.
"""

from __future__ import annotations

import time

import numpy as np

from sim.bench.pipeline import step_times_us
from sim.data.stats import segment_wrist
from sim.replay.peers import (
    PeerOptions,
    ProMPRecognizer,
    TEASERRecognizer,
    demonstrations,
    leader_series,
)

__all__ = ["PROMP_BENCH_WEIGHTS", "run_peers_benchmark"]

#: Basis functions per dimension of the timed ProMPs: the most the shipped cv chose.
PROMP_BENCH_WEIGHTS = 20
#: Frame and observation noise (m) of the timed ProMPs (neither changes the cost).
PROMP_BENCH_FRAME, PROMP_BENCH_NOISE_M = "world", 0.0025


def _promp_decision_us(recognizer: ProMPRecognizer, series) -> float | None:
    """The time (us) of one ProMP decision on ``series``, amortized over its grid (None
    without an onset)."""
    if series.onset is None:
        return None
    start = time.perf_counter_ns()
    scores, _ = recognizer.scores(series)
    return (time.perf_counter_ns() - start) / 1e3 / scores.shape[0]


def _teaser_decision_us(recognizer: TEASERRecognizer, series) -> float | None:
    """The time (us) of one TEASER decision on ``series``, amortized over its prefixes (None
    without an onset)."""
    if series.onset is None:
        return None
    X = recognizer._series(series)[None]
    start = time.perf_counter_ns()
    recognizer.teaser_.predict(X)
    return (time.perf_counter_ns() - start) / 1e3 / len(recognizer.classification_points_)


def _figures(per_trial_us, rate_hz: float, ours_us: float | None) -> dict:
    """A method's median decision cost (us) over trials, the decisions per second it makes
    and the share of one core they take, and the cost as a multiple of ours' step."""
    times = [v for v in per_trial_us if v is not None]
    median = float(np.median(times))
    return {"decision_us": median, "trials": len(times), "decisions_per_s": rate_hz,
            "core_share": median * 1e-6 * rate_hz,
            "ours_steps": None if ours_us is None else median / ours_us}


def run_peers_benchmark(model, train_trials, timed_trials, peers=("promp", "teaser"),
                        n_weights: int = PROMP_BENCH_WEIGHTS, seed: int = 0,
                        progress=None) -> dict:
    """Time ours and the ``peers`` on ``timed_trials``, the peers fitted on ``train_trials``
    (see the module docstring). Returns ``{METHOD: {"decision_us", "trials",
    "decisions_per_s", "core_share", "ours_steps"}, "settings": {...}}``."""
    report = progress or (lambda label: None)
    ours = [float(np.median(step_times_us(model, trial))) for trial in timed_trials]
    rate = float(np.median([1.0 / np.median(np.diff(tr.t)) for tr in timed_trials]))
    ours_us = float(np.median(ours))
    result = {"ours": _figures(ours, rate, None)}
    report("ours")
    segments = [segment_wrist(trial)[0] for trial in train_trials]
    series, labels, _, _, durations = demonstrations(train_trials, segments, model.kalman,
                                                     model.gate.moving_speed)
    timed = [leader_series(model.kalman, model.gate.moving_speed, tr.t, tr.leader)
             for tr in timed_trials]
    settings = {"train_trials": len(train_trials), "timed_trials": len(timed_trials)}
    if "promp" in peers:
        promp = ProMPRecognizer(n_weights, PROMP_BENCH_FRAME, PROMP_BENCH_NOISE_M).fit(
            series, labels, durations)
        result["promp"] = _figures([_promp_decision_us(promp, s) for s in timed],
                                   promp.rate_hz, ours_us)
        settings["promp"] = {"n_weights_per_dim": n_weights, "frame": PROMP_BENCH_FRAME,
                             "noise_m": PROMP_BENCH_NOISE_M}
        report("interaction ProMPs")
    if "teaser" in peers:
        options = PeerOptions()
        teaser = TEASERRecognizer(options.teaser_rate_hz, options.teaser_points,
                                  n_kernels=options.teaser_kernels,
                                  random_state=seed).fit(series, labels, durations)
        points = teaser.classification_points_
        spacing = (points[-1] - points[0]) / max(len(points) - 1, 1)
        result["teaser"] = _figures([_teaser_decision_us(teaser, s) for s in timed],
                                    teaser.rate_hz / spacing, ours_us)
        settings["teaser"] = {"prefixes": len(points), "kernels": options.teaser_kernels}
        report("TEASER")
    result["settings"] = settings
    return result
