"""train, evaluate, export-cds and bench pipeline end to end on a small slice of the data."""

import json

import pytest

from sim.cli import main
from sim.commands.demo import SHIPPED_DATASET
from sim.recordings import read_dataset, write_dataset

SUBJECTS = ("dyad01", "dyad02", "dyad03")


@pytest.fixture(scope="module")
def small_dataset(tmp_path_factory):
    dataset = read_dataset(SHIPPED_DATASET)
    keep = []
    for subject in SUBJECTS:
        for label in ("handover", "place"):
            keep += [tr for tr in dataset.with_label(label) if tr.subject == subject][:3]
    root = tmp_path_factory.mktemp("small") / "data"
    write_dataset(root, keep, dataset.metadata)
    return root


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


def test_evaluate_json_schema(trained, small_dataset, tmp_path, capsys):
    out = tmp_path / "eval.json"
    assert main(["evaluate", str(trained), str(small_dataset), "--subjects", "dyad03",
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert len(result["trials"]) == 6
    for record in result["trials"]:
        assert {"trial_id", "label", "decision", "decision_time", "coupling_rmse_m"} <= set(record)
        assert record["decision"] in ("undecided", "handover", "place")
        assert (record["coupling_rmse_m"] is None) == (record["label"] == "place")
    summary = result["summary"]
    assert set(summary["accuracy_by_fraction"]) == {"ours", "nearest_end_point"}
    assert 0.0 <= summary["accuracy"] <= 1.0
    assert summary["by_subject"]["dyad03"]["accuracy"] == summary["accuracy"]
    assert "nearest_end_point" in capsys.readouterr().out


def test_export_cds_and_bench_pipeline(trained, small_dataset, tmp_path, capsys):
    assert main(["export-cds", str(trained), "-o", str(tmp_path / "cds")]) == 0
    assert (tmp_path / "cds" / "cplGMM.txt").read_text().splitlines()[1] == "4"
    out = tmp_path / "bench.json"
    assert main(["bench", "pipeline", "--model", str(trained), "--dataset", str(small_dataset),
                 "--json", str(out)]) == 0
    result = json.loads(out.read_text())
    assert result["steps"] > 1000 and result["median_us"] > 0


def test_bad_inputs_are_one_line_errors(trained, small_dataset, tmp_path, capsys):
    (tmp_path / "junk.npz").write_text("not a model")
    assert main(["evaluate", str(tmp_path / "junk.npz"), str(small_dataset)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "junk.npz: not a model file" in err[0]
    assert main(["train", str(small_dataset), "-o", str(tmp_path / "m.npz"),
                 "--holdout", "nobody"]) == 2
    assert "unknown test subject(s) nobody" in capsys.readouterr().err
