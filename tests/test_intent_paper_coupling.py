"""The paper's coupling in the handover stack: trained, gated by the same recognizer as the
meeting coupling, run by the pipeline, saved and validated."""

import json

import numpy as np
import pytest

from dynamics.cds import ProximityHeight, cds_desired_one, cds_rollout
from dynamics.errors import ModelFileError
from dynamics.gmr import gmr_conditioner, gmr_mean
from dynamics.modelfile import HEADER_KEY, read_model
from intent.bundle import load_handover_model, save_handover_model
from intent.export import cds_text_files
from intent.pipeline import run_trial
from intent.training import COUPLING_GAINS, TrainingOptions, train_handover_model
from sim.commands.demo import SHIPPED_DATASET
from sim.data.recordings import read_dataset

#: A small, fast model. Safe by the count: with four training partners the predicted risk for
#: a new one makes the stopping rule too cautious to engage on dyad07's handovers, and these
#: tests are about the couplings, not the stopping rule.
SMALL = TrainingOptions(n_components=2, coupling_components=3, calibration_folds=2,
                        stopping_safety="count")


@pytest.fixture(scope="module")
def dataset():
    return read_dataset(SHIPPED_DATASET)


def _train(dataset, **options):
    subset = [tr for tr in dataset.trials if tr.subject in ("dyad01", "dyad02", "dyad03",
                                                           "dyad04")]
    options = TrainingOptions(**{**SMALL.__dict__, **options})
    return train_handover_model(subset, np.random.default_rng(0), options)


@pytest.fixture(scope="module")
def meeting(dataset):
    return _train(dataset)


@pytest.fixture(scope="module")
def paper(dataset):
    return _train(dataset, coupling="paper")


def test_both_couplings_are_gated_by_the_same_recognizer(meeting, paper):
    (a, _), (b, _) = meeting, paper
    assert (a.coupling_kind, b.coupling_kind) == ("meeting", "paper")
    for config in ("kalman", "recognizer", "gate"):
        assert getattr(a, config).__dict__ == getattr(b, config).__dict__, config
    for leader in ("leader_handover", "leader_place"):
        for name in ("priors", "means", "covariances", "A", "velocity_covariances"):
            np.testing.assert_array_equal(getattr(getattr(a, leader).ds, name),
                                          getattr(getattr(b, leader).ds, name))
    np.testing.assert_array_equal(a.cds.slave.A, b.cds.slave.A)
    # The robot's scene needs the partners' grip whatever the coupling: the same for both.
    np.testing.assert_array_equal(a.grip_offset, b.grip_offset)


def test_the_paper_coupling_is_e_of_the_follower_given_proximity_and_height(paper, rng):
    model, summary = paper
    cds, h = model.cds, model.handover_point
    assert isinstance(cds.psi, ProximityHeight) and (cds.alpha, cds.beta) == (1.0, 1.0)
    assert summary["models"]["coupling"]["kind"] == "paper"
    assert summary["models"]["coupling"]["fit_gain"] is False
    assert model.coupling_gmm.n_dims == 5
    x = h + rng.normal(0.0, 0.2, 3)
    psi, desired = cds_desired_one(cds, x)
    # The paper's frame: the hand's horizontal distance to the handover point and its height
    # above it.
    np.testing.assert_allclose(psi, [np.linalg.norm((x - h)[:2]), x[2] - h[2]])
    expected = gmr_mean(gmr_conditioner(model.coupling_gmm, [0, 1], [2, 3, 4]), psi[None])[0]
    np.testing.assert_allclose(desired, expected, rtol=1e-12)


def test_fit_gain_chooses_the_papers_alpha_on_the_training_handovers(dataset):
    model, summary = _train(dataset, coupling="paper", fit_gain=True)
    coupling = summary["models"]["coupling"]
    assert coupling["fit_gain"] is True and model.cds.alpha in COUPLING_GAINS
    assert set(coupling["training_rmse_by_alpha"]) == {f"{g:g}" for g in COUPLING_GAINS}


def test_the_pipeline_runs_the_papers_coupling(paper, dataset):
    model, _ = paper
    # A held-out handover the recognizer engages on: this small model (K = 2, two calibration
    # folds of two subjects) is a cautious one and engages on few of them.
    runs = []
    for trial in dataset.with_label("handover"):
        if trial.subject == "dyad07":
            start = trial.follower[np.flatnonzero(np.all(np.isfinite(trial.follower),
                                                         axis=1))[0]]
            runs.append((trial, run_trial(model, trial.t, trial.leader, start)))
    trial, run = next((tr, r) for tr, r in runs if r.column("engaged").any())
    psi, desired = run.column("psi"), run.column("desired")
    command, engaged = run.column("command"), run.column("engaged")
    assert psi.shape == (trial.t.size, 2) and desired.shape == command.shape == (trial.t.size, 3)
    ok = np.all(np.isfinite(run.column("position")), axis=1)
    i = np.flatnonzero(ok)[len(np.flatnonzero(ok)) // 2]
    np.testing.assert_allclose(psi[i], ProximityHeight(model.handover_point)(
        run.column("position")[i][None])[0])
    np.testing.assert_allclose(desired[i], cds_desired_one(model.cds, run.column("position")[i])
                               [1])
    assert engaged.any() and np.all(command[~engaged] == 0.0)
    # Once engaged the follower closes on where the coupling wants it.
    first = np.flatnonzero(engaged)[0]
    assert (np.linalg.norm(run.follower[-1] - desired[-1])
            < np.linalg.norm(run.follower[first] - desired[-1]))


def test_a_trace_names_the_papers_psi_proximity_and_height(paper, dataset, tmp_path):
    """A paper-coupling model's Psi (proximity, height; m) was traced as the meeting
    coupling's ``plots/psi/progress`` and ``plots/psi/speed``."""
    import rerun.chunk

    from sim.replay.session import replay_trials
    from sim.trace import paths
    from sim.trace.tracer import Tracer

    model, _ = paper
    trial = next(tr for tr in dataset.with_label("handover") if tr.subject == "dyad07")
    with Tracer(tmp_path / "paper.rrd") as tracer:
        replay_trials(model, [trial], tracer=tracer, sim=False)
    series = {}
    for chunk in rerun.chunk.RrdReader(tmp_path / "paper.rrd").stream():
        entity = str(chunk.entity_path).lstrip("/")
        if entity.startswith(paths.PSI + "/"):
            column = chunk.to_record_batch().column("Scalars:scalars").to_pylist()
            series.setdefault(entity, []).extend(v[0] for v in column)
    assert set(series) == {paths.psi_series("proximity"), paths.psi_series("height")}
    run = run_trial(model, trial.t, trial.leader, model.cds.slave.attractor)
    psi = run.column("psi")
    finite = psi[np.all(np.isfinite(psi), axis=1)]
    np.testing.assert_allclose(series[paths.psi_series("proximity")][:len(finite)],
                               finite[:, 0])
    np.testing.assert_allclose(series[paths.psi_series("height")][:len(finite)],
                               finite[:, 1])


def _rewritten(model, tmp_path, **coupling):
    header, arrays = read_model(save_handover_model(tmp_path / "model.npz", model),
                                {"handover-model"})
    header["coupling"] = {**header["coupling"], **coupling}
    path = tmp_path / "edited.npz"
    np.savez(path, **{HEADER_KEY: np.array(json.dumps(header))}, **arrays)
    return path


def test_a_paper_bundle_round_trips_and_is_validated(paper, dataset, tmp_path):
    model, _ = paper
    loaded = load_handover_model(save_handover_model(tmp_path / "paper.npz", model))
    assert loaded.coupling_kind == "paper"
    trial = dataset.with_label("handover")[0]
    a, b = run_trial(model, trial.t, trial.leader), run_trial(loaded, trial.t, trial.leader)
    np.testing.assert_array_equal(a.column("desired"), b.column("desired"))
    np.testing.assert_array_equal(a.column("command"), b.column("command"))
    function = read_model(tmp_path / "paper.npz", {"handover-model"})[0]["coupling"][
        "coupling_function"]
    cases = [({"kind": "proximity"}, "earlier motor-resonance: retrain it"),
             ({"coupling_function": {**function, "height": None}},
              "height in the world frame.*retrain it"),
             ({"coupling_function": {**function, "center": [0.0, 0.0, 0.0]}},
              "must couple to the leader-handover DS"),
             ({"out_idx": [2, 3]}, "earlier motor-resonance: retrain it"),
             ({"beta": 0.0}, r"beta must be finite and in \(0, 100\]"),
             ({"grip_offset": [0.0, float("nan"), 0.0]}, "NaN is not a finite number"),
             ({"grip_offset": [0.0, 0.1]}, r"grip offset: expected shape \(3,\)")]
    for edit, match in cases:
        with pytest.raises(ModelFileError, match=match):
            load_handover_model(_rewritten(model, tmp_path, **edit))
    np.testing.assert_array_equal(loaded.grip_offset, model.grip_offset)
    header = read_model(tmp_path / "paper.npz", {"handover-model"})[0]
    del header["coupling"]["grip_offset"]
    path = tmp_path / "no_grip.npz"
    np.savez(path, **{HEADER_KEY: np.array(json.dumps(header))},
             **read_model(tmp_path / "paper.npz", {"handover-model"})[1])
    with pytest.raises(ModelFileError, match="earlier motor-resonance: retrain it"):
        load_handover_model(path)


def _read_epfl_gmm(text: str):
    """EPFL's text layout read back as its GMR class reads it: K, D, the priors, Mu as D rows
    of K, then K D x D covariances."""
    numbers = np.array(text.split(), dtype=float)
    K, D = int(numbers[0]), int(numbers[1])
    priors = numbers[2:2 + K]
    means = numbers[2 + K:2 + K + D * K].reshape(D, K).T
    covariances = numbers[2 + K + D * K:].reshape(K, D, D)
    return priors, means, covariances


def _gmr(gmm, n_in: int):
    """Textbook GMR of the last dimensions on the first ``n_in``, one query at a time."""
    priors, means, covariances = gmm

    def regress(x):
        weights, outputs = [], []
        for prior, mu, cov in zip(priors, means, covariances, strict=True):
            s_ii, s_oi = cov[:n_in, :n_in], cov[n_in:, :n_in]
            d = x - mu[:n_in]
            weights.append(prior * np.exp(-0.5 * d @ np.linalg.solve(s_ii, d))
                           / np.sqrt(np.linalg.det(2 * np.pi * s_ii)))
            outputs.append(mu[n_in:] + s_oi @ np.linalg.solve(s_ii, d))
        weights = np.array(weights) / np.sum(weights)
        return weights @ np.array(outputs)

    return regress


def test_the_epfl_export_runs_as_the_projects_coupled_ds(paper, dataset, tmp_path):
    model, _ = paper
    out = tmp_path / "cds"
    out.mkdir()
    for name, text in cds_text_files(model).items():
        (out / name).write_text(text)
    assert {path.name for path in out.iterdir()} == {"masterGMM.txt", "cplGMM.txt",
                                                      "slaveGMM.txt", "frames.json"}
    # Everything below comes from the files alone.
    frames = json.loads((out / "frames.json").read_text())
    assert frames["runnable"] is True and frames["coupling_gmm"]["inputs"] == 2
    h, x_f_star = (np.array(frames[part]["attractor_m"]) for part in ("master", "slave"))
    alpha, beta = frames["alpha"], frames["beta"]
    master = _gmr(_read_epfl_gmm((out / "masterGMM.txt").read_text()), 3)
    coupling = _gmr(_read_epfl_gmm((out / "cplGMM.txt").read_text()), 2)
    slave = _gmr(_read_epfl_gmm((out / "slaveGMM.txt").read_text()), 3)
    trial = next(tr for tr in dataset.with_label("handover") if tr.subject == "dyad08")
    leader0 = trial.leader[np.flatnonzero(np.all(np.isfinite(trial.leader), axis=1))[0]]
    follower0 = trial.follower[np.flatnonzero(np.all(np.isfinite(trial.follower), axis=1))[0]]
    dt, n_steps = 0.01, 300
    x_l, x_f = leader0 - h, follower0 - x_f_star
    leader, follower = [], []
    for _ in range(n_steps):
        leader.append(x_l + h)
        follower.append(x_f + x_f_star)
        desired = coupling(np.array([np.linalg.norm(x_l[:2]), x_l[2]]))
        x_f = x_f + dt * alpha * slave(beta * (x_f - desired))
        x_l = x_l + dt * master(x_l)
    run = cds_rollout(model.cds, follower0, dt, n_steps, x_master0=leader0)
    np.testing.assert_allclose(np.array(leader), run.master, rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.array(follower), run.slave, rtol=0, atol=1e-10)
    # The leader reaches the handover point and the follower moves: a rollout worth comparing.
    assert np.linalg.norm(run.master[-1] - h) < 0.5 * np.linalg.norm(leader0 - h)
    assert np.linalg.norm(run.slave[-1] - follower0) > 0.05
