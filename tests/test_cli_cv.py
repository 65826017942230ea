"""resonance cv end to end on a tiny dataset, on a Dask LocalCluster: folds that never share a
subject, the JSON schema, each fold's model file, and bad input."""

import json

import pytest
from _support import shipped_slice

from intent.training import TrainingOptions
from sim.cli import main
from sim.commands.cv import MAX_FOLD_NAME_CHARS, fold_model_name
from sim.commands.demo import SHIPPED_DATASET
from sim.data.folds import subject_folds
from sim.data.recordings import read_dataset, write_dataset
from sim.replay.cv import fold_specs
from sim.replay.evaluation import FRACTIONS

SUBJECTS = ("dyad01", "dyad02")


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory):
    return shipped_slice(tmp_path_factory.mktemp("tiny") / "data", SUBJECTS, 3)


def test_fold_specs_never_put_a_subject_on_both_sides():
    dataset = read_dataset(SHIPPED_DATASET)
    for folds in ("dataset", "subject", 3):
        held, _ = subject_folds(dataset, folds)
        specs = fold_specs(dataset.trials, held, training=TrainingOptions())
        assert sum(len(spec.test) for spec in specs) == len(dataset)
        for spec in specs:
            train = {tr.subject for tr in spec.train}
            assert {tr.subject for tr in spec.test} == set(spec.held_out)
            assert not train & set(spec.held_out)
            assert len(spec.train) + len(spec.test) == len(dataset)


def test_cv_on_a_dask_local_cluster(tiny_dataset, tmp_path, capsys, monkeypatch):
    from distributed import LocalCluster

    from intent.bundle import load_handover_model

    out, models = tmp_path / "cv.json", tmp_path / "models"
    monkeypatch.chdir(tiny_dataset.parent)  # the dataset named relative to here
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=None) as cluster:
        assert main(["cv", tiny_dataset.name, "--folds", "subject", "--components", "2",
                     "--peers", "promp", "--scheduler", cluster.scheduler_address,
                     "--json", str(out), "--out", str(models)]) == 0
    captured = capsys.readouterr()
    assert "[2/2] fold" in captured.err and "all 12 trials" in captured.out
    result = json.loads(out.read_text())
    held = [fold["held_out"] for fold in result["folds"]]
    assert held == [["dyad01"], ["dyad02"]]
    # The meeting coupling fits its gain by default (the JSON said null).
    assert result["settings"]["fit_gain"] is True
    for fold in result["folds"]:
        assert {trial["subject"] for trial in fold["trials"]} == set(fold["held_out"])
        assert set(fold["methods"]) == {"ours", "nearest_end_point", "promp"}
    pooled = result["pooled"]["methods"]
    assert list(pooled) == ["ours", "nearest_end_point", "promp"]
    for name, method in pooled.items():
        assert {"accuracy", "false_handover_rate", "decision_fraction_median", "hm",
                "accuracy_by_fraction"} <= set(method)
        assert list(method["accuracy_by_fraction"]) == [str(f) for f in FRACTIONS]
        assert (method["hm"] is None) == (name == "nearest_end_point")
    assert 0.0 <= pooled["ours"]["accuracy"] <= 1.0
    assert result["pooled"]["summary"]["trials"] == 12
    # The subject bootstrap: two held-out subjects, ours against each other method.
    intervals = result["pooled"]["intervals"]
    assert intervals["subjects"] == 2 and set(intervals["ours_minus"]) == {"nearest_end_point",
                                                                          "promp"}
    low, high = intervals["methods"]["ours"]["accuracy"]
    assert low <= pooled["ours"]["accuracy"] <= high
    assert "ours minus each method, 95% interval" in captured.out
    files = sorted(models.iterdir())
    assert [f.name for f in files] == ["fold1_dyad01.npz", "fold2_dyad02.npz"]
    for path, subjects in zip(files, held, strict=True):
        provenance = load_handover_model(path).provenance
        assert provenance["holdout_subjects"] == subjects and provenance["trials"] == 6
        # Absolute, as train records it: evaluate finds the peers' trials from anywhere.
        assert provenance["dataset"] == str(tiny_dataset.resolve())


def test_fold_model_names_are_file_names_whatever_the_subjects():
    """A subject with a slash once named a folder that did not exist: after the minutes of
    every fold's training, cv ended on an error, the JSON unwritten."""
    assert fold_model_name(0, ["dyad07", "dyad08"]) == "fold1_dyad07-dyad08.npz"
    assert fold_model_name(2, ["O'Brien/x", "Jürgen Müller"]) == "fold3_O_Brien_x-J_rgen_M_ller.npz"
    assert fold_model_name(1, ["张伟"]) == "fold2.npz"
    long = fold_model_name(0, [f"participant-{k:03d}-with-a-long-name" for k in range(40)])
    assert "/" not in long and len(long) == len("fold1_.npz") + MAX_FOLD_NAME_CHARS


def test_cv_bad_input_is_one_line_before_any_work(tiny_dataset, tmp_path, capsys):
    assert main(["cv", str(tiny_dataset), "--folds", "3"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "need 2 to 2 folds" in err[0]
    (tmp_path / "taken").mkdir()
    assert main(["cv", str(tiny_dataset), "--json", str(tmp_path / "taken")]) == 2
    assert "is a folder; expected a file name" in capsys.readouterr().err
    # A malformed scheduler address is refused by the parser, before any work.
    for address in ("bogus", "tcp://host", "http://host:80", "tcp://host:port"):
        with pytest.raises(SystemExit) as stopped:
            main(["cv", str(tiny_dataset), "--scheduler", address])
        assert stopped.value.code == 2
        assert "is not a Dask scheduler address" in capsys.readouterr().err
    # A fold whose training side has one place trial: once refused by its training, in a
    # worker, after the other folds' minutes, naming no dataset.
    few = tmp_path / "few"
    dataset = read_dataset(tiny_dataset)
    write_dataset(few, [tr for tr in dataset.trials
                        if tr.label == "handover" or tr.trial_id == "dyad02_t01"
                        or tr.subject == "dyad01"], dataset.metadata)
    assert main(["cv", str(few), "--folds", "subject"]) == 2
    assert (f"resonance cv: error: {few}, field 'subject': the fold holding out dyad01: "
            "training needs at least 2 handover trials with follower data and 2 place trials; "
            "its training side has 3 handover trials (3 with follower data) and 1 place "
            "trials") in capsys.readouterr().err
    (tiny_dataset / "folds.csv").write_text("subject,fold\ndyad01,a\nnobody,b\n")
    try:
        assert main(["cv", str(tiny_dataset)]) == 2
        assert "folds.csv, line 3, field 'subject': unknown subject" in capsys.readouterr().err
    finally:
        (tiny_dataset / "folds.csv").unlink()


def test_cv_trains_the_papers_coupling_when_asked(tiny_dataset, tmp_path, capsys):
    from intent.bundle import load_handover_model

    out, models = tmp_path / "cv.json", tmp_path / "models"
    assert main(["cv", str(tiny_dataset), "--folds", "subject", "--components", "2",
                 "--coupling", "paper", "--peers", "--workers", "1", "--json", str(out),
                 "--out", str(models)]) == 0
    err = capsys.readouterr().err
    report = json.loads(out.read_text())
    assert report["settings"]["coupling"] == "paper"
    # The paper coupling keeps its alpha = 1 by default (the JSON said null).
    assert report["settings"]["fit_gain"] is False
    assert {load_handover_model(path).coupling_kind for path in models.iterdir()} == {"paper"}
    # One training subject a fold: no calibration fold, the textbook SPRT. resonance train
    # warned of it; cv said nothing.
    assert [fold["calibration"]["calibrated"] for fold in report["folds"]] == [False, False]
    for subject in SUBJECTS:
        assert (f"resonance cv: warning: the fold holding out {subject} has no calibration"
                in err), err
    assert [fold["receding_handovers"] for fold in report["folds"]] == [[], []]
    assert "farther from the follower" not in err


def test_cv_warns_once_of_handovers_whose_leader_reaches_away(tiny_dataset, capsys):
    # As resonance train warns (tests/test_cli_intent.py), once for the trials any fold's
    # training found, each named once.
    from sim.commands.cv import _warn_receding

    folds = [{"receding_handovers": ["dyad02_t01"]},
             {"receding_handovers": ["dyad01_t01", "dyad02_t01"]}]
    _warn_receding(folds, read_dataset(tiny_dataset), tiny_dataset)
    (line,) = capsys.readouterr().err.splitlines()
    handovers = len(read_dataset(tiny_dataset).with_label("handover"))
    assert line.startswith(f"resonance cv: warning: {tiny_dataset}: in 2 of {handovers} "
                           "handover trials with follower data (dyad01_t01, dyad02_t01) the "
                           "leader's main motion ends farther from the follower")


def test_cv_stopped_by_sigterm_stops_its_folds_at_once(tiny_dataset, tmp_path):
    """SIGTERM of ``cv --workers 2`` (a supervisor's stop, ``timeout``) reaches this process
    alone: the pool's exit waited for every fold before the process could end (minutes on
    the shipped dataset). The pool now cancels what is queued and terminates its workers:
    the command ends in seconds with one line and exit code 130, no worker left behind."""
    import signal
    import subprocess
    import sys
    import time

    cv = subprocess.Popen([sys.executable, "-m", "sim.cli", "cv", str(tiny_dataset), "--folds",
                           "subject", "--components", "2", "--peers", "--workers", "2",
                           "--json", str(tmp_path / "cv.json")],
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    children = f"/proc/{cv.pid}/task/{cv.pid}/children"
    try:
        deadline = time.monotonic() + 60.0
        # Both folds' workers started: the pool is at work.
        while len(open(children).read().split()) < 3:  # the Manager and two workers
            assert cv.poll() is None and time.monotonic() < deadline, "no folds started"
            time.sleep(0.05)
        workers = [int(pid) for pid in open(children).read().split()]
        time.sleep(1.0)
        stopped = time.monotonic()
        cv.send_signal(signal.SIGTERM)
        _, err = cv.communicate(timeout=60.0)
        took = time.monotonic() - stopped
    finally:
        cv.kill()
        cv.wait()
    assert cv.returncode == 130 and err.strip().splitlines()[-1] == "resonance cv: interrupted"
    assert took < 5.0, f"cv took {took:.1f} s to stop"
    assert not (tmp_path / "cv.json").exists()
    assert all(_ended(pid) for pid in workers)


def _ended(pid: int) -> bool:
    """Whether process ``pid`` has ended (gone, or a zombie no one reaped) within 5 s."""
    import time

    deadline = time.monotonic() + 5.0
    while time.monotonic() < deadline:
        try:
            with open(f"/proc/{pid}/status") as status:
                if "zombie" in status.read():
                    return True
        except FileNotFoundError:
            return True
        time.sleep(0.05)
    return False
