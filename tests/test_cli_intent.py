"""train, evaluate, export-cds and bench pipeline end to end on a small slice of the data; every
command's --help."""

import json

import pytest
from _support import shipped_slice

from sim.cli import main
from sim.data.recordings import Trial, read_dataset, write_dataset

SUBJECTS = ("dyad01", "dyad02", "dyad03")


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    return shipped_slice(tmp_path_factory.mktemp("small") / "data", SUBJECTS, 3)


@pytest.fixture(scope="module")
def trained(small_dataset, tmp_path_factory):
    model = tmp_path_factory.mktemp("model") / "model.npz"
    assert main(["train", str(small_dataset), "-o", str(model), "--components", "2",
                 "--holdout", "dyad03"]) == 0
    return model


def test_train_writes_a_model_and_prints_a_summary(trained, capsys):
    from intent.bundle import load_handover_model

    model = load_handover_model(trained)
    assert model.provenance["holdout_subjects"] == ["dyad03"]
    assert len(model.provenance["dataset_sha256"]) == 64
    summary = model.provenance["training_summary"]
    assert summary["models"]["leader_handover"]["max_sym_eig"] < 0
    assert summary["calibration"]["stopping_safety"] == "partner"
    # Two training partners: too few to predict a new one's risk, so the count decided.
    assert all(r["partner_risk"] is None for r in summary["calibration"]["held_out_replays"])
    # Every leader reaches toward its follower.
    assert summary["receding_handovers"] == []


def test_train_no_adapt_writes_a_model_that_reads_every_movement_alone(small_dataset, tmp_path,
                                                                        capsys):
    from intent.bundle import load_handover_model

    path = tmp_path / "plain.npz"
    assert main(["train", str(small_dataset), "-o", str(path), "--components", "2",
                 "--holdout", "dyad03", "--no-adapt", "--safety", "count"]) == 0
    out = capsys.readouterr().out
    assert "no adaptation to the partner" in out and "risk for a new partner" not in out
    model = load_handover_model(path)
    assert model.recognizer.partner_prior is None
    calibration = model.provenance["training_summary"]["calibration"]
    # Only "none" was tried; safety by the count alone, no risk estimated.
    assert list(calibration["held_out_partner"]) == ["none"]
    assert calibration["stopping_safety"] == "count"
    assert all(r["partner_risk"] is None for r in calibration["held_out_replays"])


def test_evaluate_json_schema(trained, small_dataset, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(trained), str(small_dataset), "--subjects", "dyad03",
                 "--peers", "promp", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert len(result["trials"]) == 6
    for record in result["trials"]:
        assert {"trial_id", "label", "decision", "decision_time", "coupling_rmse_m"} <= set(record)
        assert record["decision"] in ("undecided", "handover", "place")
        assert (record["coupling_rmse_m"] is None) == (record["label"] == "place")
        final = record["final_distance_to_leader_m"]
        assert (final is None) == (record["label"] == "place")
        if final is not None:
            # The generated follower ends near the leader's hand, as the recorded one does.
            assert 0.0 < final < 0.5 and 0.0 < record["recorded_final_distance_to_leader_m"] < 0.5
    summary = result["summary"]
    assert summary["final_distance_to_leader_m"]["median"] > 0.0
    assert set(summary["accuracy_by_fraction"]) == {"ours", "nearest_end_point"}
    assert 0.0 <= summary["accuracy"] <= 1.0
    assert summary["by_subject"]["dyad03"]["accuracy"] == summary["accuracy"]
    # The peers beside ours, trained on the model's own training trials (dyad01, dyad02).
    assert list(summary["methods"]) == ["ours", "nearest_end_point", "promp"]
    assert summary["methods"]["ours"]["accuracy"] == summary["accuracy"]
    assert summary["methods"]["ours"]["accuracy_by_fraction"] == summary[
        "accuracy_by_fraction"]["ours"]
    assert all(set(r["methods"]) == set(summary["methods"]) for r in result["trials"])
    printed = capsys.readouterr()
    assert "nearest_end_point" in printed.out and "promp" in printed.out
    # Minutes of tuning were silent until the first peer was done.
    assert printed.err.index("training the peers (promp) on the model's 12 training trials") < (
        printed.err.index("trained peer: interaction ProMPs"))


def test_export_cds_and_bench_pipeline(trained, small_dataset, tmp_path, capsys):
    # An earlier export of a paper-coupling model in the folder: its cplGMM.txt was left beside
    # the new model's DS, where a robot stack would read the two as one model.
    (tmp_path / "cds").mkdir()
    (tmp_path / "cds" / "cplGMM.txt").write_text("an earlier model's coupling\n")
    assert main(["export-cds", str(trained), "-o", str(tmp_path / "cds")]) == 0
    # A meeting-coupling model: its DS, and a plain word that its coupling is not EPFL's.
    assert {path.name for path in (tmp_path / "cds").iterdir()} == {
        "masterGMM.txt", "slaveGMM.txt", "meetingGMM.txt", "frames.json"}
    err = capsys.readouterr().err
    assert "the meeting coupling is not an EPFL coupling" in err
    assert f"removed {tmp_path / 'cds' / 'cplGMM.txt'} of an earlier export" in err
    # A link at a file's name (frames.json to the model) overwrote the model itself; a
    # folder at one stopped the export after masterGMM.txt, an earlier export left mixed.
    model = tmp_path / "model.npz"
    model.write_bytes(trained.read_bytes())
    (tmp_path / "linked").mkdir()
    (tmp_path / "linked" / "frames.json").symlink_to(model)
    assert main(["export-cds", str(model), "-o", str(tmp_path / "linked")]) == 0
    assert model.read_bytes() == trained.read_bytes()
    assert not (tmp_path / "linked" / "frames.json").is_symlink()
    before = (tmp_path / "cds" / "masterGMM.txt").read_text()
    (tmp_path / "cds" / "masterGMM.txt").write_text("an earlier export\n")
    (tmp_path / "cds" / "frames.json").unlink()
    (tmp_path / "cds" / "frames.json").mkdir()
    capsys.readouterr()
    assert main(["export-cds", str(trained), "-o", str(tmp_path / "cds")]) == 2
    assert "frames.json: is a folder" in _one_line_error(capsys, "export-cds")
    assert (tmp_path / "cds" / "masterGMM.txt").read_text() == "an earlier export\n" != before
    assert not list((tmp_path / "cds").glob(".*.partial"))
    out = tmp_path / "bench.json"
    assert main(["bench", "pipeline", "--model", str(trained), "--dataset", str(small_dataset),
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["steps"] > 1000 and result["median_us"] > 0
    assert result["machine"]["cores"] >= 1 and "measured on: " in capsys.readouterr().out


def test_bench_peers_times_a_decision_of_each_beside_ours(trained, tmp_path, capsys):
    """The cost of one decision of ours and of the ProMPs (fitted on the model's training
    subjects, timed on its held-out dyad03), as a multiple of ours' step and a share of a
    core at the rate each decides."""
    out = tmp_path / "peers.json"
    assert main(["bench", "peers", "--model", str(trained), "--peers", "promp", "--basis", "5",
                 "--json", str(out)]) == 0
    printed = capsys.readouterr()
    assert "on the model's 12 training trials, timing every method on 6 held-out" in (
        printed.err)
    result = json.loads(out.read_text())
    assert set(result) == {"ours", "promp", "settings", "machine"}
    ours, promp = result["ours"], result["promp"]
    assert ours["trials"] == promp["trials"] == 6 and ours["ours_steps"] is None
    assert promp["decisions_per_s"] == 20.0
    assert ours["decisions_per_s"] == pytest.approx(120, rel=0.01)  # times to 0.1 ms
    assert promp["ours_steps"] == pytest.approx(promp["decision_us"] / ours["decision_us"])
    for m in (ours, promp):
        assert m["decision_us"] > 0
        assert m["core_share"] == pytest.approx(m["decision_us"] * 1e-6 * m["decisions_per_s"])
    assert result["settings"]["promp"]["n_weights_per_dim"] == 5
    assert printed.out.splitlines()[0].split() == ["method", "one", "decision", "x", "ours",
                                                   "decisions/s", "core"]


def test_bench_peers_needs_the_models_training_dataset(small_model, tmp_path, capsys):
    from intent.bundle import save_handover_model

    model = save_handover_model(tmp_path / "m.npz", small_model)  # provenance: a seed only
    assert main(["bench", "peers", "--model", str(model)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"resonance bench peers: error: {model}: cannot fit the peers: the model's "
                   "training dataset None is not here"]


def _sub_commands(parser, words=()):
    """Every (sub-)sub-command's words and parser under ``parser``."""
    import argparse

    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, sub in action.choices.items():
                yield from _sub_commands(sub, (*words, name))
    if words:
        yield " ".join(words), parser


def _commands():
    from sim.cli import build_parser

    return [pytest.param(words, parser, id=words) for words, parser in
            _sub_commands(build_parser())]


@pytest.mark.parametrize("words, parser", _commands())
def test_every_argument_of_every_command_has_help(words, parser):
    """``--help`` explains each argument (export-cds's MODEL and -o, bench live's and soak's
    --model had none)."""
    import argparse

    bare = [action.option_strings[0] if action.option_strings else action.metavar
            for action in parser._actions
            if not action.help and not isinstance(action, (argparse._HelpAction,
                                                           argparse._SubParsersAction))]
    assert not bare, f"resonance {words}: no help for {', '.join(bare)}"


def test_live_human_help_is_the_publishers_help(tmp_path, capsys):
    """``live MODEL --human ... --help`` shows what ``--human`` takes (the child's help went
    to a discarded stdout: nothing was printed), before the model is read."""
    with pytest.raises(SystemExit) as exit_:
        main(["live", str(tmp_path / "missing.npz"), "--human", "--rate", "30", "--help"])
    assert exit_.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: resonance human") and "--synthetic" in out


def test_bad_inputs_are_one_line_errors(trained, small_dataset, tmp_path, capsys):
    (tmp_path / "junk.npz").write_text("not a model")
    assert main(["evaluate", str(tmp_path / "junk.npz"), str(small_dataset)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "junk.npz: not a model file" in err[0]
    assert main(["train", str(small_dataset), "-o", str(tmp_path / "m.npz"),
                 "--holdout", "nobody"]) == 2
    assert "unknown test subject(s) nobody" in capsys.readouterr().err


def _command(argv) -> str:
    """The subcommand ``argv`` runs, as its errors name it (``dataset stats``)."""
    from sim.cli import build_parser, command_path

    return command_path(build_parser().parse_args(argv))


def _one_line_error(capsys, command, warnings=False):
    """The one error line of ``resonance command`` (``warnings``: after warning lines)."""
    err = capsys.readouterr().err.strip().splitlines()
    if warnings:
        err = [line for line in err if not line.startswith(f"resonance {command}: warning:")]
    assert len(err) == 1 and err[0].startswith(f"resonance {command}: error:"), err
    return err[0]


def _subset(root, out, keep):
    """A copy of the dataset at ``root`` with only the trials ``keep(trial)`` selects."""
    dataset = read_dataset(root)
    write_dataset(out, [trial for trial in dataset.trials if keep(trial)], dataset.metadata)
    return out


@pytest.mark.parametrize("case, keep, match", [
    ("one label", lambda tr: tr.label == "handover", "0 place trials"),
    ("one trial", lambda tr: tr.trial_id.endswith("_t01") and tr.subject == "dyad01",
     "training needs at least 2 handover trials"),
])
def test_train_on_a_dataset_it_cannot_learn_from_is_a_one_line_error(
        small_dataset, tmp_path, capsys, case, keep, match):
    data = _subset(small_dataset, tmp_path / "data", keep)
    assert main(["train", str(data), "-o", str(tmp_path / "m.npz")]) == 2
    err = _one_line_error(capsys, "train")
    # The dataset is named (the line once began "field 'label'", naming no folder).
    assert match in err and err.startswith(f"resonance train: error: {data}, field 'label': ")
    assert not (tmp_path / "m.npz").exists()


def test_train_refuses_a_trial_whose_leader_does_not_move(small_dataset, tmp_path, capsys):
    """A trial whose leader wrist stands still (a dead marker, a take of nothing) trained
    without a word, a demonstration of nothing; it is now refused, naming its file."""
    import dataclasses

    import numpy as np

    dataset = read_dataset(small_dataset)
    still = dataset.trials[0]
    frozen = dataclasses.replace(still, leader=np.broadcast_to(still.leader[0],
                                                               still.leader.shape).copy())
    data = write_dataset(tmp_path / "data", [frozen, *dataset.trials[1:]], dataset.metadata)
    assert main(["train", str(data), "-o", str(tmp_path / "m.npz")]) == 2
    err = _one_line_error(capsys, "train")
    assert (f"{data / 'trials' / (still.trial_id + '.csv')}, field 'leader': the leader moves 0 "
            "mm over the whole trial") in err
    assert not (tmp_path / "m.npz").exists()


def _with_retraction(trial):
    """``trial`` going on after its end as a KTH recording does: the leader holds 0.3 s, then
    goes back to where it started in 0.4 s (minimum jerk, about 1.9 times the mean speed),
    faster than its reach, the follower still."""
    import dataclasses

    import numpy as np

    dt = float(np.median(np.diff(trial.t)))
    hold, back = np.arange(1, round(0.3 / dt) + 1), np.arange(1, round(0.4 / dt) + 1)
    s = back / back.size
    shape = (10 * s**3 - 15 * s**4 + 6 * s**5)[:, None]
    leader = np.vstack([trial.leader, np.repeat(trial.leader[-1:], hold.size, axis=0),
                        trial.leader[-1] + shape * (trial.leader[0] - trial.leader[-1])])
    added = hold.size + back.size
    follower = np.vstack([trial.follower, np.repeat(trial.follower[-1:], added, axis=0)])
    t = np.concatenate([trial.t, trial.t[-1] + dt * np.arange(1, added + 1)])
    return dataclasses.replace(trial, t=t, leader=leader, follower=follower)


def test_train_warns_of_handovers_whose_leader_reaches_away_from_the_follower(
        small_dataset, tmp_path, capsys):
    """A recording that went on after the exchange, its leader's retraction faster than the
    reach, was learned as a reach to the rest pose, without a word."""
    from intent.bundle import load_handover_model

    dataset = read_dataset(small_dataset)
    receding = {tr.trial_id for tr in dataset.with_label("handover") if tr.subject == "dyad01"}
    trials = [_with_retraction(tr) if tr.trial_id in receding else tr for tr in dataset.trials]
    data = write_dataset(tmp_path / "data", trials, dataset.metadata)
    assert main(["train", str(data), "-o", str(tmp_path / "m.npz"), "--components",
                 "2"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines()
                if "farther from the follower" in line]
    assert len(warnings) == 1 and warnings[0].startswith(
        f"resonance train: warning: {data}: in 3 of 9 handover trials with follower data (")
    assert all(trial_id in warnings[0] for trial_id in receding)
    summary = load_handover_model(tmp_path / "m.npz").provenance["training_summary"]
    records = summary["receding_handovers"]
    assert {record["trial"] for record in records} == receding
    assert all(record["to_m"] > record["from_m"] for record in records)


def test_train_without_follower_columns_is_a_one_line_error(small_dataset, tmp_path, capsys):

    dataset = read_dataset(small_dataset)
    leaders = [Trial(tr.trial_id, tr.label, tr.subject, tr.t, tr.leader) for tr in dataset.trials]
    write_dataset(tmp_path / "data", leaders, dataset.metadata)
    assert main(["train", str(tmp_path / "data"), "-o", str(tmp_path / "m.npz")]) == 2
    assert "(0 with follower data)" in _one_line_error(capsys, "train")
    # Every subject held out: the dataset is named, not only the field.
    assert main(["train", str(small_dataset), "-o", str(tmp_path / "m.npz"), "--holdout",
                 *SUBJECTS]) == 2
    assert f"{small_dataset}, field 'subject': every subject is in the test set" in (
        _one_line_error(capsys, "train"))


def test_evaluate_may_name_every_subject_of_the_dataset(trained, small_dataset, tmp_path):
    out = tmp_path / "all.json"
    assert main(["evaluate", str(trained), str(small_dataset), "--subjects", *SUBJECTS,
                 "--peers", "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert len(result["trials"]) == 18
    assert list(result["summary"]["methods"]) == ["ours", "nearest_end_point"]


def test_evaluate_warns_when_it_scores_the_models_training_trials(trained, small_dataset,
                                                                 tmp_path, capsys):
    """On the training dataset without --subjects: one warning (12 of the 18 trials are of
    dyad01 and dyad02, trained on), naming the held-out subject; the held-out trials alone
    get none. The warning once looked only at the whole dataset's content hash: a copy with
    one trial fewer (or one key more in its dataset.json) scored the same training trials as
    held out, without a word; each trial's fingerprint is now matched."""
    argv = ["evaluate", str(trained), str(small_dataset), "--peers"]
    assert main(argv) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert warnings == ["resonance evaluate: warning: 12 of the 18 trials are the model's "
                        "training trials; for a held-out score give --subjects dyad03"]
    assert main([*argv, "--subjects", "dyad03"]) == 0
    assert "warning" not in capsys.readouterr().err
    other = _subset(small_dataset, tmp_path / "other", lambda tr: tr.trial_id != "dyad01_t01")
    assert main(["evaluate", str(trained), str(other), "--peers"]) == 0
    assert "warning: 11 of the 17 trials are the model's training trials" in (
        capsys.readouterr().err)


def test_evaluate_and_replay_warn_of_trials_sampled_off_the_training_rate(trained,
                                                                         small_dataset,
                                                                         tmp_path, capsys):
    """The evidence accumulates per sample: a model trained at 120 Hz run on 60 Hz trials
    misses handovers, one trained at 60 Hz on 120 Hz ones takes placements for handovers.
    Nothing said so."""
    dataset = read_dataset(small_dataset)
    halved = [Trial(tr.trial_id, tr.label, tr.subject, tr.t[::2], tr.leader[::2],
                    None if tr.follower is None else tr.follower[::2])
              for tr in dataset.trials if tr.subject == "dyad03"]
    write_dataset(tmp_path / "60hz", halved, dataset.metadata)
    for argv in (["evaluate", str(trained), str(tmp_path / "60hz"), "--peers"],
                 ["replay", str(trained), str(tmp_path / "60hz" / "trials" / "dyad03_t01.csv")]):
        assert main(argv) == 0
        warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
        assert warnings == [f"resonance {argv[0]}: warning: the trials are sampled at 60 Hz, "
                            "the model was trained at 120 Hz: its evidence accumulates per "
                            "sample, so handovers may be missed; resample the trials or train "
                            "at their rate"], warnings
    assert main(["evaluate", str(trained), str(small_dataset), "--subjects", "dyad03",
                 "--peers"]) == 0
    assert "warning" not in capsys.readouterr().err
    # Each trial's rate counts: one median over a mixed set named a rate no trial had, or
    # none at all where most trials were at the training rate.
    own = [tr for tr in dataset.trials if tr.subject == "dyad03"]
    mixed = own + [Trial(f"{tr.trial_id}_60", tr.label, tr.subject, tr.t, tr.leader,
                         tr.follower) for tr in halved[:2]]
    write_dataset(tmp_path / "mixed", mixed, dataset.metadata)
    assert main(["evaluate", str(trained), str(tmp_path / "mixed"), "--peers"]) == 0
    assert (f"warning: 2 of the {len(mixed)} trials are sampled at 60 Hz, the model was "
            "trained at 120 Hz") in capsys.readouterr().err


def test_a_trial_written_again_keeps_its_fingerprint():
    """The fingerprint hashed the exact float64 bits: a Motive import's times (microseconds)
    written again at the writer's default 0.1 ms changed every one, and the warning that
    evaluate scores the model's training trials was lost."""
    import numpy as np

    from intent.provenance import trial_fingerprint

    t = np.arange(100) / 120.0 + 3.000000123
    leader = np.linspace([0.1, -0.3, 0.8], [0.3, 0.0, 1.0], 100)
    assert trial_fingerprint(t, leader) == trial_fingerprint(np.round(t, 4),
                                                             np.round(leader, 5))
    assert trial_fingerprint(t, leader) != trial_fingerprint(t, leader + 1e-4)


@pytest.mark.parametrize("case, subjects, keep, why", [
    ("one subject", ("dyad01",), lambda tr: True,
     "handover trials of dyad01 only; place trials of dyad01 only"),
    # A calibration fold without place trials once ended the training on a traceback.
    ("placements of one subject", ("dyad01", "dyad02"),
     lambda tr: tr.label == "handover" or tr.subject == "dyad01", "place trials of dyad01 only"),
])
def test_train_without_calibration_folds_says_so(tmp_path, capsys, case, subjects, keep, why):
    """Too few subjects performing an action leave no subject-wise calibration fold: the
    model's recognizer is the textbook SPRT (tau 1, scale 1, Wald's thresholds). The summary
    once just left its calibration line out; now it says so, and one warning line on stderr."""
    data = _subset(shipped_slice(tmp_path / "all", subjects, 3), tmp_path / "data", keep)
    assert main(["train", str(data), "-o", str(tmp_path / "m.npz"), "--components", "2",
                 "--workers", "1"]) == 0
    captured = capsys.readouterr()
    warnings = [line for line in captured.err.splitlines() if "warning" in line]
    assert warnings == [f"resonance train: warning: {data}: {why}; no calibration on held-out "
                        "subjects (it needs each action from at least 2 subjects, split so "
                        "that every fold trains on both): the recognizer is the textbook "
                        "SPRT, overconfident for a new partner"]
    assert "\ncalibration: none (it needs each action from at least 2 subjects, split" in (
        captured.out)
    assert "tau 1.0 samples, evidence scale 1.000" in captured.out


def test_train_on_two_handovers_writes_its_model(tmp_path, capsys):
    """The smallest dataset training takes (two dyads, one trial of each action): the
    follower's rollout at the highest speed gain diverged, and the model's JSON header, NaN
    in it, ended the command on a traceback after the training."""
    data = tmp_path / "data"
    assert main(["dataset", "synth", str(data), "--dyads", "2", "--trials-per-label", "1"]) == 0
    assert main(["train", str(data), "-o", str(tmp_path / "m.npz"), "--workers", "1"]) == 0
    captured = capsys.readouterr()
    assert "Traceback" not in captured.err and "Warning" not in captured.err
    assert f"wrote {tmp_path / 'm.npz'}" in captured.out


def test_a_dataset_not_aligned_is_warned_of_by_train_evaluate_cv_and_replay(
        trained, small_dataset, tmp_path, capsys):
    """A dataset imported with --no-align (+y not from leader to follower, as every model
    takes it) was trained on and evaluated without a word: now one warning line, naming its
    dataset.json, before the work (train and cv here stopped right after it by an error)."""
    import numpy as np

    from sim.data.importers.frames import frame_metadata

    dataset = read_dataset(small_dataset)
    frame = frame_metadata(np.eye(3), "OptiTrack Motive export (Y up)",
                           "not aligned: the export's horizontal axes are kept", aligned=False)
    raw = write_dataset(tmp_path / "raw", dataset.trials, {**dataset.metadata, "frame": frame})
    warning = (f"warning: {raw / 'dataset.json'}: the frame is not aligned (imported with "
               "--no-align)")
    assert main(["evaluate", str(trained), str(raw), "--subjects", "dyad03", "--peers"]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and warnings[0].startswith(f"resonance evaluate: {warning}")
    assert main(["train", str(raw), "-o", str(tmp_path / "m.npz"), "--holdout",
                 *SUBJECTS]) == 2
    assert capsys.readouterr().err.startswith(f"resonance train: {warning}")
    assert main(["cv", str(raw), "--folds", "9"]) == 2
    assert capsys.readouterr().err.startswith(f"resonance cv: {warning}")
    # replay, where the robot stands on that +y: of the dataset, and of trial files in it.
    assert main(["replay", str(trained), str(raw), "--subjects", "nobody"]) == 2
    assert capsys.readouterr().err.startswith(f"resonance replay: {warning}")
    trial_files = sorted((raw / "trials").glob("*.csv"))[:2]
    assert main(["replay", str(trained), *map(str, trial_files)]) == 0
    warnings = [line for line in capsys.readouterr().err.splitlines() if "warning" in line]
    assert len(warnings) == 1 and warnings[0].startswith(f"resonance replay: {warning}")


def test_evaluate_refuses_a_subject_the_dataset_lacks(trained, small_dataset, capsys):
    assert main(["evaluate", str(trained), str(small_dataset), "--subjects", "nobody"]) == 2
    # The dataset is named (the line once began "field 'subject'", naming no folder).
    assert f"{small_dataset}, field 'subject': unknown subject(s) nobody" in (
        _one_line_error(capsys, "evaluate"))


@pytest.mark.parametrize("command", ["train", "evaluate", "stats"])
def test_a_non_utf8_byte_in_a_trial_is_one_line_naming_file_and_line(
        trained, small_dataset, tmp_path, capsys, command):
    data = _subset(small_dataset, tmp_path / "data", lambda tr: True)
    trial = sorted((data / "trials").glob("*.csv"))[0]
    lines = trial.read_bytes().split(b"\n")
    lines[4] = lines[4].replace(b",", b"\xe9,", 1)
    trial.write_bytes(b"\n".join(lines))
    argv = {"train": ["train", str(data), "-o", str(tmp_path / "m.npz")],
            "evaluate": ["evaluate", str(trained), str(data)],
            "stats": ["dataset", "stats", str(data)]}[command]
    assert main(argv) == 2
    err = _one_line_error(capsys, _command(argv))
    assert f"{trial}, line 5: byte 0xe9 is not utf-8 text" in err


@pytest.mark.parametrize("argv, match", [
    (["train", "DATA", "-o", "FOLDER"], "FOLDER: is a folder; expected a file name"),
    (["train", "DATA", "-o", "FILE/m.npz"], "FILE: exists and is not a folder"),
    (["evaluate", "MODEL", "DATA", "--json", "FOLDER"], "FOLDER: is a folder"),
    (["export-cds", "MODEL", "-o", "FILE"], "FILE: exists and is not a folder"),
    (["dataset", "stats", "DATA", "--json", "FOLDER"], "FOLDER: is a folder"),
    (["plot", "--dataset", "DATA", "-o", "FILE"], "FILE: exists and is not a folder"),
])
def test_output_paths_are_checked_before_any_work(trained, small_dataset, tmp_path, capsys,
                                                  argv, match):
    (tmp_path / "FOLDER").mkdir()
    (tmp_path / "FILE").write_text("already here")
    names = {"DATA": str(small_dataset), "MODEL": str(trained)}
    argv = [names.get(a, str(tmp_path / a) if a.isupper() or "/" in a else a) for a in argv]
    assert main(argv) == 2
    err = _one_line_error(capsys, _command(argv))
    assert match.replace("FOLDER", str(tmp_path / "FOLDER")).replace(
        "FILE", str(tmp_path / "FILE")) in err
    # Refused before the work: no progress was reported, nothing was written.
    assert "done:" not in err and (tmp_path / "FILE").read_text() == "already here"


@pytest.mark.parametrize("command", ["stats", "replay"])
def test_outputs_in_a_new_folder_are_written_there(trained, small_dataset, tmp_path, capsys,
                                                   command):
    # The folder was checked as one that can be made, then never made: the write at the end
    # failed (Rerun's: a traceback) after the work was done.
    new = tmp_path / "new folder" / "ü"
    trial = str(small_dataset / "trials" / f"{read_dataset(small_dataset).trials[0].trial_id}"
                ".csv")
    argv = {"stats": ["dataset", "stats", str(small_dataset), "--json", str(new / "s.json")],
            "replay": ["replay", str(trained), trial, "--json", str(new / "r.json"),
                       "--trace", str(new / "t" / "r.rrd")]}[command]
    assert main(argv) == 0
    if command == "replay":
        # The viewer's command line, to be pasted: the path with a space quoted.
        assert f"(open it with: rerun '{new / 't' / 'r.rrd'}')" in capsys.readouterr().err
    capsys.readouterr()
    written = sorted(path.relative_to(new).as_posix() for path in new.rglob("*.*"))
    assert written == {"stats": ["s.json"], "replay": ["r.json", "t/r.rrd"]}[command]
    assert json.loads((new / written[0]).read_text())


@pytest.mark.parametrize("argv, match", [
    (["replay", "MODEL", "TRIAL", "--json", "TRIAL"], "TRIAL: is an input of this command"),
    (["evaluate", "MODEL", "DATA", "--json", "MODEL"], "MODEL: is an input of this command"),
    (["dataset", "stats", "DATA", "--json", "DATA/manifest.csv"],
     "DATA/manifest.csv: is a file of the dataset DATA, an input of this command"),
    (["train", "DATA", "-o", "TRIAL"], "TRIAL: is a file of the dataset DATA, an input"),
    (["replay", "MODEL", "TRIAL", "--json", "DATA/manifest.csv"],
     "DATA/manifest.csv: is a file of the dataset DATA, an input"),
    (["replay", "MODEL", "TRIAL", "--json", "OUT", "--trace", "OUT"],
     "OUT: is given twice, as --json and as --trace"),
])
def test_an_output_that_would_replace_an_input_is_refused(trained, small_dataset, tmp_path,
                                                          capsys, argv, match):
    # Each once wrote its results over the recording, the model or the manifest.
    data = _subset(small_dataset, tmp_path / "data", lambda tr: True)
    trial = data / "trials" / f"{read_dataset(data).trials[0].trial_id}.csv"
    model = tmp_path / "model.npz"
    model.write_bytes(trained.read_bytes())
    names = {"MODEL": model, "DATA": data, "TRIAL": trial, "OUT": tmp_path / "out"}
    before = {path: path.read_bytes() for path in (model, trial, data / "manifest.csv")}
    argv = [a.replace("DATA", str(data)) if a.startswith("DATA") else str(names.get(a, a))
            for a in argv]
    assert main(argv) == 2
    err = _one_line_error(capsys, _command(argv))
    for name, path in names.items():
        match = match.replace(name, str(path))
    assert match in err
    assert all(path.read_bytes() == content for path, content in before.items())


def test_an_unwritable_output_is_one_line(small_dataset, tmp_path, capsys):
    import os

    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who can write anywhere")
        assert main(["train", str(small_dataset), "-o", str(locked / "m.npz")]) == 2
        assert "the folder is not writable" in _one_line_error(capsys, "train")
    finally:
        locked.chmod(0o700)


@pytest.mark.parametrize("command", ["evaluate", "stats", "plot"])
def test_a_one_sample_trial_is_named(trained, small_dataset, tmp_path, capsys, command):

    dataset = read_dataset(small_dataset)
    first = dataset.trials[0]
    short = Trial("short_one", "place", first.subject, first.t[:1], first.leader[:1])
    write_dataset(tmp_path / "data", [*dataset.trials, short], dataset.metadata)
    data = str(tmp_path / "data")
    argv = {"evaluate": ["evaluate", str(trained), data],
            "stats": ["dataset", "stats", data],
            "plot": ["plot", "--dataset", data, "-o", str(tmp_path / "figs")]}[command]
    assert main(argv) == 2
    # (evaluate warns first that the dataset holds the model's training trials)
    err = _one_line_error(capsys, _command(argv), warnings=command == "evaluate")
    assert str(tmp_path / "data" / "trials" / "short_one.csv") in err
    # Refused by the reader, as every command refuses it (replay took it for undecided).
    assert "line 2, field 'leader_x': one leader sample" in err


def test_a_model_trained_on_a_relative_path_finds_its_dataset_from_anywhere(
        small_dataset, tmp_path, monkeypatch):
    # The provenance kept "data" as typed: evaluate run from another folder left the peers out
    # ("the model's training dataset 'data' is not here"); it is now recorded absolute, which
    # is what evaluate looks the training trials up by (test_evaluate_says_when_the_peers_...).
    from intent.bundle import load_handover_model

    data = _subset(small_dataset, tmp_path / "data", lambda tr: tr.subject != "dyad03")
    monkeypatch.chdir(tmp_path)
    assert main(["train", "data", "-o", "m.npz", "--components", "2", "--no-fit-gain"]) == 0
    assert load_handover_model(tmp_path / "m.npz").provenance["dataset"] == str(data)
    assert data.is_absolute()


def test_evaluate_says_when_the_peers_cannot_be_trained(trained, small_dataset, tmp_path,
                                                        capsys):
    import dataclasses

    from intent.bundle import load_handover_model, save_handover_model

    model = load_handover_model(trained)
    moved = dataclasses.replace(model, provenance={**model.provenance,
                                                   "dataset": str(tmp_path / "gone")})
    path = save_handover_model(tmp_path / "moved.npz", moved)
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(path), str(small_dataset), "--subjects", "dyad03",
                 "--json", str(out)]) == 0
    assert "peers left out: the model's training dataset" in capsys.readouterr().err
    assert list(json.loads(out.read_text())["summary"]["methods"]) == ["ours",
                                                                      "nearest_end_point"]
