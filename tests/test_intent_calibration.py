"""intent: the onset frame of the leader readouts, the evidence calibration, the coupling gain."""

import dataclasses

import numpy as np
import pytest
from _support import linear_seds
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dynamics.couplings import coupled_rollout
from dynamics.gmm import GMMParams
from dynamics.gmr import gmr_conditioner
from dynamics.meeting import LeaderPhase, MeetingDS
from intent.recognizer import (
    LeaderModel,
    RecognizerConfig,
    RecognizerState,
    calibrated_evidence,
    calibrated_evidence_one,
    forced_decision,
    leader_log_likelihood,
    onset_frame,
    recognizer_step,
    sprt_thresholds,
)
from intent.training import (
    TrainingOptions,
    choose_coupling_gain,
    choose_forced_readout,
    choose_stopping_rule,
    cross_fitted_evidence,
    harmonic_mean,
    held_out_forced,
    held_out_sprt,
    new_partner_risk,
    phase_calibration,
    stopping_rule_safe,
)

points = arrays(np.float64, 3, elements=st.floats(-1.0, 1.0))


@given(points, points, points, points, st.floats(0.05, 1.0))
def test_onset_frame_blends_from_the_origin_into_the_world(x, origin, reference, shift, reach):
    travelled = np.linalg.norm(x - origin)
    w = min(travelled / reach, 1.0)
    # Moving the partner (hand and origin) by c moves the reading by w c: not at all at the
    # start of the movement, fully once the hand has travelled the action's reach.
    np.testing.assert_allclose(onset_frame(x + shift, origin + shift, reference, reach),
                               onset_frame(x, origin, reference, reach) + w * shift, atol=1e-9)
    np.testing.assert_allclose(onset_frame(origin, origin, reference, reach), reference,
                               atol=1e-12)
    if travelled >= reach:
        np.testing.assert_allclose(onset_frame(x, origin, reference, reach), x, atol=1e-12)


def test_onset_frame_readout_needs_the_origin_and_ignores_where_the_partner_sits():
    ds = linear_seds(np.array([0.0, 0.3, 1.0]))
    onset = LeaderModel(ds, 1.0, onset_reference=np.array([0.15, -0.3, 0.8]), reach_m=0.4)
    world = LeaderModel(ds)
    start, velocity, seat = np.array([0.15, -0.3, 0.8]), np.array([-0.1, 0.3, 0.2]), np.array(
        [0.1, -0.05, 0.0])
    # At the start of a movement the onset-frame likelihood is the same wherever it began.
    assert leader_log_likelihood(onset, start + seat, velocity, start + seat) == pytest.approx(
        leader_log_likelihood(onset, start, velocity, start))
    assert leader_log_likelihood(world, start + seat, velocity) != pytest.approx(
        leader_log_likelihood(world, start, velocity))
    with pytest.raises(ValueError, match="needs the movement's origin"):
        leader_log_likelihood(onset, start, velocity)
    with pytest.raises(ValueError, match="reach_m must be finite and in"):
        LeaderModel(ds, 1.0, onset_reference=start)


def test_phase_calibration_centres_the_evidence_and_mutes_the_uninformative_part(rng):
    # Early in the reach (phase < 0.2) the evidence is the same for both actions; later,
    # handover evidence ~ N(3, 1) and placement evidence ~ N(-1, 1): the classes separate at
    # d = 1, so b = -1 there, however many and however long the trials of each action are.
    def trial(label, n, mean):
        phase = np.linspace(0.0, 0.8, n)
        d = np.where(phase < 0.2, rng.normal(0.0, 1.0, n), rng.normal(mean, 1.0, n))
        return label, np.clip(d, -5, 5), phase
    evidence = [trial("handover", 400, 3.0) for _ in range(3)]
    evidence += [trial("place", 80, -1.0) for _ in range(12)]
    gains, offsets = phase_calibration(evidence, clip=5.0, edges=(0.0, 0.2, 1.0))
    assert gains[1] == 1.0 and gains[0] < 0.1
    assert offsets[1] == pytest.approx(-1.0, abs=0.15)
    # A bin without both actions takes the previous bin's calibration.
    gains, offsets = phase_calibration(evidence, clip=5.0, edges=(0.0, 0.2, 0.9, 1.0))
    assert gains[2] == gains[1] and offsets[2] == offsets[1]
    # A sample on an inner edge belongs to the bin above it, as in the live recognizer.
    on_edge = [("handover", rng.normal(3.0, 1.0, 100), np.full(100, 0.2)),
               ("place", rng.normal(-1.0, 1.0, 100), np.full(100, 0.2))]
    gains, _ = phase_calibration(on_edge, clip=5.0, edges=(0.0, 0.2, 1.0))
    assert gains == (0.0, 1.0)
    symmetric = [("handover", rng.normal(2.0, 1.0, 300), np.full(300, 0.5)),
                 ("place", rng.normal(-2.0, 1.0, 300), np.full(300, 0.5))]
    assert phase_calibration(symmetric, 5.0, (0.0, 1.0))[1][0] == pytest.approx(0.0, abs=0.15)
    near = [("handover", np.full(50, 4.9) + rng.normal(0, 0.01, 50), np.full(50, 0.5)),
            ("place", np.full(50, 4.8) + rng.normal(0, 0.01, 50), np.full(50, 0.5))]
    assert abs(phase_calibration(near, 5.0, (0.0, 1.0))[1][0]) <= 4.5
    with pytest.raises(ValueError, match="does not separate"):
        phase_calibration([(label, -d, p) for label, d, p in symmetric], 5.0, (0.0, 1.0))


def test_coupling_gain_recovers_the_gain_that_generated_the_follower():
    handover, offset = np.array([0.0, 0.0, 1.0]), np.array([0.0, 0.12, 0.0])
    # Coupling: the follower's fraction of the way to the leader's hand grows with the leader's
    # progress (joint over [progress, speed, lambda, mu]; no rise).
    cov = np.diag([0.1, 0.1, 0.1, 0.1])
    cov[0, 2] = cov[2, 0] = 0.09
    coupling = gmr_conditioner(GMMParams(np.ones(1), np.array([[0.5, 0.3, 0.5, 0.0]]),
                                         cov[None]), [0, 1], [2, 3])
    mds = MeetingDS(LeaderPhase(handover), coupling, linear_seds(np.zeros(3)), offset)
    t = np.arange(240) / 120.0
    s = np.clip(t / 1.5, 0.0, 1.0)[:, None]
    origin = np.array([0.2, -0.35, 0.8])
    leader = (1 - s) * origin + s * handover
    velocities = np.gradient(leader, t, axis=0)
    generating = dataclasses.replace(mds, alpha=3.0)
    tracks = [(t, leader, velocities, origin,
               coupled_rollout(generating, t, leader, velocities, origin, start))
              for start in (np.array([-0.15, 0.35, 0.8]), np.array([-0.1, 0.4, 0.78]))]
    gain, scores = choose_coupling_gain(mds, tracks, gains=(1.0, 2.0, 3.0, 4.0))
    assert scores[3.0] == pytest.approx(0.0, abs=1e-12)
    assert gain == 3.0 and scores[1.0] > scores[2.0] > scores[3.0] < scores[4.0]
    # Within the tolerance the gentlest gain wins.
    gentle, _ = choose_coupling_gain(mds, tracks, gains=(4.0, 3.0, 2.0),
                                     tolerance_m=scores[2.0] + 1e-9)
    assert gentle == 2.0


def test_recognizer_calibrates_the_clipped_evidence_by_the_part_of_the_reach():
    config = RecognizerConfig(evidence_scale=0.5, clip=2.0, upper=3.0, lower=-3.0,
                              moving_speed=0.1, phase_reach_m=0.4, phase_edges=(0.0, 0.2, 1.0),
                              phase_gains=(0.0, 0.5), phase_offsets=(0.0, -1.0))
    state, increment = recognizer_step(config, RecognizerState(), 0.0, -11.0, moving=True,
                                       phase=0.6)
    assert increment == pytest.approx(0.5 * 0.5 * (2.0 - 1.0)) and state.n_evidence == 1
    muted, increment = recognizer_step(config, state, 0.0, -11.0, moving=True, phase=0.1)
    assert increment == 0.0 and muted is state
    raw, phase = np.array([3.0, 3.0, 0.0, -9.0]), np.array([0.1, 0.2, 1.0, 0.7])
    np.testing.assert_allclose(calibrated_evidence(config, raw, phase), [np.nan, 0.5, -0.5, -1.5])
    np.testing.assert_allclose([calibrated_evidence_one(config, r, w) for r, w in zip(
        raw, phase, strict=True)], calibrated_evidence(config, raw, phase))
    with pytest.raises(ValueError, match="phase offset"):
        dataclasses.replace(config, phase_offsets=(0.0, 2.5))
    with pytest.raises(ValueError, match="one gain and one offset per phase bin"):
        dataclasses.replace(config, phase_gains=(1.0,))
    with pytest.raises(ValueError, match="phase_edges must increase"):
        dataclasses.replace(config, phase_edges=(0.0, 0.5, 0.5))


def test_evidence_scale_is_the_fastest_that_keeps_placements_safe():
    # A placement that looks like a handover for 10 samples, then clearly is not; handovers
    # give steady evidence. Scales from 0.23 up engage on the placement; below 0.092 the
    # handovers never reach the threshold: the half-octave candidates 0.1, 0.14 and 0.2 are
    # safe and complete, and the largest (the earliest) of them is chosen.
    upper, lower = sprt_thresholds(0.01, 0.02)
    place = np.concatenate([np.full(10, 2.0), np.full(40, -1.0)])
    evidence = [("place", place)] * 3 + [("handover", np.full(50, 1.0))] * 3
    scale, chosen_lower, wait, replays = choose_stopping_rule(evidence, tau=20.0, upper=upper,
                                                              lowers=(lower,), alpha=0.01)
    assert scale == pytest.approx(0.2) and chosen_lower == lower and wait == 0.0
    assert [r["scale"] for r in replays] == pytest.approx([2 ** (k / 2) / 20 for k in range(9)])
    unsafe = held_out_sprt(evidence, 0.25, upper, lower)
    assert unsafe["false_handover"] == 1.0 and unsafe["missed_handover"] == 0.0
    # None safe: 1 / tau and Wald's threshold.
    assert choose_stopping_rule([("place", np.full(200, 1.0))], 20.0, upper, (lower, -0.5),
                                0.01)[:2] == (0.05, lower)


def test_a_shallow_place_threshold_lets_a_handover_that_starts_like_a_placement_recover():
    # Handovers: 15 samples that look like a placement, then 40 that look like a handover.
    # Placements: 5 samples of placement, 20 that look like a handover, 25 of placement.
    # With Wald's threshold (-3.9) as the floor, a handover climbs back from -min(15 s, 3.9):
    # no miss needs s >= 0.2; a placement peaks at 20 s - 5 s: safe up to 0.283, which is
    # chosen, deciding the handovers at 82 % of their samples and leaving the placements
    # undecided to the end (median 0.92). With -0.5 a handover climbs from -0.5 (no miss from
    # 0.141) but a placement peaks at 20 s - 0.5 (safe up to 0.2): 0.2 decides the handovers
    # at 75 % and the placements at their third sample (median 0.40), so it is chosen.
    upper, wald = sprt_thresholds(0.01, 0.02)
    handover = np.concatenate([np.full(15, -1.0), np.full(40, 1.0)])
    place = np.concatenate([np.full(5, -1.0), np.full(20, 1.0), np.full(25, -1.0)])
    evidence = [("handover", handover)] * 3 + [("place", place)] * 3
    deep_scale, deep_lower, _, _ = choose_stopping_rule(evidence, 20.0, upper, (wald,), 0.01)
    assert (deep_scale, deep_lower) == (pytest.approx(2 ** 2.5 / 20), wald)
    scale, lower, _, replays = choose_stopping_rule(evidence, 20.0, upper, (wald, -0.5), 0.01)
    assert (scale, lower) == (pytest.approx(0.2), -0.5)
    chosen, deep = (next(r for r in replays if r["scale"] == s and r["lower"] == v)
                    for s, v in ((scale, lower), (deep_scale, wald)))
    assert chosen["missed_handover"] == chosen["false_handover"] == 0.0
    assert chosen["median_decision"] == pytest.approx(0.403, abs=1e-3)
    assert deep["median_decision"] == pytest.approx(0.918, abs=1e-3)
    # The shallow floor is the less safe at the deep rule's scale: the placements engage.
    assert held_out_sprt(evidence, deep_scale, upper, -0.5)["false_handover"] == 1.0


def test_waiting_for_a_part_of_the_reach_keeps_an_early_lookalike_from_engaging():
    # Over one reach (phase 0 to 1 in 50 samples) a placement looks like a handover for its
    # first 10 samples (phase < 0.19), then like a placement; handovers look like one
    # throughout. Deciding at once, any scale from 0.23 engages on the placement: 0.2 is the
    # largest safe one, deciding the handovers at 46 % of their samples. Waiting until 0.2 of
    # the reach, the placement's lookalike stretch is over before anything is decided, every
    # scale is safe, and 0.8 decides the handovers as soon as the wait is over (22 %); waiting
    # only 0.1 is unsafe at that scale (the placement is still at the threshold), and 0.3
    # decides later: 0.2 and 0.8 are chosen.
    upper, wald = sprt_thresholds(0.01, 0.02)
    phase = np.linspace(0.0, 1.0, 50)
    place = np.concatenate([np.full(10, 2.0), np.full(40, -1.0)])
    evidence = [("handover", np.full(50, 1.0), phase)] * 3 + [("place", place, phase)] * 3
    assert choose_stopping_rule(evidence, 20.0, upper, (wald,), 0.01)[:3] == (
        pytest.approx(0.2), wald, 0.0)
    scale, _, wait, _ = choose_stopping_rule(evidence, 20.0, upper, (wald,), 0.01,
                                             (0.0, 0.1, 0.2, 0.3))
    assert (scale, wait) == (pytest.approx(0.8), 0.2)
    replay = held_out_sprt(evidence, 0.8, upper, wald, 0.2)
    assert replay["false_handover"] == 0.0 and replay["median_fraction"] == pytest.approx(0.22)
    assert held_out_sprt(evidence, 0.8, upper, wald, 0.1)["false_handover"] == 1.0
    with pytest.raises(ValueError, match="needs each sample's phase"):
        held_out_sprt([(label, d) for label, d, _ in evidence], 0.8, upper, wald, 0.2)


def test_the_stopping_rule_trades_a_held_out_handover_for_earliness_by_hm():
    upper, wald = sprt_thresholds(0.01, 0.02)

    def steps(*parts):
        return np.concatenate([np.full(n, value) for value, n in parts])

    # Three clear handovers; one that dips for three samples and then gives ten of +1: caught
    # at scale 0.71 (with Wald's place threshold), missed at 0.5; three weak placements,
    # declared at once with -0.5 and only after a third of the motion with Wald's threshold;
    # and one with a positive stretch that engages the robot at 0.71 with -0.5 (so that
    # candidate is unsafe).
    evidence = ([("handover", steps((1.0, 50)))] * 3
                + [("handover", steps((-1.0, 3), (1.0, 10), (-1.0, 37)))]
                + [("place", steps((-0.3, 50)))] * 3
                + [("place", steps((-1.0, 5), (1.0, 9), (-1.0, 36)))])
    replays = {(round(r["scale"], 2), r["lower"]): r
               for r in choose_stopping_rule(evidence, 2.0, upper, (wald, -0.5), 0.01,
                                             steps=2)[3]}
    assert replays[(0.71, -0.5)]["false_handover"] == 0.25
    caught, early = replays[(0.71, wald)], replays[(0.5, -0.5)]
    assert (caught["missed_handover"], early["missed_handover"]) == (0.0, 0.25)
    assert early["mean_decision"] == pytest.approx(0.11)
    assert caught["hm"] == pytest.approx(harmonic_mean(1.0, caught["mean_decision"]))
    assert early["hm"] == pytest.approx(harmonic_mean(7 / 8, 0.11))
    assert early["hm"] > caught["hm"]
    # One held-out handover missed (7 of 8 right) for decisions at a mean 11 % of the motion
    # instead of 29 %: the higher HM wins.
    assert choose_stopping_rule(evidence, 2.0, upper, (wald, -0.5), 0.01, steps=2)[:3] == (
        0.5, -0.5, 0.0)
    assert harmonic_mean(1.0, 0.0) == 1.0 and harmonic_mean(0.0, 1.0) == 0.0
    assert harmonic_mean(0.5, 0.5) == pytest.approx(0.5)


def test_a_handover_is_decided_only_once_the_wait_is_over():
    config = RecognizerConfig(evidence_scale=1.0, clip=5.0, upper=3.0, lower=-3.0,
                              moving_speed=0.1, handover_min_phase=0.4)
    state = RecognizerState()
    for phase in (0.1, 0.2, 0.3):
        state, _ = recognizer_step(config, state, 4.0, 0.0, moving=True, phase=phase)
    # S is at the threshold, but the hand has travelled less than 0.4 of the reach.
    assert state.llr == 3.0 and state.decision == "undecided"
    state, increment = recognizer_step(config, state, 4.0, 0.0, moving=True, phase=0.4)
    assert state.decision == "handover" and increment == 0.0
    # A movement that ends before the wait is over is a placement.
    early, _ = recognizer_step(config, RecognizerState(), 4.0, 0.0, moving=True, phase=0.1)
    early, _ = recognizer_step(config, early, 0.0, 0.0, moving=False, phase=0.1, truncate=True)
    assert early.decision == "place"
    with pytest.raises(ValueError, match="handover_min_phase"):
        dataclasses.replace(config, handover_min_phase=1.0)


def test_the_unbounded_evidence_sums_what_the_bounds_of_s_leave_out():
    config = RecognizerConfig(evidence_scale=0.5, clip=5.0, upper=3.0, lower=-0.5,
                              moving_speed=0.1)
    state = RecognizerState()
    raws = (-2.0, -2.0, 1.0, 7.0, -1.0)
    for raw in raws:
        state, _ = recognizer_step(config, state, raw, 0.0, moving=True, phase=0.5)
    # S is floored at -0.5 twice and climbs from there, L keeps every (clipped, scaled) sample.
    assert state.llr == pytest.approx(-0.5 + 0.5 + 2.5 - 0.5)
    assert state.total == pytest.approx(0.5 * (-2.0 - 2.0 + 1.0 + 5.0 - 1.0))
    stopped, _ = recognizer_step(config, state, 0.0, 0.0, moving=False, phase=0.5)
    assert stopped.total == state.total


@pytest.mark.parametrize("state, answers", [
    # No evidence yet: a placement, however read.
    (RecognizerState(), ("place", "place", "place")),
    # A provisional placement whose S has climbed back above 0 while L is still negative.
    (RecognizerState(llr=1.5, decision="place", total=-2.0), ("place", "handover", "place")),
    # The same with L positive: only the decision readout keeps the provisional placement.
    (RecognizerState(llr=1.5, decision="place", total=2.0), ("place", "handover", "handover")),
    # Undecided, S and L of opposite signs (S floored while L fell, then rose).
    (RecognizerState(llr=0.4, decision="undecided", total=-1.0),
     ("handover", "handover", "place")),
    # A decided handover stays one, whatever S and L say now.
    (RecognizerState(llr=-0.2, decision="handover", total=-3.0),
     ("handover", "handover", "handover")),
])
def test_each_forced_readout_reads_the_state_as_documented(state, answers):
    assert tuple(forced_decision(state, r) for r in ("decision", "bounded", "unbounded")) == (
        answers)
    assert forced_decision(state) == answers[0]
    with pytest.raises(ValueError, match="readout must be one of"):
        forced_decision(state, "sign")
    with pytest.raises(ValueError, match="forced_readout must be one of"):
        RecognizerConfig(evidence_scale=0.5, clip=5.0, upper=3.0, lower=-0.5,
                         moving_speed=0.1, forced_readout="sign")


def test_the_forced_readout_is_the_most_accurate_on_held_out_evidence():
    config = RecognizerConfig(evidence_scale=1.0, clip=5.0, upper=4.6, lower=-0.5,
                              moving_speed=0.1)
    phase = np.linspace(0.0, 1.0, 10)
    # A handover that looks like a placement for its first half: S is floored and then climbs
    # to 4.5, short of the threshold, so the decision stays a provisional placement, and L
    # comes back only to 0.
    late = ("handover", np.concatenate([np.full(5, -1.0), np.full(5, 1.0)]), phase)
    # A placement with a positive tail: S climbs above 0 from the floor, L stays below.
    tail = ("place", np.concatenate([np.full(5, -1.0), np.full(5, 0.8)]), phase)
    scores = held_out_forced([late], config)
    # Forced once 1, ..., 10 of the 10 samples are seen: S > 0 from the sixth sample on.
    assert scores["bounded"]["by_fraction"] == {
        str(round(0.1 * i, 1)): float(i >= 6) for i in range(1, 11)}
    assert (scores["decision"]["accuracy"], scores["bounded"]["accuracy"],
            scores["unbounded"]["accuracy"]) == (0.0, 0.5, 0.0)
    assert choose_forced_readout([late], config)[0] == "bounded"
    scores = held_out_forced([tail], config)
    assert (scores["decision"]["accuracy"], scores["bounded"]["accuracy"],
            scores["unbounded"]["accuracy"]) == (1.0, 0.5, 1.0)
    # A tie goes to the earlier readout: the decision, as models before the choice read it.
    assert choose_forced_readout([tail], config)[0] == "decision"
    assert choose_forced_readout([late, tail, tail], config)[0] == "decision"
    # The wait before a handover keeps S at the threshold undecided: S reads it, the
    # provisional placement does not.
    early = ("handover", np.concatenate([np.full(2, -1.0), np.full(8, 2.0)]), phase)
    waiting = dataclasses.replace(config, handover_min_phase=0.95)
    assert held_out_forced([early], waiting)["decision"]["by_fraction"]["0.9"] == 0.0
    assert held_out_forced([early], waiting)["bounded"]["by_fraction"]["0.9"] == 1.0
    assert held_out_forced([early], config)["decision"]["by_fraction"]["0.9"] == 1.0


def test_the_evidence_scale_is_chosen_on_evidence_its_calibration_never_saw(rng):
    # Three calibration folds. In folds 1 and 2 handover evidence is ~N(2, 1) and placement
    # evidence ~N(-2, 1): they separate at 0. Fold 0 is shifted by +2 (its partners' both
    # actions look more like handovers): with it the pooled offset moves well below 0, but
    # each fold must be counted with the calibration fitted to the other folds alone.
    def trials(fold, shift):
        return [(label, rng.normal(mean + shift, 1.0, 60), np.full(60, 0.5), fold)
                for label, mean in (("handover", 2.0), ("place", -2.0)) for _ in range(4)]
    evidence = trials(0, 2.0) + trials(1, 0.0) + trials(2, 0.0)
    edges = (0.0, 1.0)
    gains, offsets = phase_calibration([e[:3] for e in evidence], 5.0, edges)
    config = RecognizerConfig(evidence_scale=1.0, clip=5.0, upper=4.0, lower=-4.0,
                              moving_speed=0.1, phase_edges=edges, phase_gains=gains,
                              phase_offsets=offsets)
    counted, crossed = cross_fitted_evidence(evidence, config, TrainingOptions(phase_edges=edges))
    assert crossed and offsets[0] < -0.4
    # The folds come back in fold order, each trial's label and phases with it.
    assert [label for label, _, _ in counted] == [e[0] for e in evidence]
    for k in range(3):
        rest_gains, rest_offsets = phase_calibration([e[:3] for e in evidence if e[3] != k],
                                                     5.0, edges)
        without = dataclasses.replace(config, phase_gains=rest_gains, phase_offsets=rest_offsets)
        for (_, d, phase, fold), (_, e, counted_phase) in zip(evidence, counted, strict=True):
            if fold == k:
                np.testing.assert_allclose(e, calibrated_evidence(without, d, phase))
                assert counted_phase is phase
    # Fold 0 counted without itself is not what the pooled calibration makes of it: its
    # offset, fitted on folds 1 and 2, is about 0.
    assert phase_calibration([e[:3] for e in evidence if e[3] != 0], 5.0, edges)[1][0] == (
        pytest.approx(0.0, abs=0.3))
    assert not np.allclose(counted[0][1], calibrated_evidence(config, *evidence[0][1:3]))
    # Read with the inflations chosen without each fold, each fold and its complement come from
    # that reading: here fold 1's, in which every trial's evidence is 1 nat higher.
    shifted = [(label, d + 1.0, phase, fold) for label, d, phase, fold in evidence]
    counted, _ = cross_fitted_evidence(evidence, config, TrainingOptions(phase_edges=edges),
                                       {0: evidence, 1: shifted, 2: evidence})
    rest_gains, rest_offsets = phase_calibration([e[:3] for e in shifted if e[3] != 1], 5.0,
                                                 edges)
    fold1 = dataclasses.replace(config, phase_gains=rest_gains, phase_offsets=rest_offsets)
    np.testing.assert_allclose(counted[8][1], calibrated_evidence(fold1, *shifted[8][1:3]))
    # A single fold cannot be cross-fitted: said so, and counted as calibrated.
    single = [(label, d, phase, 0) for label, d, phase, _ in evidence]
    counted, crossed = cross_fitted_evidence(single, config, TrainingOptions(phase_edges=edges))
    assert not crossed
    np.testing.assert_allclose(counted[0][1], calibrated_evidence(config, *evidence[0][1:3]))


def test_nested_comparison_of_stopping_rule_candidates_scores_each_design_on_held_out_subjects():
    # tests/stopping_rule_candidates.py: three subjects, each with four handovers (+0.6 nats a
    # sample) and four placements (-0.3), 30 samples each. With scale 1 (the largest safe),
    # a handover is decided at its 8th sample; a placement at its 14th with Wald's threshold
    # only (-3.90 nats), at its 1st when -0.125 is offered.
    from stopping_rule_candidates import Design, nested_score

    phase = np.linspace(0.0, 1.0, 30)
    evidence = [(label, np.full(30, value), phase, (subject, (float(k), f"{subject}_{k}")))
                for subject in ("a", "b", "c") for k in range(8)
                for label, value in [("handover" if k % 2 else "place",
                                      0.6 if k % 2 else -0.3)]]
    inner = {"evidence": evidence, "edges": (0.0, 0.5, 1.0), "priors": (), "tau": 10.0,
             "upper": np.log(0.98 / 0.01), "wald": np.log(0.02 / 0.99), "alpha": 0.01}
    wald_only = nested_score([inner], Design("Wald's", (), ()))
    shallow = nested_score([inner], Design("shallow", (-0.5, -0.125), ()))
    for score in (wald_only, shallow):
        assert (score["trials"], score["false"], score["missed"]) == (24, 0, 0)
    assert wald_only["mean_decision"] == pytest.approx((8 / 30 + 14 / 30) / 2)
    assert shallow["mean_decision"] == pytest.approx((8 / 30 + 1 / 30) / 2)
    assert shallow["hm"] > wald_only["hm"]


def test_stopping_rule_backoff_lowers_the_chosen_scale_by_half_octaves_down_to_one_over_tau():
    # Every scale is safe on these clear-cut trials, so the largest, 16 / tau, is the earliest.
    phase = np.linspace(0.0, 1.0, 40)
    evidence = [(label, np.full(40, value), phase)
                for label, value in [("handover", 1.0), ("place", -1.0)] * 3]
    upper, wald = np.log(0.98 / 0.01), np.log(0.02 / 0.99)
    chosen = {b: choose_stopping_rule(evidence, 20.0, upper, (wald,), 0.01, backoff=b)
              for b in (0, 1, 2, 40)}
    assert chosen[0][0] == pytest.approx(0.8)
    assert chosen[1][0] == pytest.approx(0.8 / np.sqrt(2.0))
    assert chosen[2][0] == pytest.approx(0.4)
    assert chosen[40][0] == pytest.approx(1.0 / 20.0)
    # Only the scale moves: the threshold, the wait and the replays are the unbacked choice's.
    assert all(c[1:3] == chosen[0][1:3] and c[3] == chosen[0][3] for c in chosen.values())


def test_fused_evidence_is_cross_fitted_and_counts_nothing_in_the_first_bin():
    # tests/evidence_fusion.py: two calibration folds, a feature that tells the actions apart
    # (d: +1 on handovers, -1 on placements, with noise) and one that does not. Each fold is
    # read with fits of the other fold only: when the two folds' features point opposite ways,
    # every trial reads backwards (fits that saw a trial's own fold would read it right). The
    # first bin's samples are left out.
    from evidence_fusion import fused_evidence

    rng = np.random.default_rng(3)
    phase = np.linspace(0.0, 1.0, 50)
    edges = (0.0, 0.2, 1.0)

    def item(label, fold, sign, k):
        d = sign * (1.0 if label == "handover" else -1.0) + 0.3 * rng.standard_normal(50)
        return (label, {"d": d, "noise": rng.standard_normal(50)}, phase, fold,
                (f"s{fold}", (float(k), f"t{k}")))

    items = [item(label, fold, 1.0, k) for fold in (0, 1) for k, label in
             enumerate(["handover", "place"] * 4)]
    for names in (("d",), ("d", "noise")):
        evidence = fused_evidence(items, names, edges)
        assert [(e[0], e[3]) for e in evidence] == [(i[0], i[4]) for i in items]
        for label, e, counted_phase, _ in evidence:
            assert e.size == np.sum(phase >= 0.2) and np.all(counted_phase >= 0.2)
            assert (np.sum(e) > 0) == (label == "handover")
    flipped = [item(label, 0, 1.0, k) for k, label in enumerate(["handover", "place"] * 4)] + [
        item(label, 1, -1.0, k) for k, label in enumerate(["handover", "place"] * 4)]
    assert all((np.sum(e) > 0) != (label == "handover")
               for label, e, *_ in fused_evidence(flipped, ("d",), edges))


def test_learning_curve_subsets_are_distinct_training_subjects_of_each_fold():
    # tests/partner_learning_curve.py: per fold and k, up to `subsets` distinct k-subsets of
    # the fold's training subjects (every one when there are no more), the test side the
    # fold's held-out subjects, and k beyond the training subjects skipped.
    from types import SimpleNamespace

    from partner_learning_curve import _specs

    subjects = ("a", "b", "c", "d", "e")
    dataset = SimpleNamespace(trials=[SimpleNamespace(subject=s, trial_id=f"{s}{k}")
                                      for s in subjects for k in range(2)])
    folds = (("a",), ("b", "c"))
    specs = _specs(dataset, folds, [2, 3, 4], subsets=2)
    seen = {}
    for k, spec in specs:
        train = {tr.subject for tr in spec.train}
        assert len(train) == k and not train & set(spec.held_out)
        assert {tr.subject for tr in spec.test} == set(spec.held_out)
        assert len(spec.train) == 2 * k and spec.peers is None
        seen.setdefault((spec.index, k), []).append(frozenset(train))
    assert {key: len(v) for key, v in seen.items()} == {
        (0, 2): 2, (0, 3): 2, (0, 4): 1, (1, 2): 2, (1, 3): 1}
    assert all(len(set(v)) == len(v) for v in seen.values())


def test_the_risk_for_a_new_partner_is_a_student_t_predictive_of_their_worst_placements():
    upper = 4.0
    # Worst peaks centred on the threshold: a new partner's is as likely above it as below.
    assert new_partner_risk([("a", 2.0), ("a", 3.0), ("b", 5.0), ("c", 4.0)], upper) == (
        pytest.approx(0.5))
    # Three partners whose worst placements came within 0.5-1.5 nats of the threshold are a
    # risk that three who stayed 4-5 nats below it are not, though none of them crossed.
    near = new_partner_risk([("a", 3.5), ("b", 2.5), ("c", 3.0)], upper)
    far = new_partner_risk([("a", 0.0), ("b", -1.0), ("c", -0.5)], upper)
    assert near > 0.1 and far < 0.01
    assert new_partner_risk([("a", 1.0), ("a", 2.0), ("b", 3.0)], upper) is None
    assert new_partner_risk([(None, 1.0), (None, 2.0), (None, 3.0)], upper) is None


def test_partner_safety_keeps_the_worst_placement_further_below_the_threshold_than_counting():
    # One placement per partner: partner a's looks like a handover for 8 samples (S peaks at
    # 2 s), b's and c's never do (their peaks, -s, are their first sample's). None crosses at
    # any candidate scale up to 0.8, so counting takes 0.8. Their worst peaks 2 s, -s, -s have
    # mean 0 and a predictive spread of 2 s (Student's t, 2 degrees of freedom): a new
    # partner's risk t.sf(4.585 / 2 s) is at most 1 % (one placement each) for s <= 0.329, and
    # the largest candidate below that, 0.283, is chosen.
    upper, wald = sprt_thresholds(0.01, 0.02)
    place_a = np.concatenate([np.full(8, 0.25), np.full(42, -1.0)])
    evidence = ([("handover", np.full(50, 1.0), np.linspace(0, 1, 50), (p, 0)) for p in "abc"]
                + [("place", place_a, np.linspace(0, 1, 50), ("a", 1))]
                + [("place", np.full(50, -1.0), np.linspace(0, 1, 50), (p, 1)) for p in "bc"])
    assert choose_stopping_rule(evidence, 20.0, upper, (wald,), 0.01)[0] == pytest.approx(0.8)
    scale, lower, wait, replays = choose_stopping_rule(evidence, 20.0, upper, (wald,), 0.01,
                                                       safety="partner")
    assert (scale, lower, wait) == (pytest.approx(2 ** 2.5 / 20), wald, 0.0)
    risk = {round(r["scale"], 3): r["partner_risk"] for r in replays}
    assert risk[0.283] <= 0.01 < risk[0.4]
    peaks = held_out_sprt(evidence, scale, upper, wald)["placement_peaks"]
    assert sorted(peaks) == [("a", pytest.approx(2 * scale)), ("b", pytest.approx(-scale)),
                             ("c", pytest.approx(-scale))]
    # No candidate safe (every placement engages at its first sample): of the least risk
    # (all certain), the smallest scale and the deepest place threshold.
    engaging = [(label, np.full(50, 100.0), phase, who) for label, _, phase, who in evidence]
    *chosen, unsafe = choose_stopping_rule(engaging, 20.0, upper, (-0.5, wald), 0.01,
                                           safety="partner")
    assert tuple(chosen) == (0.05, wald, 0.0)
    # ... and said so: no candidate is marked safe (training's summary said "safe also by
    # the predicted risk" of such a fallback; found by a reviewer).
    assert not any(r["safe"] for r in unsafe)
    assert not stopping_rule_safe({"held_out_replays": unsafe})
    assert sum(r["safe"] for r in replays) >= 1
    assert stopping_rule_safe({"held_out_replays": replays})
    assert stopping_rule_safe({})  # no calibration, nothing chosen
    *_, by_count = choose_stopping_rule(engaging, 20.0, upper, (wald,), 0.01)
    assert not stopping_rule_safe({"held_out_replays": by_count})
    with pytest.raises(ValueError, match="safety"):
        choose_stopping_rule(evidence, 20.0, upper, (wald,), 0.01, safety="margin")
