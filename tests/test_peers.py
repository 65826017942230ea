"""sim.replay.peers and sim.replay.compare: each peer on a synthetic case whose answer is known,
the ProMP likelihood against scipy, the stopping rules and the side-by-side summary."""

import numpy as np
import pytest
from scipy.stats import multivariate_normal

from intent.kalman import KalmanConfig
from intent.training import harmonic_mean
from sim.data.recordings import Trial
from sim.data.stats import segment_wrist
from sim.replay.compare import summarise_methods
from sim.replay.evaluation import FRACTIONS
from sim.replay.peers import (
    PeerOptions,
    ProMPRecognizer,
    TEASERRecognizer,
    TwoReadouts,
    _promp_log_likelihood,
    choose_thresholds,
    fit_peers,
    forced_accuracy,
    leader_series,
    threshold_decision,
)

KALMAN = KalmanConfig(accel_sd=3.0, measurement_sd=0.0005)
MOVING_SPEED = 0.1
#: Handovers reach forward and up, placements forward and down: told apart from the start.
TARGETS = {"handover": np.array([0.0, 0.35, 0.25]), "place": np.array([0.05, 0.25, -0.02])}


def _reach(rng, label, subject, k):
    """A minimum-jerk reach of about 0.9 s from a rest that depends on the subject, 0.5 s of
    rest before and after, 120 Hz, 0.5 mm marker noise."""
    duration = rng.uniform(0.8, 1.0)
    t = np.arange(int((duration + 1.0) * 120)) / 120.0
    s = np.clip((t - 0.5) / duration, 0.0, 1.0)[:, None]
    start = np.array([0.1, -0.3, 0.8]) + 0.02 * subject * np.array([1.0, 0.0, 0.0])
    path = start + (10 * s**3 - 15 * s**4 + 6 * s**5) * (
        TARGETS[label] + rng.normal(0.0, 0.01, 3))
    return Trial(f"s{subject}_{label}_{k}", label, f"s{subject}", t,
                 path + rng.normal(0.0, 0.0005, path.shape))


@pytest.fixture(scope="module")
def reaches():
    rng = np.random.default_rng(4)
    trials = [_reach(rng, label, subject, k) for subject in range(4)
              for label in ("handover", "place") for k in range(4)]
    train = [tr for tr in trials if tr.subject != "s3"]
    test = [tr for tr in trials if tr.subject == "s3"]
    return train, test


def _series_and_durations(trials):
    series = [leader_series(KALMAN, MOVING_SPEED, tr.t, tr.leader) for tr in trials]
    segments = [segment_wrist(tr)[0] for tr in trials]
    durations = [g.arrival_t - s.t[s.onset] for s, g in zip(series, segments, strict=True)]
    return series, segments, durations


def _stop(trial, segment, fraction):
    span = segment.arrival_t - segment.onset_t
    return min(int(np.searchsorted(trial.t, segment.onset_t + fraction * span)),
               trial.t.size - 1)


def _check_recogniser(peer, test):
    series, segments, _ = _series_and_durations(test)
    for trial, s, segment in zip(test, series, segments, strict=True):
        assert s.onset is not None
        for fraction in (0.6, 1.0):
            assert peer.forced(s, _stop(trial, segment, fraction)) == trial.label
        decision, k = peer.decide(s)
        assert decision == trial.label and s.onset <= k < trial.t.size


def test_interaction_promps_tell_the_reaches_apart(reaches):
    train, test = reaches
    series, _, durations = _series_and_durations(train)
    promp = ProMPRecognizer(n_weights_per_dim=6, noise_m=0.01).fit(
        series, [tr.label for tr in train], durations)
    _check_recogniser(promp, test)
    # Before the movement begins there is no evidence: a tie, which is a placement.
    s = leader_series(KALMAN, MOVING_SPEED, test[0].t, test[0].leader)
    assert promp.score(s, s.onset - 1) == 0.0 and promp.forced(s, 0) == "place"


def test_fit_peers_tunes_the_promps_on_inner_folds_only(reaches):
    train, test = reaches
    segments = [segment_wrist(tr)[0] for tr in train]
    options = PeerOptions(promp_weights=(4, 6), promp_frames=("origin",),
                          promp_noises_m=(0.01, 0.02), inner_folds=3, peers=("promp",))
    peers, summary = fit_peers(train, segments, KALMAN, MOVING_SPEED, options,
                               np.random.default_rng(0))
    assert set(peers) == {"promp"}
    assert len(summary["promp"]["candidates"]) == 4
    inner = summary["promp"]["inner_folds"]
    assert sorted(s for fold in inner for s in fold) == ["s0", "s1", "s2"]
    # Each readout is the candidate best at its own figure on the inner folds.
    candidates = summary["promp"]["candidates"]
    assert summary["promp"]["chosen"]["inner_hm"] == max(c["inner_hm"] for c in candidates)
    assert summary["promp"]["forced"]["inner_forced_accuracy"] == max(
        c["inner_forced_accuracy"] for c in candidates)
    forcer = peers["promp"].forcer
    assert (forcer.n_weights_per_dim, forcer.noise_m) == (
        summary["promp"]["forced"]["n_weights_per_dim"], summary["promp"]["forced"]["noise_m"])
    _check_recogniser(peers["promp"], test)


def test_fit_peers_without_inner_folds_that_hold_both_actions(reaches):
    """Placements of one training subject only: an inner fold holding it out has none to
    train the place ProMP on (``evaluate`` and ``cv`` ended on a traceback). The ProMPs take
    the first candidate and the default thresholds, as with a single training subject."""
    train, test = reaches
    train = [tr for tr in train if tr.label == "handover" or tr.subject == "s0"]
    segments = [segment_wrist(tr)[0] for tr in train]
    options = PeerOptions(promp_weights=(4, 6), promp_frames=("origin",),
                          promp_noises_m=(0.01, 0.02), inner_folds=3, peers=("promp",))
    peers, summary = fit_peers(train, segments, KALMAN, MOVING_SPEED, options,
                               np.random.default_rng(0))
    assert summary["promp"]["inner_folds"] == [] and summary["promp"]["candidates"] == []
    assert summary["promp"]["chosen"]["n_weights_per_dim"] == 4
    _check_recogniser(peers["promp"], test)


def test_teaser_tells_the_reaches_apart(reaches):
    train, test = reaches
    series, _, durations = _series_and_durations(train)
    teaser = TEASERRecognizer(n_points=3, n_kernels=168, random_state=0).fit(
        series, [tr.label for tr in train], durations)
    assert teaser.classification_points_[0] == 9
    assert teaser.classification_points_[-1] == teaser.n_timepoints_
    _check_recogniser(teaser, test)


@pytest.mark.parametrize("held_from", [None, (2, 4, 6), (0, 0, 0)])
def test_the_promp_likelihood_is_the_gaussian_of_the_trajectory_distribution(rng, held_from):
    """Every prefix, noise level and candidate against the dense Gaussian: a basis that
    changes to the end; candidates whose phase is held at 1 from different observations on
    (their motion over, the likelihood read through ``x = H w`` from the last of them); and
    every row the same from the start."""
    n_candidates, n, B = 3, 6, 4
    Phi = rng.random((n_candidates, n, B))
    for a, k in enumerate(held_from or ()):
        Phi[a, k:] = Phi[a, -1]
    Y = rng.normal(size=(n, 3))
    mean = rng.normal(size=(3, B))
    W = rng.normal(size=(3 * B, 3 * B))
    cov = W @ W.T / 10
    variances = np.array([0.2, 0.5])
    lengths = [n, 2, n - 1]
    got = _promp_log_likelihood(Phi, Y, mean, cov, variances, lengths)
    assert got.shape == (2, 3, n_candidates)
    for i, variance in enumerate(variances):
        for j, m in enumerate(lengths):
            for a in range(n_candidates):
                A = np.kron(np.eye(3), Phi[a, :m])
                want = multivariate_normal(A @ mean.ravel(), A @ cov @ A.T + variance * np.eye(
                    3 * m)).logpdf(Y[:m].T.ravel())
                assert got[i, j, a] == pytest.approx(want, rel=1e-9)


def test_threshold_decisions_and_their_choice():
    scores = np.array([0.5, 3.0, -1.0, 12.0])
    assert threshold_decision(scores, 10.0, -2.0) == ("handover", 3)
    assert threshold_decision(scores, 2.0, -2.0) == ("handover", 1)
    assert threshold_decision(scores, 20.0, -0.5) == ("place", 2)
    # Undecided at the end is a placement, whatever the last score.
    assert threshold_decision(np.array([1.0, 4.5]), 5.0, -5.0) == ("place", 1)
    # Placements that drift to +3 nats before falling: only thresholds above 3 keep them safe.
    fractions = np.linspace(0.1, 1.0, 10)
    place = np.array([1, 2, 3, 0, -3, -6, -9, -12, -15, -18], dtype=float)
    handover = np.array([1, 2, 5, 10, 20, 40, 80, 160, 320, 640], dtype=float)
    sequences = [("place", place, fractions), ("handover", handover, fractions)]
    upper, lower, hm = choose_thresholds(sequences, alpha=0.0)
    # The placement is decided as soon as its score reaches 0 (at 40 %), the handover at 5.
    assert upper == 5.0 and lower == 0.0
    assert hm == pytest.approx(harmonic_mean(1.0, np.mean([0.4, 0.3])))


def test_forced_accuracy_reads_the_last_score_by_each_fraction():
    # Scores at 25 %, 45 % and 65 % of the motion: before 25 % nothing is known (place).
    fractions = np.array([0.25, 0.45, 0.65])
    handover = ("handover", np.array([-1.0, 2.0, 3.0]), fractions)
    place = ("place", np.array([1.0, 0.0, -4.0]), fractions)
    # The handover is right from 50 % on (6 of 10 fractions); the placement at 10 and 20 %
    # (nothing seen), wrong at 30 and 40 % (+1), right from 50 % (0 is a tie: place): 8 of 10.
    assert forced_accuracy([handover]) == pytest.approx(0.6)
    assert forced_accuracy([place]) == pytest.approx(0.8)
    assert forced_accuracy([handover, place]) == pytest.approx(0.7)


def test_two_readouts_decide_with_one_recogniser_and_force_with_the_other():
    class Fixed:
        def __init__(self, answer):
            self.answer = answer

        def decide(self, series):
            return self.answer, 7

        def forced(self, series, stop):
            return self.answer

    peer = TwoReadouts(Fixed("handover"), Fixed("place"))
    assert peer.decide(None) == ("handover", 7) and peer.forced(None, 3) == "place"


def test_the_side_by_side_summary(capsys):
    from sim.commands.evaluate import print_methods

    def record(label, ours, fraction, forced):
        return {"label": label, "methods": {
            "ours": {"forced": {str(f): forced for f in FRACTIONS}, "decision": ours,
                     "decision_fraction": fraction},
            "nearest_end_point": {"forced": {str(f): forced for f in FRACTIONS},
                                  "decision": None, "decision_fraction": None}}}

    records = [record("handover", "handover", 0.4, "handover"),
               record("place", "place", 0.6, "handover"),
               record("place", "handover", 1.4, "place")]
    summary = summarise_methods(records)
    ours = summary["ours"]
    assert ours["accuracy"] == pytest.approx(2 / 3)
    assert ours["false_handover_rate"] == 0.5 and ours["missed_handover_rate"] == 0.0
    assert ours["decision_fraction_median"] == 0.6
    # Earliness clips the late decision to the whole motion: mean of 0.4, 0.6, 1.0.
    assert ours["hm"] == pytest.approx(harmonic_mean(2 / 3, 2 / 3))
    assert ours["accuracy_by_fraction"]["0.5"] == pytest.approx(2 / 3)
    assert ours["false_handover_rate_by_fraction"]["1.0"] == 0.5
    baseline = summary["nearest_end_point"]
    assert baseline["accuracy"] is None and baseline["hm"] is None
    # A decision before the onset (from the hand at rest, as the peers take a third of the
    # shipped dataset's, or a recording cut to the motion, as KTH's) clips to 0: the count
    # says how many, and how many were right, and evaluate prints both.
    assert ours["decided_before_onset"] == 0 and baseline["decided_before_onset"] is None
    assert ours["decided_before_onset_correct"] == 0
    cut = summarise_methods([record("handover", "handover", -0.2, "handover"),
                             record("place", "handover", -0.1, "place"),
                             record("place", "place", 0.5, "place")])
    assert cut["ours"]["decided_before_onset"] == 2
    assert cut["ours"]["decided_before_onset_correct"] == 1
    assert cut["ours"]["hm"] == pytest.approx(harmonic_mean(2 / 3, 0.5 / 3))  # of 0, 0, 0.5
    print_methods(cut)
    assert capsys.readouterr().out.splitlines()[4] == (
        "note: ours decided 2 of 3 trials before the motion's onset (1 right), from the hand at "
        "rest or a recording cut to the motion: its HM counts each as a decision at 0 % of the "
        "motion")
    assert baseline["accuracy_by_fraction"]["0.1"] == pytest.approx(2 / 3)
    assert harmonic_mean(1.0, 0.0) == 1.0 and harmonic_mean(0.0, 1.0) == 0.0
