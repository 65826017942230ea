"""intent: recognizer, gate, model bundle and the follower pipeline (on a small trained model)."""

import dataclasses
import json

import numpy as np
import pytest
from _support import SMALL, TEST_SUBJECTS
from hypothesis import given, settings
from hypothesis import strategies as st

from dynamics.errors import DataError, ModelFileError
from intent.bundle import load_handover_model, save_handover_model
from intent.export import cds_text_files
from intent.gate import GateConfig, GateState, gate_step
from intent.pipeline import COMMAND_FRESH_S, pipeline_initial_state, pipeline_step, run_trial
from intent.recognizer import (
    LeaderModel,
    RecognizerConfig,
    RecognizerState,
    calibrated_evidence,
    integrated_autocorrelation_time,
    recognizer_step,
    sprt_thresholds,
    travelled_fraction,
)
from intent.training import motion_span, train_handover_model
from sim.data.recordings import split_by_subject


def test_sprt_thresholds_are_walds():
    upper, lower = sprt_thresholds(0.01, 0.02)
    assert upper == pytest.approx(np.log(0.98 / 0.01))
    assert lower == pytest.approx(np.log(0.02 / 0.99))
    with pytest.raises(ValueError, match="alpha and beta must be in"):
        sprt_thresholds(0.6, 0.1)


def test_autocorrelation_time_of_an_ar1_process(rng):
    rho = 0.8
    x = np.zeros(200_000)
    noise = rng.standard_normal(x.size)
    for i in range(1, x.size):
        x[i] = rho * x[i - 1] + noise[i]
    assert integrated_autocorrelation_time([x]) == pytest.approx((1 + rho) / (1 - rho), rel=0.1)
    assert integrated_autocorrelation_time([rng.standard_normal(50_000)]) == pytest.approx(
        1.0, abs=0.05)


def test_recognizer_accumulates_clips_decides_and_truncates():
    config = RecognizerConfig(evidence_scale=0.5, clip=2.0, upper=3.0, lower=-3.0,
                              moving_speed=0.1)
    state = RecognizerState()
    state, inc = recognizer_step(config, state, -1.0, -11.0, moving=True, phase=1.0)
    assert inc == 1.0 and state.decision == "undecided"  # 10 nats clipped to 2, halved
    state, inc = recognizer_step(config, state, 0.0, -1.0, moving=False, phase=1.0)
    assert inc == 0.0 and state.llr == 1.0
    for _ in range(2):
        state, _ = recognizer_step(config, state, 5.0, 0.0, moving=True, phase=1.0)
    assert state.decision == "handover" and state.llr == 3.0
    # Hysteresis: back below zero is not enough; crossing the lower threshold is.
    for _ in range(5):
        state, _ = recognizer_step(config, state, 0.0, 5.0, moving=True, phase=1.0)
    assert state.decision == "handover" and state.llr == -2.0
    state, _ = recognizer_step(config, state, 0.0, 5.0, moving=True, phase=1.0)
    assert state.decision == "place"
    undecided = RecognizerState(llr=2.5)
    truncated, _ = recognizer_step(config, undecided, 0.0, 0.0, moving=False, phase=1.0,
                                      truncate=True)
    assert truncated.decision == "place"


def test_gate_phases_and_resets():
    config = GateConfig(moving_speed=0.1, rest_speed=0.04, rest_time_s=0.3, rest_radius_m=0.1)
    origin, far = np.zeros(3), np.array([0.0, 0.4, 0.2])
    state, reset = gate_step(config, GateState(), 0.0, origin, 0.05, "undecided", 0.0)
    assert state.phase == "idle" and not reset
    state, _ = gate_step(config, state, 0.1, origin, 0.5, "undecided", 0.0)
    assert state.phase == "observing"
    state, _ = gate_step(config, state, 0.2, far, 0.5, "handover", 0.0)
    assert state.engaged
    # Still at the handover point: stays engaged however long it waits.
    for k in range(20):
        state, reset = gate_step(config, state, 0.3 + 0.1 * k, far, 0.0, "handover", 0.0)
    assert state.engaged and not reset
    # Back at rest where the movement began, still for rest_time_s: reset to idle.
    state, _ = gate_step(config, state, 2.9, 0.5 * far, 0.5, "handover", 0.0)
    state, reset = gate_step(config, state, 3.0, origin, 0.0, "handover", 0.0)
    assert state.engaged and not reset
    state, reset = gate_step(config, state, 3.35, origin, 0.0, "handover", 0.0)
    assert state.phase == "idle" and reset
    lost, reset = gate_step(config, GateState("handover", far), 4.0, far, 0.0, "handover", 0.6)
    assert lost.phase == "idle" and reset
    with pytest.raises(ValueError, match=r"rest_speed must be finite and in \(0, 0.1\)"):
        GateConfig(moving_speed=0.1, rest_speed=0.2)


def test_a_hand_is_still_by_where_it_goes_not_by_its_noisy_speed():
    """A wrist at rest reads, through the filter, a speed the marker noise alone takes above
    ``rest_speed`` on a fifth of the samples: tested sample by sample, the hand was never
    still for 0.3 s, so a placement was never settled and a movement never ended. Still is
    staying within ``rest_speed * rest_time_s`` of one point for ``rest_time_s``."""
    config = GateConfig(moving_speed=0.2, rest_speed=0.04, rest_time_s=0.3, rest_radius_m=0.1)
    rng = np.random.default_rng(0)
    origin, tower = np.zeros(3), np.array([0.0, 0.25, 0.05])
    state, _ = gate_step(config, GateState(), 0.0, origin, 0.5, "undecided", 0.0)
    # At the tower: every other sample "faster" than rest_speed, the hand within 2 mm.
    t = 0.0
    for k in range(40):
        t += 1 / 120
        state, reset = gate_step(config, state, t, tower + rng.normal(0, 7e-4, 3),
                                 0.06 if k % 2 else 0.02, "place", 0.01)
    assert state.settled and not reset and state.phase == "place"
    # Back where it began, as noisy: the movement ends.
    for k in range(40):
        t += 1 / 120
        state, reset = gate_step(config, state, t, origin + rng.normal(0, 7e-4, 3),
                                 0.06 if k % 2 else 0.02, "place", 0.01)
        if reset:
            break
    assert reset and state.phase == "idle"
    # A hand creeping at twice rest_speed is not still, however slow its samples read.
    state, _ = gate_step(config, GateState(), 0.0, origin, 0.5, "undecided", 0.0)
    for k in range(120):
        state, reset = gate_step(config, state, k / 120, tower + [0.08 * k / 120, 0, 0], 0.0,
                                 "place", 0.01)
    assert not state.settled


def test_motion_span():
    speeds = np.array([0.0, 0.01, 0.2, 1.0, 0.5, 0.02, 0.0])
    assert motion_span(speeds) == (2, 5)


def test_motion_span_of_a_track_that_starts_or_ends_mid_reach_is_finite_samples():
    nan = np.nan
    assert motion_span(np.array([nan, nan, 0.8, 1.0, 0.5, 0.02, 0.0])) == (2, 5)
    assert motion_span(np.array([0.0, 0.01, 0.2, 1.0, 0.5, nan, nan])) == (2, 4)
    with pytest.raises(DataError, match="no finite speed"):
        motion_span(np.full(5, nan))


def test_training_with_a_leader_track_that_starts_mid_reach(dataset):
    from intent.training import smooth_trials
    from sim.data.recordings import Trial

    subset = [tr for tr in dataset.trials if tr.subject in ("dyad01", "dyad02", "dyad03")]
    first = subset[0]
    speeds = np.linalg.norm(np.gradient(first.leader, first.t, axis=0), axis=1)
    peak = int(np.nanargmax(speeds))
    leader = first.leader.copy()
    leader[:peak - 3] = np.nan
    cut = Trial(first.trial_id, first.label, first.subject, first.t, leader, first.follower)
    model, summary = train_handover_model([cut, *subset[1:]], np.random.default_rng(0), SMALL)
    track = smooth_trials(model.kalman, [cut])[0]
    assert peak - 3 <= track.onset < peak
    assert np.all(np.isfinite(track.positions[track.onset:track.arrival + 1]))
    assert summary["models"]["leader_handover"]["max_sym_eig"] < 0


def test_trial_llr_is_the_sum_of_its_increments(small_model, dataset):
    trial = dataset.with_label("handover")[0]
    run = run_trial(small_model, trial.t, trial.leader)
    phases = run.column("gate_phase")
    llr, inc = run.column("llr"), run.column("llr_increment")
    since_reset = np.flatnonzero(phases == "idle")[-1] + 1 if (phases == "idle").any() else 0
    active = slice(since_reset, None)
    np.testing.assert_allclose(llr[-1], inc[active].sum(), rtol=1e-12, atol=1e-12)
    assert np.all(np.isfinite(run.column("log_lik_handover")[active]))


def test_each_increment_is_the_calibrated_evidence_of_its_sample(small_model, dataset):
    # What training replays (batched likelihoods, calibrated_evidence at the travelled part of
    # the handover reach from the gate's origin) is what the live step adds.
    config = small_model.recognizer
    trial = dataset.with_label("handover")[1]
    run = run_trial(small_model, trial.t, trial.leader)
    positions, phases = run.column("position"), run.column("gate_phase")
    observing = np.flatnonzero(phases != "idle")
    start = observing[0]
    origin = positions[start]
    np.testing.assert_allclose(
        run.column("reach_phase")[start:start + 60],
        travelled_fraction(positions[start:start + 60], origin, config.phase_reach_m))
    assert config.phase_reach_m == small_model.leader_handover.reach_m
    llr, inc = run.column("llr"), run.column("llr_increment")
    expected = config.evidence_scale * calibrated_evidence(
        config, run.column("log_lik_handover") - run.column("log_lik_place"),
        run.column("reach_phase"))
    inside = (np.abs(inc) > 0) & (llr > config.lower) & (llr < config.upper)
    assert inside.sum() > 10
    np.testing.assert_allclose(inc[inside], expected[inside], rtol=1e-9)


#: The default training on the shipped training split, as the version before training was made
#: fast (commit 5b8579f) summed it up. The tolerances are about three times the old version's own
#: spread when every recorded position is scaled by 1 + 2^-52 (one ulp; docs/intent.md): the
#: SEDS fits stop at their iteration limit, so their objectives carry that much numerical noise.
#: The recognizer's calibration (tau, evidence scale, place threshold, the wait before a
#: handover is decided, gains and offsets) is the one of calibration folds trained on their own
#: subjects only and of a stopping rule chosen on cross-fitted evidence (issue 12): changed by
#: design, pinned since.
PINNED_SUMMARY = {
    "K": {"leader_handover": 6, "leader_place": 6, "follower": 6, "coupling": 8},
    "samples": {"leader_handover": 3923, "leader_place": 4086, "follower": 3250,
                "coupling": 3326},
    "objective": {"leader_handover": 0.02515934968067417, "leader_place": 0.1904725136820997,
                  "follower": -0.5183201619177177},
    "reach_m": {"leader_handover": 0.38607311665845856, "leader_place": 0.24769607591241996},
    "coupling_log_likelihood": 26103.371566609312,
    "offset_m": [9.16695343784314e-05, 0.12642095864491154, -0.0018689699216491286],
    "alpha": 3.0,
    "accel_sd": 2.9854644379261273, "measurement_sd": 0.0007620803088935047,
    "tau": 18.56251228370344, "evidence_scale": 0.15237307760487503, "lower": -0.5,
    "handover_min_phase": 0.5, "forced_readout": "decision", "partner_prior": 2.0,
    "inflation": (3.0, 3.0), "moving_speed": 0.1933877302088023,
    "phase_gains": [0.011324076059048862, 0.21365590914096222, 0.5085393155429225,
                    0.7887856543443967, 1.0],
    "phase_offsets": [-0.062968973647916, -0.4154459184770961, -1.1004144498471475,
                      -0.7882016700962625, -1.224488002900574],
}


def test_training_summary_is_pinned(trained_model):
    summary, pinned = trained_model.provenance["training_summary"], PINNED_SUMMARY
    models = summary["models"]
    assert {name: m["K"] for name, m in models.items()} == pinned["K"]
    assert {name: m["samples"] for name, m in models.items()} == pinned["samples"]
    for name, value in pinned["objective"].items():
        assert models[name]["objective"] == pytest.approx(value, rel=3e-2), name
    for name, value in pinned["reach_m"].items():
        assert models[name]["reach_m"] == pytest.approx(value, rel=1e-12), name
    coupling = models["coupling"]
    assert coupling["log_likelihood"] == pytest.approx(pinned["coupling_log_likelihood"],
                                                       rel=1e-9)
    np.testing.assert_allclose(coupling["offset_m"], pinned["offset_m"], atol=1e-12)
    assert coupling["alpha"] == pinned["alpha"]
    assert summary["kalman"]["accel_sd"] == pytest.approx(pinned["accel_sd"], rel=1e-9)
    assert summary["kalman"]["measurement_sd"] == pytest.approx(pinned["measurement_sd"],
                                                                rel=1e-12)
    calibration = summary["calibration"]
    assert calibration["tau"] == pytest.approx(pinned["tau"], rel=3e-2)
    assert calibration["evidence_scale"] == pytest.approx(pinned["evidence_scale"], rel=3e-2)
    assert calibration["lower"] == pinned["lower"] and calibration["cross_fitted"]
    assert calibration["handover_min_phase"] == pinned["handover_min_phase"]
    assert calibration["forced_readout"] == pinned["forced_readout"]
    assert calibration["partner_prior"] == pinned["partner_prior"]
    assert (calibration["handover_covariance_inflation"],
            calibration["place_covariance_inflation"]) == pinned["inflation"]
    assert calibration["moving_speed"] == pytest.approx(pinned["moving_speed"], rel=1e-12)
    np.testing.assert_allclose(calibration["phase_gains"], pinned["phase_gains"], atol=0.05)
    np.testing.assert_allclose(calibration["phase_offsets"], pinned["phase_offsets"], atol=0.06)


def test_gate_never_engages_on_held_out_placements(trained_model, dataset):
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    for trial in test.with_label("place"):
        run = run_trial(trained_model, trial.t, trial.leader)
        assert not run.column("engaged").any(), trial.trial_id
    engaged = [run_trial(trained_model, trial.t, trial.leader).column("engaged").any()
               for trial in test.with_label("handover")]
    assert np.mean(engaged) >= 0.9


def test_engaged_handover_commands_move_the_follower_toward_the_leader(trained_model, dataset):
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    engaged_runs = 0
    for trial in test.with_label("handover"):
        start = trial.follower[np.flatnonzero(np.all(np.isfinite(trial.follower), axis=1))[0]]
        run = run_trial(trained_model, trial.t, trial.leader, start)
        engaged = run.column("engaged")
        assert np.all(run.column("command")[~engaged] == 0.0)
        if engaged.any():
            engaged_runs += 1
            meet = trained_model.handover_point
            assert np.linalg.norm(run.follower[-1] - meet) < np.linalg.norm(start - meet)
    assert engaged_runs >= 3


@settings(max_examples=25)
@given(seed=st.integers(0, 2**32 - 1))
def test_pipeline_never_emits_a_non_finite_or_unbounded_command(small_model, seed):
    rng = np.random.default_rng(seed)
    state = pipeline_initial_state()
    t = 0.0
    follower = rng.uniform(-1, 1, 3)
    position = rng.uniform(-0.5, 0.5, 3) + np.array([0.0, 0.0, 0.9])
    for _ in range(150):
        t += rng.choice([1 / 120, 1 / 120, 0.0, -0.01, 0.3])
        position = position + rng.normal(0, 0.03, 3)
        roll = rng.random()
        sample = None if roll < 0.1 else (position + rng.normal(0, 0.3, 3) if roll < 0.15
                                          else position)
        state, record = pipeline_step(small_model, state, t, sample, follower)
        assert np.all(np.isfinite(record.command))
        assert np.linalg.norm(record.command) <= small_model.max_command_speed * (1 + 1e-12)
        follower = follower + record.command / 120


def test_bundle_round_trip_gives_the_same_pipeline(small_model, dataset, tmp_path):
    path = save_handover_model(tmp_path / "model.npz", small_model)
    loaded = load_handover_model(path)
    trial = dataset.with_label("place")[0]
    a = run_trial(small_model, trial.t, trial.leader)
    b = run_trial(loaded, trial.t, trial.leader)
    np.testing.assert_array_equal(a.column("llr"), b.column("llr"))
    np.testing.assert_array_equal(a.column("desired"), b.column("desired"))
    assert loaded.provenance["seed"] == 0 and "training_summary" in loaded.provenance


def test_bundle_loader_refuses_bad_files(small_model, tmp_path):
    from dynamics.modelfile import read_model, write_model

    path = save_handover_model(tmp_path / "model.npz", small_model)
    header, arrays = read_model(path, {"handover-model"})
    meta = {k: v for k, v in header.items()
            if k not in ("format_version", "kind", "arrays", "likelihood")}
    write_model(tmp_path / "nolik.npz", "handover-model", arrays, meta)
    with pytest.raises(ModelFileError, match="header has no 'likelihood' table"):
        load_handover_model(tmp_path / "nolik.npz")
    bad = {**meta, "likelihood": header["likelihood"],
           "gate": {**header["gate"], "rest_speed": 99.0}}
    write_model(tmp_path / "gate.npz", "handover-model", arrays, bad)
    with pytest.raises(ModelFileError, match="invalid handover model.*rest_speed"):
        load_handover_model(tmp_path / "gate.npz")
    reach = {**header["likelihood"], "place_reach_m": -1.0}
    write_model(tmp_path / "reach.npz", "handover-model", arrays, {**meta, "likelihood": reach})
    with pytest.raises(ModelFileError, match="invalid handover model.*reach_m must be finite"):
        load_handover_model(tmp_path / "reach.npz")
    # A bundle from before the evidence calibration by part of the reach.
    old = {k: v for k, v in header["recognizer"].items() if not k.startswith("phase_")}
    write_model(tmp_path / "old.npz", "handover-model", arrays,
                {**meta, "likelihood": header["likelihood"],
                 "recognizer": {**old, "evidence_offset": -0.6}})
    with pytest.raises(ModelFileError, match="earlier motor-resonance: retrain it"):
        load_handover_model(tmp_path / "old.npz")
    odd = {**header["coupling"], "out_idx": 2}
    write_model(tmp_path / "odd.npz", "handover-model", arrays,
                {**meta, "likelihood": header["likelihood"], "coupling": odd})
    with pytest.raises(ModelFileError, match="earlier motor-resonance: retrain it"):
        load_handover_model(tmp_path / "odd.npz")
    write_model(tmp_path / "seds.npz", "seds", arrays, {})
    with pytest.raises(ModelFileError, match="kind 'seds' is not one of"):
        load_handover_model(tmp_path / "seds.npz")


def test_both_leader_models_must_share_the_frame(small_model):
    world_place = LeaderModel(small_model.leader_place.ds)
    assert small_model.leader_handover.onset_reference is not None
    with pytest.raises(ValueError, match="same frame"):
        dataclasses.replace(small_model, leader_place=world_place)


def test_a_meeting_coupling_exports_its_ds_but_no_epfl_coupling(small_model):
    files = cds_text_files(small_model)
    assert set(files) == {"masterGMM.txt", "slaveGMM.txt", "meetingGMM.txt", "frames.json"}
    frames = json.loads(files["frames.json"])
    assert frames["runnable"] is False and "not an EPFL coupling" in frames["not_exported"]
    lines = files["meetingGMM.txt"].splitlines()
    K, D = int(lines[0]), int(lines[1])
    assert (K, D) == (small_model.coupling_gmm.n_components, 4)
    priors = np.array(lines[2].split(), dtype=float)
    np.testing.assert_array_equal(priors, small_model.coupling_gmm.priors)
    mu = np.array([row.split() for row in lines[3:3 + D]], dtype=float)
    np.testing.assert_array_equal(mu, small_model.coupling_gmm.means.T)
    assert len(lines) == 3 + D + K * D
    master = files["masterGMM.txt"].splitlines()
    assert int(master[1]) == 6


def _engaged_handover(model, dataset):
    """A held-out handover streamed until the coupling engages: the pipeline state there, the
    trial and the index of the sample that engaged it."""
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    for trial in test.with_label("handover"):
        state = pipeline_initial_state()
        for i, (t, sample) in enumerate(zip(trial.t, trial.leader, strict=True)):
            sample = sample if np.all(np.isfinite(sample)) else None
            state, record = pipeline_step(model, state, t, sample, model.cds.slave.attractor)
            if record.engaged and np.linalg.norm(record.command) > 0.1:
                return state, trial, i
    raise AssertionError("no held-out handover engaged")


def test_a_sender_clock_that_restarts_disengages_at_once_and_stays_disengaged(trained_model,
                                                                            dataset):
    state, trial, i = _engaged_handover(trained_model, dataset)
    assert state.gate.engaged
    follower = trained_model.cds.slave.attractor
    # The sender restarts: ordinary samples of the same hand, on a clock that starts again at 0.
    hand = trial.leader[i]
    records = []
    for k in range(int(5.0 * 120)):
        state, record = pipeline_step(trained_model, state, k / 120, hand, follower)
        records.append(record)
    assert records[0].kalman_event == "restart"
    assert not any(r.engaged for r in records)
    assert all(np.all(r.command == 0.0) for r in records)
    assert state.kalman.n_restarts == 1 and state.gate.phase == "idle"


def test_a_stream_silent_longer_than_the_gate_timeout_disengages_when_it_resumes(
        trained_model, dataset):
    """A stream that went silent mid-reach (no samples at all, as a paused sender) for 0.8 s,
    longer than the gate's 0.5 s stream timeout, resumed the old engagement at its first
    sample: the time since the last measurement was read after this one was accepted (0), so
    only missing samples (NaN rows) let the gate go. The gap before the sample now counts."""
    state, trial, i = _engaged_handover(trained_model, dataset)
    timeout = trained_model.gate.stream_timeout_s
    t = float(trial.t[i])
    follower = trained_model.cds.slave.attractor
    # Just within the timeout the engagement holds; just beyond it, it ends at once.
    kept, record = pipeline_step(trained_model, state, t + 0.9 * timeout, trial.leader[i],
                                 follower)
    assert record.engaged
    state, record = pipeline_step(trained_model, state, t + 1.6 * timeout, trial.leader[i],
                                  follower)
    assert record.gate_phase == "idle" and not record.engaged
    assert np.all(record.command == 0.0) and state.recognizer.n_evidence == 0


def test_a_stream_whose_clock_stands_still_disengages(trained_model, dataset):
    state, trial, i = _engaged_handover(trained_model, dataset)
    frozen = float(trial.t[i])
    max_dropped = trained_model.kalman.max_dropped_in_row
    records = []
    for _ in range(max_dropped):
        state, record = pipeline_step(trained_model, state, frozen, trial.leader[i],
                                      trained_model.cds.slave.attractor)
        records.append(record)
    assert [r.kalman_event for r in records[:-1]] == ["duplicate"] * (max_dropped - 1)
    assert records[-1].kalman_event == "restart" and not records[-1].engaged
    assert np.all(records[-1].command == 0.0)


def test_a_lost_stream_with_a_nan_timeout_counts_as_lost():
    config = GateConfig(moving_speed=0.2, rest_speed=0.05)
    state = GateState("handover", np.zeros(3))
    new, reset = gate_step(config, state, 1.0, np.ones(3), 0.5, "handover", float("nan"))
    assert reset and new.phase == "idle" and not new.engaged


def _tampered(small_model, tmp_path, table=None, key=None, value=None, arrays=None):
    """The bundle of ``small_model`` written again as a hand-edited file would be, with one
    header value (``table.key``, or a top-level ``key``) or some arrays replaced; NaN and
    Infinity are written as the JSON tokens Python's json module reads."""
    from dynamics.modelfile import HEADER_KEY, read_model

    header, stored = read_model(save_handover_model(tmp_path / "model.npz", small_model),
                                {"handover-model"})
    if table is not None:
        header[table] = {**header[table], key: value}
    elif key is not None:
        header[key] = value
    stored = {**stored, **(arrays or {})}
    header["arrays"] = {name: {"shape": list(a.shape), "dtype": a.dtype.str}
                        for name, a in stored.items()}
    path = tmp_path / "tampered.npz"
    np.savez(path, **{HEADER_KEY: np.array(json.dumps(header))}, **stored)
    return path


@pytest.mark.parametrize("table, key, value, match", [
    ("gate", "stream_timeout_s", float("nan"), "NaN is not a finite number"),
    ("coupling", "handover_point", [float("nan")] * 3, "NaN is not a finite number"),
    (None, "max_command_speed", float("inf"), "Infinity is not a finite number"),
    ("recognizer", "upper", float("inf"), "Infinity is not a finite number"),
    ("gate", "moving_speed", float("inf"), "Infinity is not a finite number"),
    ("coupling", "alpha", float("inf"), "Infinity is not a finite number"),
    ("gate", "stream_timeout_s", 1e6, r"stream_timeout_s must be finite and in \(0, 2\]"),
    (None, "max_command_speed", 30.0, r"max_command_speed must be finite and in \(0, 2\]"),
    ("gate", "moving_speed", 1e9, "moving_speed must be finite and in"),
    ("coupling", "alpha", 1e9, "alpha must be finite and in"),
    ("coupling", "in_idx", [0.5, 1], "in_idx: expected integer indices"),
    ("coupling", "handover_point", ["0.1", "0.2", "0.9"], "must be real numbers"),
    ("coupling", "offset", [0.0, 0.1], r"offset: expected shape \(3,\)"),
    ("recognizer", "phase_gains", ["1"] * 5, r"phase_gains\[0\] must be a number"),
    ("recognizer", "handover_min_phase", 1.5, r"handover_min_phase must be finite and in \[0, 1\)"),
    ("recognizer", "forced_readout", "sign", "forced_readout must be one of"),
    ("recognizer", "partner_prior", -1.0, r"partner_prior must be finite and in \(0, 1000\]"),
    ("recognizer", "partner_prior", "2", "partner_prior must be a number"),
    ("gate", "rest_time_s", "0.3", "rest_time_s must be a number, got '0.3'"),
    ("kalman", "max_rejections", 6.5, "max_rejections must be an integer"),
    ("kalman", "max_gap_s", True, "max_gap_s must be a number, got True"),
])
def test_every_number_in_a_bundle_is_validated(small_model, tmp_path, table, key, value, match):
    path = _tampered(small_model, tmp_path, table, key, value)
    with pytest.raises(ModelFileError, match=match):
        load_handover_model(path)


def test_a_bundle_from_before_the_handover_wait_loads_without_one(small_model, tmp_path):
    import json

    from dynamics.modelfile import HEADER_KEY, read_model

    header, stored = read_model(save_handover_model(tmp_path / "model.npz", small_model),
                                {"handover-model"})
    assert "handover_min_phase" in header["recognizer"]
    del header["recognizer"]["handover_min_phase"]
    path = tmp_path / "older.npz"
    np.savez(path, **{HEADER_KEY: np.array(json.dumps(header))}, **stored)
    older = load_handover_model(path)
    assert older.recognizer.handover_min_phase == 0.0
    assert older.recognizer.lower == small_model.recognizer.lower


def test_a_bundle_from_before_the_forced_readout_reads_forced_decisions_as_it_did(
        small_model, tmp_path, dataset):
    import json

    from dynamics.modelfile import HEADER_KEY, read_model

    header, stored = read_model(save_handover_model(tmp_path / "model.npz", small_model),
                                {"handover-model"})
    assert header["recognizer"]["forced_readout"] == small_model.recognizer.forced_readout
    del header["recognizer"]["forced_readout"]
    path = tmp_path / "older.npz"
    np.savez(path, **{HEADER_KEY: np.array(json.dumps(header))}, **stored)
    older = load_handover_model(path)
    assert older.recognizer.forced_readout == "decision"
    # The readout of earlier models: the decision if one was reached, else the sign of S.
    trial = dataset.trials[0]
    run = run_trial(older, trial.t, trial.leader)
    decisions, llr = run.column("decision"), run.column("llr")
    expected = np.where(decisions != "undecided", decisions,
                        np.where(llr > 0.0, "handover", "place"))
    np.testing.assert_array_equal(run.column("forced"), expected)


def test_a_bundle_with_2d_leader_models_is_refused_on_load(small_model, tmp_path):
    from _support import linear_seds

    from dynamics.modelfile import seds_to_arrays

    flat = {**seds_to_arrays(linear_seds(np.zeros(2), 2), "leader_handover"),
            **seds_to_arrays(linear_seds(np.zeros(2), 2), "leader_place")}
    path = _tampered(small_model, tmp_path, "likelihood", "onset_reference", [0.0, 0.0],
                     arrays=flat)
    with pytest.raises(ModelFileError, match="the leader_handover DS must be 3-D .* got 2-D"):
        load_handover_model(path)


def test_bringing_a_placed_object_back_never_engages(trained_model, dataset):
    """A placement that has come to rest on the tower is over: the hand carrying the object
    back (the paper's place then pick-up) adds no evidence, whatever its direction."""
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    for trial in test.with_label("place"):
        run = run_trial(trained_model, trial.t, trial.leader)
        assert not run.column("engaged").any()
        dt = float(np.median(np.diff(trial.t)))
        still = np.tile(trial.leader[np.flatnonzero(np.isfinite(trial.leader[:, 0]))[-1]],
                        (int(1.0 / dt), 1))
        back = np.vstack([trial.leader, still, trial.leader[::-1]])
        t = trial.t[0] + dt * np.arange(back.shape[0])
        run = run_trial(trained_model, t, back)
        assert not run.column("engaged").any(), trial.trial_id


def _still_with_marker_noise(model, point, seconds: float, rng) -> np.ndarray:
    """``seconds`` of a wrist at rest at ``point`` (3,) (m), at 120 Hz, with the model's own
    marker noise (its Kalman ``measurement_sd``)."""
    n = int(round(120 * seconds))
    return point + rng.normal(0.0, model.kalman.measurement_sd, (n, 3))


def _back_to(start, end, seconds: float = 1.0) -> np.ndarray:
    """A smooth 120 Hz path (n, 3) from ``end`` back to ``start`` (m) in ``seconds``."""
    s = 0.5 - 0.5 * np.cos(np.linspace(0.0, np.pi, int(round(120 * seconds))))[:, None]
    return end + s * (start - end)


def _finite(points: np.ndarray) -> np.ndarray:
    return points[np.all(np.isfinite(points), axis=1)]


def test_bringing_a_placed_object_back_past_marker_noise_never_engages(trained_model, dataset):
    """With the marker noise the filter is fitted for, a wrist at rest on the tower never read
    as still (its filtered speed above ``rest_speed`` every few samples), the placement was not
    settled, and bringing the object back to where the hand began engaged the robot in 7 of
    the 12 placements of dyad05 and dyad06 (found by a reviewer)."""
    rng = np.random.default_rng(0)
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    for trial in test.with_label("place"):
        leader = _finite(trial.leader)
        session = np.vstack([leader, _still_with_marker_noise(trained_model, leader[-1], 0.5,
                                                              rng),
                             _back_to(leader[0], leader[-1]),
                             _still_with_marker_noise(trained_model, leader[0], 1.0, rng)])
        run = run_trial(trained_model, np.arange(len(session)) / 120.0, session)
        assert not run.column("engaged").any(), trial.trial_id
        # Back at rest where it began: the movement is over, the gate idle again.
        assert run.column("gate_phase")[-1] == "idle", trial.trial_id


def test_each_movement_of_a_session_starts_afresh_past_marker_noise(trained_model, dataset):
    """A handover, the hand back at rest where it began, then a placement: with marker noise
    the gate never saw the hand at rest, so the placement began with the handover's decision,
    its evidence at the threshold and the robot engaged (10 of 12 such sessions of dyad05 and
    dyad06; found by a reviewer)."""
    rng = np.random.default_rng(1)
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    for handover, place in zip(test.with_label("handover"), test.with_label("place"),
                               strict=False):
        first, second = _finite(handover.leader), _finite(place.leader)
        second = second - second[0] + first[0]
        before = np.vstack([first, _back_to(first[0], first[-1]),
                            _still_with_marker_noise(trained_model, first[0], 1.5, rng)])
        session = np.vstack([before, second])
        run = run_trial(trained_model, np.arange(len(session)) / 120.0, session)
        engaged, phases = run.column("engaged"), run.column("gate_phase")
        assert engaged[:len(first)].any(), handover.trial_id
        assert phases[len(before) - 1] == "idle", (handover.trial_id, place.trial_id)
        assert not engaged[len(before):].any(), (handover.trial_id, place.trial_id)


def test_a_handover_paused_on_the_way_is_still_taken(trained_model, dataset):
    """A hand still for 0.3 s away from where it began is settled: with stillness judged by
    where the hand goes (item 137) a person pausing mid-reach was settled there, its later
    evidence frozen, and the robot never engaged on the rest of the handover (10 of 12 of
    dyad05's and dyad06's with a 0.3 s pause at half the motion; found by a reviewer). The
    reach goes on once the hand is REACH_ON_M further from where it began."""
    from sim.data.stats import segment_wrist

    rng = np.random.default_rng(2)
    _, test = split_by_subject(dataset, TEST_SUBJECTS)
    for trial in test.with_label("handover"):
        segment, _, _ = segment_wrist(trial)
        leader = _finite(trial.leader)
        t = trial.t[np.all(np.isfinite(trial.leader), axis=1)]
        half = int(np.searchsorted(t, 0.5 * (segment.onset_t + segment.arrival_t)))
        paused = np.vstack([leader[:half],
                            _still_with_marker_noise(trained_model, leader[half], 0.6, rng),
                            leader[half:]])
        run = run_trial(trained_model, np.arange(len(paused)) / 120.0, paused)
        assert run.column("engaged").any(), trial.trial_id


def test_an_occluded_wrist_holds_the_follower_until_it_is_measured_again(trained_model,
                                                                           dataset):
    """Over an occlusion (missing samples) mid-handover the pipeline kept commanding the
    follower toward the filter's coasting prediction of the hand for the gate's whole stream
    timeout (0.5 s), in replay as in live. A command now follows the wrist for at most
    COMMAND_FRESH_S past its last measurement: then the follower holds, engaged, and the
    commands resume with the first measured sample."""
    state, trial, i = _engaged_handover(trained_model, dataset)
    follower = trained_model.cds.slave.attractor
    t0 = float(trial.t[i])
    records = []
    # The recording's next 12 samples (0.1 s at 120 Hz) occluded, then its 13th measured.
    for k in range(1, 13):
        state, record = pipeline_step(trained_model, state, float(trial.t[i + k]), None,
                                      follower)
        records.append(record)
    # The sample at the bound itself is left out: rounding decides it.
    fresh = [r for r in records if r.t - t0 < COMMAND_FRESH_S - 1e-9]
    stale = [r for r in records if r.t - t0 > COMMAND_FRESH_S + 1e-9]
    assert fresh and stale and all(r.engaged for r in records)
    assert all(np.linalg.norm(r.command) > 0 for r in fresh)
    assert all(np.all(r.command == 0.0) for r in stale)
    assert np.all(np.isfinite(trial.leader[i + 13]))
    state, record = pipeline_step(trained_model, state, float(trial.t[i + 13]),
                                  trial.leader[i + 13], follower)
    assert record.kalman_event == "update"
    assert record.engaged and np.linalg.norm(record.command) > 0


def test_a_gap_with_no_samples_holds_the_replayed_follower(trained_model, dataset):
    """A recording of a stream that went silent mid-handover has a gap with no rows at all
    (``live --record`` writes only the samples that came): the replayed follower moved on the
    last command for the whole gap, 0.3 s at up to 1.5 m/s, where live holds after
    COMMAND_FRESH_S. Now a command lasts that long at most, in ``run_trial`` as in the
    scene's replay (:class:`sim.replay.session.IdealFollower`)."""
    from sim.replay.session import IdealFollower

    _, trial, i = _engaged_handover(trained_model, dataset)
    gap = np.arange(i + 1, i + 37)  # 0.3 s of samples at 120 Hz, under the gate's timeout
    t, leader = np.delete(trial.t, gap), np.delete(trial.leader, gap, axis=0)
    start = trained_model.cds.slave.attractor
    run = run_trial(trained_model, t, leader, follower_start=start)
    command = run.records[i].command
    assert run.records[i].engaged and np.linalg.norm(command) > 0.1
    np.testing.assert_allclose(run.follower[i + 1] - run.follower[i],
                               COMMAND_FRESH_S * command)
    ideal = IdealFollower(trained_model, start)
    ideal.start_clock(float(t[i]))
    ideal.record = run.records[i]
    ideal.advance(float(t[i + 1]), leader[i + 1])
    np.testing.assert_allclose(ideal.hand - start, COMMAND_FRESH_S * command)
